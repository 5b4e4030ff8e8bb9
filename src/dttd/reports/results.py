"""Sweep outputs -> the table model: each job's outputs read back (``JobResult``), rows of
seeds pooled (``TableRow``: mean, sample std with ddof 1, the seeds' per-instance values for
intervals), the published figures alongside (``Table``), and where each figure came from.

Input: the jobs of a sweep and their run directories, which hold what every training run
writes (docs/ARCHITECTURE.md, "Run outputs"). A failed, interrupted or missing job never
disappears: its row says so (with the file to look at), and the other jobs' figures stay."""

from __future__ import annotations

import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from dttd.metrics.spec import SWEEP_EXTRA_KEYS, metric
from dttd.reports.legacy_names import upgrade_keys
from dttd.reports.published import (
    published_row,
)
from dttd.reports.stats import (
    FIGURE_COLUMNS,
    Interval,
    align_runs,
    bootstrap_figure,
    read_per_instance,
)
from dttd.reports.sweep import Job, JobStatus, SweepSpec, job_dir, job_status

#: Measured columns beyond the paper's: (key, header, decimals), from the spec table.
EXTRA_METRICS: tuple[tuple[str, str, int], ...] = tuple(
    (k, metric(k).label, metric(k).decimals) for k in SWEEP_EXTRA_KEYS
)

#: Worst state first: the state a row shows when none of its seeds finished.
_STATE_ORDER = ("failed", "incomplete", "missing")


# --------------------------------------------------------------------------------------------
# Reading job outputs
# --------------------------------------------------------------------------------------------
@dataclass
class JobResult:
    """One job with what its directory holds (``metrics``/``config`` are None unless done)."""

    job: Job
    directory: Path
    status: JobStatus
    metrics: dict | None = None
    config: dict | None = None
    per_object: list | None = None
    _instances: dict | None = field(default=None, repr=False)

    @property
    def done(self) -> bool:
        return self.status.state == "done" and self.metrics is not None

    @property
    def instances(self) -> dict | None:
        """The job's ``test/per_instance.csv`` columns (None when it has none), read once."""
        if self._instances is None and self.done:
            path = self.directory / "test" / "per_instance.csv"
            self._instances = read_per_instance(path) if path.is_file() else {}
        return self._instances or None


def _read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except (OSError, json.JSONDecodeError):
        return None


def read_job(job: Job, root: str | os.PathLike) -> JobResult:
    """The status and outputs of ``job`` under ``root``; unreadable metrics count as failed."""
    directory = job_dir(root, job.key)
    if job.error:
        return JobResult(job, directory, JobStatus("failed", f"invalid config: {job.error}"))
    status = job_status(directory)
    result = JobResult(job, directory, status)
    if status.state != "done":
        return result
    metrics = _read_json(directory / "test" / "metrics.json")
    if not isinstance(metrics, dict) or "all" not in metrics:
        result.status = JobStatus("failed", f"unreadable {directory / 'test' / 'metrics.json'}")
        return result
    # figures written before a rename, under their current names (dttd.reports.legacy_names)
    result.metrics = upgrade_keys(metrics)
    result.per_object = upgrade_keys(_read_json(directory / "test" / "per_object.json"))
    try:
        result.config = yaml.safe_load((directory / "config_resolved.yaml").read_text())
    except (OSError, yaml.YAMLError):
        result.config = None
    return result


def collect(jobs: Sequence[Job], root: str | os.PathLike) -> list[JobResult]:
    """:func:`read_job` for every job (a job shared by tables is read once per use)."""
    return [read_job(job, root) for job in jobs]


# --------------------------------------------------------------------------------------------
# Statistics
# --------------------------------------------------------------------------------------------
def mean_std(values: Sequence[float | None]) -> tuple[float | None, float | None]:
    """Mean and sample std (ddof 1; None for fewer than 2 values) of the finite values (None
    entries are skipped)."""
    finite = [float(v) for v in values if v is not None and math.isfinite(float(v))]
    if not finite:
        return None, None
    mean = sum(finite) / len(finite)
    if len(finite) < 2:
        return mean, None
    var = sum((v - mean) ** 2 for v in finite) / (len(finite) - 1)
    return mean, math.sqrt(var)


