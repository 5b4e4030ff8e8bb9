"""Sweep outputs -> paper-style tables (Markdown, LaTeX, CSV), published figures alongside.

Input: the jobs of a sweep (``dttd.reports.sweep.expand``) and their run directories, which hold
what every training run writes (docs/ARCHITECTURE.md, "Run outputs"): ``test/metrics.json``,
``test/per_object.json``, ``config_resolved.yaml``. One table row = one sweep row crossed with
one value of every swept override other than the seed; its cells are the mean and sample std
(ddof 1) over the seeds that finished. A failed, interrupted or missing job never disappears:
its row says so (with the file to look at), and the other jobs' figures stay.

Over 500 lines: collection, table model, formatting, claims and per-object tables; their split
into files of one job each is issue 31's restructuring.
"""

from __future__ import annotations

import csv
import io
import json
import math
import os
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from dttd.metrics.spec import SWEEP_EXTRA_KEYS, metric
from dttd.reports.published import (
    DTTD_MOBILE_OBJECTS,
    METRICS,
    PUBLISHED_MAIN_COMPARISON,
    PUBLISHED_SOURCE,
    PUBLISHED_YCB_VIDEO,
    published_row,
)
from dttd.reports.stats import (
    FIGURE_COLUMNS,
    Interval,
    align_runs,
    bootstrap_difference,
    bootstrap_difference_of_differences,
    bootstrap_figure,
    read_per_instance,
    verdict,
)
from dttd.reports.sweep import ClaimSpec, Job, JobStatus, SweepSpec, job_dir, job_status
from dttd.utils.io import atomic_write_text

__all__ = [
    "ClaimResult",
    "JobResult",
    "PerObjectTable",
    "Table",
    "TableRow",
    "build_claims",
    "build_per_object_table",
    "build_table",
    "collect",
    "write_table_files",
]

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
    result.metrics = metrics
    result.per_object = _read_json(directory / "test" / "per_object.json")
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
            ok = runs is not None and FIGURE_COLUMNS[key] in runs[0]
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


# --------------------------------------------------------------------------------------------
# Formatting
# --------------------------------------------------------------------------------------------
def _fmt(mean: float | None, std: float | None, digits: int = 2, pm: str = " ± ") -> str:
    if mean is None:
        return ""
    text = f"{mean:.{digits}f}"
    return text + (f"{pm}{std:.{digits}f}" if std is not None else "")


def _fmt_interval(interval: Interval, digits: int = 2, mean: float | None = None) -> str:
    centre = interval.mean if mean is None else mean
    return f"{centre:.{digits}f} [{interval.lo:.{digits}f}, {interval.hi:.{digits}f}]"


def _measured_cell(row: TableRow, key: str, digits: int = 2, pm: str = " ± ") -> str:
    """``mean [95 % interval]`` where the jobs wrote per-instance figures, else ``mean ± std``
    over seeds (e.g. AR MSSD, depth-ADD, the baseline rows)."""
    if not row.finished:
        return row.state  # failed / incomplete / missing: a marked gap, never an empty cell
    mean, std = row.stat(key)
    interval = row.interval(key)
    if interval is not None:  # the run's own figure (metrics.json) with the interval around it
        return _fmt_interval(interval, digits, mean)
    return _fmt(mean, std, digits=digits, pm=pm) or "n/a"


def _published_cell(row: TableRow, key: str) -> str:
    if row.published is None or key not in row.published:
        return "not published"
    return f"{row.published[key]:.2f}"


def _short(key: str) -> str:
    return key.rsplit(".", 1)[-1]


def _headers_and_cells(table: Table, pm: str = " ± ") -> tuple[list[str], list[list[str]]]:
    headers = ["variant", *(_short(k) for k in table.param_keys)]
    for _, name in METRICS:
        headers.append(name)
        if table.has_published:
            headers.append(f"{name} (published)")
    headers += [name for _, name, _ in EXTRA_METRICS]
    if table.show_depth_add:
        headers.append("depth-ADD (m)")
    headers.append("seeds")
    body = []
    for row in table.rows:
        params = dict(row.params)
        cells = [row.label, *(params.get(k, "") for k in table.param_keys)]
        for key, _ in METRICS:
            cells.append(_measured_cell(row, key, pm=pm))
            if table.has_published:
                cells.append(_published_cell(row, key))
        cells += [_measured_cell(row, key, digits, pm=pm) for key, _, digits in EXTRA_METRICS]
        if table.show_depth_add:
            cells.append(_measured_cell(row, "depth_add", digits=4, pm=pm))
        cells.append(row.status_text())
        body.append(cells)
    return headers, body