_NOT_READ = object()


@dataclass
class TableRow:
    """One row of a table: its label, swept values, published figures, and its jobs."""

    label: str
    params: tuple[tuple[str, str], ...]
    published: Mapping[str, float] | None
    results: list[JobResult] = field(default_factory=list)
    #: the centroid + identity-rotation baseline scored by these jobs on their test splits
    is_baseline: bool = False
    _intervals: dict = field(default_factory=dict, repr=False)  # figure key -> Interval | None
    _aligned: Any = field(default=_NOT_READ, repr=False)  # aligned_instances(), read once

    @property
    def finished(self) -> list[JobResult]:
        return [r for r in self.results if r.done]

    def _figures(self, result: JobResult) -> Mapping[str, Any]:
        assert result.metrics is not None  # a finished job's
        return (result.metrics.get("baseline") or {}) if self.is_baseline else result.metrics

    def stat(self, key: str, block: str = "all") -> tuple[float | None, float | None]:
        return mean_std([(self._figures(r).get(block) or {}).get(key) for r in self.finished])

    def aligned_instances(self) -> list[dict] | None:
        """Per-instance columns of every finished seed, aligned on (frame, obj_id); None for a
        baseline row (its jobs' files hold the model's predictions), a seed without the file,
        or seeds scored on different test instances."""
        if self._aligned is _NOT_READ:  # the files are read and aligned once per row
            self._aligned = self._align()
        return self._aligned

    def _align(self) -> list[dict] | None:
        if self.is_baseline or not self.finished:
            return None
        runs = [r.instances for r in self.finished]
        present = [run for run in runs if run is not None]
        if len(present) != len(runs):
            return None
        try:
            return align_runs(present, self.label)
        except ValueError:
            return None

    def interval(self, key: str) -> Interval | None:
        """Mean over seeds with its 95 % bootstrap interval (:mod:`dttd.reports.stats`), or
        None where no per-instance figures exist for ``key``."""
        if key not in FIGURE_COLUMNS:
            return None
        if key not in self._intervals:  # the same figure in the Markdown, LaTeX and CSV files
            runs = self.aligned_instances()
            ok = runs is not None and all(FIGURE_COLUMNS[key] in run for run in runs)
            self._intervals[key] = bootstrap_figure(runs, key) if ok else None  # type: ignore[arg-type]
        return self._intervals[key]

    @property
    def state(self) -> str:
        """done (every seed), partial (some), or the worst state of its unfinished jobs."""
        if self.results and len(self.finished) == len(self.results):
            return "done"
        if self.finished:
            return "partial"
        states = [r.status.state for r in self.results]
        return next((s for s in _STATE_ORDER if s in states), "missing")

    def status_text(self) -> str:
        """``2/2 seeds`` plus one note per unfinished job (its state and where to look)."""
        if self.is_baseline:
            return f"no training; scored in {len(self.finished)} jobs on their test splits"
        text = f"{len(self.finished)}/{len(self.results)} seeds"
        notes = []
        for r in self.results:
            if r.done:
                continue
            seed = f"seed={r.job.seed}: " if r.job.seed is not None else ""
            notes.append(f"{seed}{r.status.state} ({r.status.detail})")
        return "; ".join([text, *notes])


@dataclass
class Table:
    """A paper-style table of one sweep."""

    name: str
    title: str
    param_keys: tuple[str, ...]
    rows: list[TableRow]
    has_published: bool
    provenance: list[str]

    @property
    def method_rows(self) -> list[TableRow]:
        """The measured variants without the baseline rows (whose jobs' per-instance and
        per-object files hold the variants' predictions, not the baseline's)."""
        return [row for row in self.rows if not row.is_baseline]

    @property
    def show_depth_add(self) -> bool:
        return any(row.stat("depth_add")[0] is not None for row in self.rows)


#: Label of the rows that put the trivial baseline beside the measured variants.
BASELINE_LABEL = "baseline: centroid + identity R"


def _baseline_rows(rows: Iterable[TableRow]) -> dict[tuple, TableRow]:
    """One baseline row per swept-parameter group, from the jobs that scored it.

    Every job scores the centroid + identity baseline on its own test split (``metrics.json``'s
    ``baseline`` block); jobs of a group share their data, so the row shows what "learned" means
    at the table's scale.
    """
    out: dict[tuple, TableRow] = {}
    for row in rows:
        for result in row.finished:
            assert result.metrics is not None  # finished
            if not (result.metrics.get("baseline") or {}).get("all"):
                continue
            group = ("__baseline__", row.params)
            if group not in out:
                out[group] = TableRow(BASELINE_LABEL, row.params, None, is_baseline=True)
            out[group].results.append(result)
    return out


def build_table(
    spec: SweepSpec, results: Sequence[JobResult], root: str | os.PathLike = ""
) -> Table:
    """Group the results of ``spec``'s jobs into rows (file order) and describe their origin."""
    rows: dict[tuple, TableRow] = {}
    published_of = {r.label: r.published for r in spec.rows}
    for result in results:
        job = result.job
        if job.sweep != spec.name:
            continue
        group = (job.row, job.params)
        if group not in rows:
            published = published_row(spec.published_table, published_of.get(job.row))
            rows[group] = TableRow(job.row, job.params, published)
        rows[group].results.append(result)
    rows.update(_baseline_rows(rows.values()))
    param_keys: list[str] = []
    for row in rows.values():
        for key, _ in row.params:
            if key not in param_keys:
                param_keys.append(key)
    return Table(
        name=spec.name,
        title=spec.title,
        param_keys=tuple(param_keys),
        rows=list(rows.values()),
        has_published=spec.published_table is not None,
        provenance=provenance([r for r in results if r.job.sweep == spec.name], root),
    )


def _data_description(config: Mapping[str, Any]) -> str:
    data = config.get("data") or {}
    source = data.get("source", "?")
    if source != "synthetic":
        return f"{source} at {data.get('root')}"
    syn = data.get("synthetic") or {}
    lidar = syn.get("lidar") or {}
    return (
        f"synthetic iPhone-LiDAR data, {syn.get('num_train_frames')}/{syn.get('num_val_frames')}/"
        f"{syn.get('num_test_frames')} train/val/test frames of {syn.get('width')}x"
        f"{syn.get('height')}, LiDAR strength {lidar.get('strength', 1.0)}"
    )


def _shown(path: Path) -> Path:
    """``path`` relative to the working directory where it lies below it: committed tables
    name no absolute path of the machine that made them."""
    try:
        return path.resolve().relative_to(Path.cwd().resolve())
    except ValueError:
        return path


def provenance(results: Sequence[JobResult], root: str | os.PathLike = "") -> list[str]:
    """Lines saying which preset, data, points and seeds the measured figures come from."""
    presets: dict[str, str] = {}
    data: dict[str, None] = {}  # insertion-ordered set
    seeds: set[str] = set()
    points: set[tuple[Any, Any]] = set()
    for r in results:
        if not r.done:
            continue
        assert r.metrics is not None  # done
        config = r.config or {}
        preset = (r.metrics.get("run") or {}).get("preset") or config.get("preset", "?")
        presets[preset] = config.get("preset_description", "")
        data[_data_description(config)] = None
        cfg_data = config.get("data") or {}
        points.add((cfg_data.get("num_points"), cfg_data.get("crop_size")))
        if r.job.seed is not None:
            seeds.add(r.job.seed)
    if not presets:
        return ["Measured: no finished job yet."]
    lines = [
        "Measured: preset "
        + "; ".join(f"{p} ({d})" if d else p for p, d in presets.items())
        + f"; seeds {', '.join(sorted(seeds)) or '-'}; mean over seeds [95 % interval: "
        "bootstrap over seeds and test instances, 2000 draws], or ± sample std over seeds for "
        "figures without per-instance values.",
        "Data: " + "; ".join(data) + ".",
        "Points per instance / crop size: "
        + ", ".join(f"{n} / {c}" for n, c in sorted(points, key=str))
        + ".",
    ]
    if root:
        lines.append(
            f"Job outputs: {_shown(Path(root) / 'jobs')}/<key>/ (job.json names each job)."
        )
    return lines