def _md_escape(text: str) -> str:
    return text.replace("|", "\\|")


def markdown_table(headers: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(_md_escape(h) for h in headers) + " |"]
    lines.append("|" + "---|" * len(headers))
    lines += ["| " + " | ".join(_md_escape(c) for c in row) + " |" for row in body]
    return "\n".join(lines) + "\n"


def markdown_section(
    title: str, headers: Sequence[str], body: Sequence[Sequence[str]], notes: Sequence[str]
) -> str:
    """``## title``, the table, then one bullet per note (the layout of every report table)."""
    bullets = "\n".join(f"- {n}" for n in notes)
    return f"## {title}\n\n{markdown_table(headers, body)}\n{bullets}\n"


def _published_note(has_published: bool) -> str:
    if not has_published:
        return "The paper publishes no table for this sweep."
    return (
        f"Columns marked (published) are the PUBLISHED figures of the {PUBLISHED_SOURCE}, "
        "copied from the paper for reference; they were not measured here."
    )


def to_markdown(table: Table) -> str:
    headers, body = _headers_and_cells(table)
    notes = [
        "AUC: ADD / ADD-S area under the accuracy-threshold curve up to 0.1 m (x100), "
        "all test instances pooled; <1cm: percent of instances. R err sym.: median rotation "
        "error, minimal over each object's appearance symmetries; AR MSSD: BOP's average recall "
        "of the maximum symmetry-aware surface distance (thresholds 5-50 % of the diameter).",
        _published_note(table.has_published),
        *table.provenance,
    ]
    return markdown_section(table.title, headers, body, notes)


_LATEX_SPECIAL = {"\\": r"\textbackslash{}", "&": r"\&", "%": r"\%", "$": r"\$", "#": r"\#",
                  "_": r"\_", "{": r"\{", "}": r"\}", "~": r"\textasciitilde{}", "^": r"\^{}",
                  "<": r"$<$", ">": r"$>$", "±": r"$\pm$"}  # fmt: skip


def latex_escape(text: str) -> str:
    return "".join(_LATEX_SPECIAL.get(c, c) for c in str(text))


def latex_table(
    headers: Sequence[str], body: Sequence[Sequence[str]], caption: str, label: str
) -> str:
    lines = [
        r"\begin{table}[t]",
        r"\centering",
        r"\small",
        r"\begin{tabular}{l" + "r" * (len(headers) - 2) + "l}",
        r"\toprule",
        " & ".join(latex_escape(h) for h in headers) + r" \\",
        r"\midrule",
    ]
    lines += [" & ".join(latex_escape(c) for c in row) + r" \\" for row in body]
    lines += [
        r"\bottomrule",
        r"\end{tabular}",
        r"\caption{" + latex_escape(caption) + "}",
        r"\label{tab:" + label + "}",
        r"\end{table}",
    ]
    return "\n".join(lines) + "\n"


def to_latex(table: Table) -> str:
    """A booktabs table; the caption carries the published-figures note and the provenance."""
    headers, body = _headers_and_cells(table)
    caption = " ".join([table.title + ".", _published_note(table.has_published), *table.provenance])
    return latex_table(headers, body, caption, table.name)


def csv_fields(param_keys: Sequence[str], has_published: bool) -> list[str]:
    """The columns of a table's CSV (:func:`to_csv`), in order."""
    fields = ["table", "variant", *param_keys, "seeds_finished", "seeds_expected", "state"]
    for key, _ in METRICS:
        fields += [f"{key}_mean", f"{key}_std", f"{key}_ci_lo", f"{key}_ci_hi"]
        if has_published:
            fields.append(f"{key}_published")
    for key, _, _ in EXTRA_METRICS:
        fields += [f"{key}_mean", f"{key}_std", f"{key}_ci_lo", f"{key}_ci_hi"]
    return [*fields, "depth_add_mean", "depth_add_std", "status", "provenance"]


def to_csv(table: Table) -> str:
    """Long-form CSV: one line per row, mean and std per metric, published figures, status."""
    out = io.StringIO()
    fields = csv_fields(table.param_keys, table.has_published)
    writer = csv.DictWriter(out, fieldnames=fields, lineterminator="\n")
    writer.writeheader()
    for row in table.rows:
        line: dict[str, Any] = {
            "table": table.name,
            "variant": row.label,
            **dict(row.params),
            "seeds_finished": len(row.finished),
            "seeds_expected": len(row.results),
            "state": row.state,
            "status": row.status_text(),
            "provenance": " ".join(table.provenance),
        }
        extra = [(key, name) for key, name, _ in EXTRA_METRICS]
        for key, _ in (*METRICS, *extra, ("depth_add", "")):
            mean, std = row.stat(key)
            line[f"{key}_mean"] = "" if mean is None else f"{mean:.6g}"
            line[f"{key}_std"] = "" if std is None else f"{std:.6g}"
            if key != "depth_add":
                interval = row.interval(key) if row.finished else None
                line[f"{key}_ci_lo"] = "" if interval is None else f"{interval.lo:.6g}"
                line[f"{key}_ci_hi"] = "" if interval is None else f"{interval.hi:.6g}"
            if table.has_published and key in dict(METRICS):
                published = (row.published or {}).get(key)
                line[f"{key}_published"] = "" if published is None else published
        writer.writerow(line)
    return out.getvalue()


# --------------------------------------------------------------------------------------------
# The paper's claims: paired differences on the same seeds and test instances
# --------------------------------------------------------------------------------------------
#: The figures every claim is read on (the paper's two AUCs).
CLAIM_KEYS: tuple[str, ...] = ("add_auc", "adds_auc")


@dataclass
class ClaimResult:
    """One claim at one swept value (or its growth across values) on one figure."""

    claim: ClaimSpec
    where: str  # "strength=1.0", "" (no swept value), "strength 2.0 vs 0.03" (growth)
    key: str
    published: float | None  # the paper's better - than, where it publishes both rows
    measured: Interval | None
    reading: str  # the verdict, or why nothing was measured


def _paired(a: TableRow | None, b: TableRow | None) -> tuple[list, list] | str:
    """Aligned per-instance runs of the seeds both rows finished, or why there are none."""
    if a is None or b is None:
        return "row not in this sweep's results"
    seeds_a = {r.job.seed: r for r in a.finished}
    seeds_b = {r.job.seed: r for r in b.finished}
    seeds = [s for s in seeds_a if s in seeds_b]
    if not seeds:
        return "no seed finished for both rows"
    runs = [seeds_a[s].instances for s in seeds] + [seeds_b[s].instances for s in seeds]
    present = [run for run in runs if run is not None]
    if len(present) != len(runs):
        return "a job wrote no per-instance figures"
    try:
        aligned = align_runs(present, f"{a.label} vs {b.label}")
    except ValueError as err:
        return str(err)
    return aligned[: len(seeds)], aligned[len(seeds) :]


def _published_difference(a: TableRow | None, b: TableRow | None, key: str) -> float | None:
    if a is None or b is None or not a.published or not b.published:
        return None
    if key not in a.published or key not in b.published:
        return None
    return float(a.published[key]) - float(b.published[key])


def _where(params: Sequence[tuple[str, str]]) -> str:
    return " ".join(f"{_short(k)}={v}" for k, v in params)


def _numeric(value: str | None) -> float:
    if value is None:
        return math.nan
    try:
        return float(value)
    except ValueError:
        return math.nan


def build_claims(spec: SweepSpec, table: Table) -> list[ClaimResult]:
    """Every claim of ``spec`` at every swept value of ``table``, and its growth if asked."""
    rows = {(row.label, row.params): row for row in table.method_rows}
    groups = list(dict.fromkeys(row.params for row in table.method_rows))
    out: list[ClaimResult] = []
    for claim in spec.claims:
        for params in groups:
            a, b = rows.get((claim.better, params)), rows.get((claim.than, params))
            pair = _paired(a, b)
            for key in CLAIM_KEYS:
                higher = metric(key).higher_is_better is not False
                published = _published_difference(a, b, key)
                if isinstance(pair, str):
                    out.append(ClaimResult(claim, _where(params), key, published, None, pair))
                    continue
                interval = bootstrap_difference(*pair, key)
                out.append(
                    ClaimResult(
                        claim, _where(params), key, published, interval, verdict(interval, higher)
                    )
                )
        if claim.grows_with:
            out += _growth(claim, rows, groups)
    return out


def _growth(
    claim: ClaimSpec, rows: Mapping[tuple, TableRow], groups: Sequence[tuple]
) -> list[ClaimResult]:
    """``(better - than)`` at the largest value of ``claim.grows_with`` minus at the smallest."""
    key_name = claim.grows_with
    valued = [(g, dict(g).get(key_name)) for g in groups if dict(g).get(key_name) is not None]
    valued = [(g, v) for g, v in valued if math.isfinite(_numeric(v))]
    if len(valued) < 2:
        return []
    (low, low_value), (high, high_value) = (
        min(valued, key=lambda gv: _numeric(gv[1])),
        max(valued, key=lambda gv: _numeric(gv[1])),
    )
    where = f"{_short(key_name or '')} {high_value} vs {low_value}"
    pair_high = _paired(rows.get((claim.better, high)), rows.get((claim.than, high)))
    pair_low = _paired(rows.get((claim.better, low)), rows.get((claim.than, low)))
    out = []
    for key in CLAIM_KEYS:
        higher = metric(key).higher_is_better is not False
        if isinstance(pair_high, str) or isinstance(pair_low, str):
            reason = pair_high if isinstance(pair_high, str) else pair_low
            out.append(ClaimResult(claim, where, key, None, None, str(reason)))
            continue
        if len(pair_high[0]) != len(pair_low[0]):
            reason = "different seeds finished at the two values"
            out.append(ClaimResult(claim, where, key, None, None, reason))
            continue
        interval = bootstrap_difference_of_differences(pair_high, pair_low, key)
        out.append(ClaimResult(claim, where, key, None, interval, verdict(interval, higher)))
    return out


def _claim_cells(results: Sequence[ClaimResult]) -> tuple[list[str], list[list[str]]]:
    headers = [
        "claim", "at", "figure", "paper: difference (published)",
        "measured: difference [95 % interval]", "seeds paired", "reading",
    ]  # fmt: skip
    body = []
    for r in results:
        growth = " (growth)" if " vs " in r.where else ""
        published = "not published" if r.published is None else f"{r.published:+.2f}"
        if r.measured is None:
            measured, seeds = "not measured", ""
        else:
            m = r.measured
            measured, seeds = f"{m.mean:+.2f} [{m.lo:+.2f}, {m.hi:+.2f}]", str(m.seeds)
        body.append(
            [
                r.claim.claim + growth, r.where or "-", metric(r.key).label, published,
                measured, seeds, r.reading,
            ]
        )  # fmt: skip
    return headers, body


CLAIMS_NOTE = (
    "Each claim reads better - than on the same seeds and the same test instances (a paired "
    "difference; growth: the difference at the largest swept value minus at the smallest). "
    "Interval: 95 %, bootstrap over seeds and test instances (2000 draws, seeds and instances "
    "resampled together for both rows). Reading: reproduced (the interval lies above 0), not "
    "reproduced (reversed: below 0), within noise (undecided: it includes 0). The paper's "
    "difference comes from its DTTD-Mobile tables; it publishes none for growth."
)


def claims_markdown(title: str, results: Sequence[ClaimResult]) -> str:
    headers, body = _claim_cells(results)
    return markdown_section(title, headers, body, [CLAIMS_NOTE])


#: The columns of a claims CSV (:func:`claims_csv`).
CLAIM_CSV_FIELDS: tuple[str, ...] = (
    "table", "claim", "better", "than", "at", "growth", "figure", "published_difference",
    "difference", "ci_lo", "ci_hi", "seeds", "instances", "reading",
)  # fmt: skip


def claims_csv(results: Sequence[ClaimResult], table_name: str = "") -> str:
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=CLAIM_CSV_FIELDS, lineterminator="\n")
    writer.writeheader()
    for r in results:
        m = r.measured
        writer.writerow(
            {
                "table": table_name,
                "claim": r.claim.claim,
                "better": r.claim.better,
                "than": r.claim.than,
                "at": r.where,
                "growth": " vs " in r.where,
                "figure": r.key,
                "published_difference": "" if r.published is None else f"{r.published:.4g}",
                "difference": "" if m is None else f"{m.mean:.6g}",
                "ci_lo": "" if m is None else f"{m.lo:.6g}",
                "ci_hi": "" if m is None else f"{m.hi:.6g}",
                "seeds": "" if m is None else m.seeds,
                "instances": "" if m is None else m.instances,
                "reading": r.reading,
            }
        )
    return out.getvalue()


# --------------------------------------------------------------------------------------------
# Per-object table (paper Table 2 layout)
# --------------------------------------------------------------------------------------------
_SUMMARY_ROWS = ("all (pooled)", "mean of objects")


def _object_order(names: Sequence[str]) -> list[str]:
    """The rows of a per-object table: all 18 DTTD-Mobile objects in id order when the results
    name any of them (an object without test instances keeps its row, as in the paper's
    Table 2), then any other names alphabetically."""
    rank = {name: obj_id for obj_id, name in DTTD_MOBILE_OBJECTS.items()}
    pool = set(names) | set(rank) if any(n in rank for n in names) else names
    return sorted(pool, key=lambda n: (rank.get(n, math.inf), n))


@dataclass
class PerObjectTable:
    """Objects x variants: depth-ADD, then ADD AUC and ADD-S AUC per variant (seed means)."""

    name: str
    title: str
    variants: list[TableRow]
    objects: list[str]
    provenance: list[str]

    def cell(self, row: TableRow, obj: str, key: str) -> tuple[float | None, float | None]:
        values = []
        for r in row.finished:
            for entry in r.per_object or []:
                if entry.get("object") == obj:
                    values.append(entry.get(key))
        return mean_std(values)


def build_per_object_table(table: Table) -> PerObjectTable:
    """The per-object view of ``table``'s rows (rows with swept values are labelled by them)."""
    names: set[str] = set()
    for row in table.method_rows:
        for r in row.finished:
            names.update(e.get("object") for e in r.per_object or [] if e.get("object"))
    objects = _object_order([n for n in names if n not in _SUMMARY_ROWS])
    objects += [n for n in _SUMMARY_ROWS if n in names]
    return PerObjectTable(
        name=f"{table.name}_per_object",
        title=f"{table.title}: per object",
        variants=table.method_rows,
        objects=objects,
        provenance=table.provenance,
    )


def _variant_name(row: TableRow) -> str:
    params = " ".join(f"{_short(k)}={v}" for k, v in row.params)
    return f"{row.label} {params}".strip()


def _variant_cells(t: PerObjectTable, obj: str, keys: Sequence[str], pm: str) -> list[str]:
    """``obj``'s seed mean ± std of each of ``keys`` for every variant (or the variant's state)."""
    cells = []
    for row in t.variants:
        for key in keys:
            if not row.finished:
                cells.append(row.state)
            else:
                cells.append(_fmt(*t.cell(row, obj, key), pm=pm) or "no instances")
    return cells


def _csv_text(headers: Sequence[str], body: Sequence[Sequence[str]]) -> str:
    out = io.StringIO()
    writer = csv.writer(out, lineterminator="\n")
    writer.writerow(headers)
    writer.writerows(body)
    return out.getvalue()


def _per_object_cells(t: PerObjectTable, pm: str = " ± ") -> tuple[list[str], list[list[str]]]:
    headers = ["object", "depth-ADD (m)"]
    for row in t.variants:
        headers += [f"{_variant_name(row)}: ADD AUC", f"{_variant_name(row)}: ADD-S AUC"]
    body = []
    for obj in t.objects:
        depth = mean_std([t.cell(row, obj, "depth_add")[0] for row in t.variants])[0]
        cells = [obj, _fmt(depth, None, digits=4) or "n/a"]
        body.append(cells + _variant_cells(t, obj, ("add_auc", "adds_auc"), pm))
    add, adds = PUBLISHED_MAIN_COMPARISON["DTTDNet"]
    body.append(
        ["DTTDNet, mean of 18 objects (published)", ""]
        + [f"{add:.2f}", f"{adds:.2f}"] * len(t.variants)
    )
    return headers, body


def per_object_markdown(t: PerObjectTable) -> str:
    headers, body = _per_object_cells(t)
    notes = [
        "Per-object ADD / ADD-S AUC (x100), mean ± sample std over seeds; depth-ADD: mean "
        "|measured - reference depth| under the mask, metres, averaged over the variants' runs.",
        "The last line repeats, under every variant, the PUBLISHED DTTDNet average over the 18 "
        f"DTTD-Mobile objects ({PUBLISHED_SOURCE}); the paper's per-object figures are not "
        "reproduced here.",
        *t.provenance,
    ]
    return markdown_section(t.title, headers, body, notes)


def per_object_latex(t: PerObjectTable) -> str:
    headers, body = _per_object_cells(t)
    caption = " ".join([t.title + ".", "Last line: published DTTDNet average.", *t.provenance])
    return latex_table(headers, body, caption, t.name)


def per_object_csv(t: PerObjectTable) -> str:
    return _csv_text(*_per_object_cells(t, pm="±"))


# --------------------------------------------------------------------------------------------
# YCB-Video-style table (ADD-S AUC and ADD-S < 2 cm per object, the DenseFusion convention)
# --------------------------------------------------------------------------------------------
def is_ycb_video(table: Table) -> bool:
    """Whether every finished job of ``table`` trained and tested on YCB-Video (``data.source``)."""
    sources = {
        ((r.config or {}).get("data") or {}).get("source")
        for row in table.method_rows
        for r in row.finished
    }
    return sources == {"ycb_video"}


def _ycb_cells(t: PerObjectTable, pm: str = " ± ") -> tuple[list[str], list[list[str]]]:
    headers = ["object"]
    for row in t.variants:
        headers += [f"{_variant_name(row)}: ADD-S AUC", f"{_variant_name(row)}: ADD-S < 2 cm (%)"]
    body = []
    for obj in t.objects:
        body.append([obj, *_variant_cells(t, obj, ("adds_auc", "adds_lt_2cm"), pm)])
    return headers, body


def _ycb_published_body() -> list[list[str]]:
    return [
        [f"{method} (published)", f"{f['adds_auc']:.2f}", f"{f['adds_lt_2cm']:.2f}"]
        for method, f in PUBLISHED_YCB_VIDEO.items()
    ]


def ycb_markdown(t: PerObjectTable) -> str:
    headers, body = _ycb_cells(t)
    notes = [
        "YCB-Video's convention: ADD-S (nearest-neighbour distance) for every object, its AUC up "
        "to 0.1 m (x100) and the share below 2 cm; mean ± sample std over seeds.",
        *t.provenance,
    ]
    measured = markdown_section(t.title, headers, body, notes)
    published = markdown_section(
        "Published, YCB-Video test set, all objects, without refinement",
        ["method", "ADD-S AUC", "ADD-S < 2 cm (%)"],
        _ycb_published_body(),
        ["DTTDNet: the DTTDNet paper; DenseFusion: its own paper (per-pixel fusion)."],
    )
    return measured + "\n" + published


def ycb_csv(t: PerObjectTable) -> str:
    headers, body = _ycb_cells(t, pm="±")
    published = [line + [""] * (len(headers) - len(line)) for line in _ycb_published_body()]
    return _csv_text(headers, [*body, *published])


# --------------------------------------------------------------------------------------------
# Files
# --------------------------------------------------------------------------------------------
def _write(path: Path, text: str) -> Path:
    return atomic_write_text(path, text)


def write_table_files(
    table: Table,
    out_dir: str | os.PathLike,
    per_object: bool = True,
    claims: Sequence[ClaimResult] = (),
) -> list[Path]:
    """``<out>/<name>.{md,tex,csv}`` (``<name>_claims.{md,csv}`` for a sweep with claims,
    ``<name>_per_object.*``; for a table whose jobs all ran
    on YCB-Video also ``<name>_ycb_video.{md,csv}``, ADD-S AUC and ADD-S < 2 cm per object with the
    published figures); returns the paths."""
    out = Path(out_dir)
    paths = [
        _write(out / f"{table.name}.md", to_markdown(table)),
        _write(out / f"{table.name}.tex", to_latex(table)),
        _write(out / f"{table.name}.csv", to_csv(table)),
    ]
    if claims:
        paths += [
            _write(out / f"{table.name}_claims.md", claims_markdown(table.title, claims)),
            _write(out / f"{table.name}_claims.csv", claims_csv(claims, table.name)),
        ]
    if per_object:
        t = build_per_object_table(table)
        paths += [
            _write(out / f"{t.name}.md", per_object_markdown(t)),
            _write(out / f"{t.name}.tex", per_object_latex(t)),
            _write(out / f"{t.name}.csv", per_object_csv(t)),
        ]
    if is_ycb_video(table):
        t = build_per_object_table(table)
        t.name, t.title = f"{table.name}_ycb_video", f"{table.title}: YCB-Video convention"
        paths += [
            _write(out / f"{t.name}.md", ycb_markdown(t)),
            _write(out / f"{t.name}.csv", ycb_csv(t)),
        ]
    return paths
