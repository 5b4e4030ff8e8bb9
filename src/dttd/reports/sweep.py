"""Sweep files -> jobs -> runs: expansion, job keys (deduplication and reuse), the runner.

A sweep file (``sweeps/<name>.yaml``) names a paper table and its rows; every row is a list of
Hydra overrides, and the file's common ``overrides`` may sweep values with Hydra's own syntax
(``seed=0,1``, ``data.synthetic.lidar.strength=0.03,1.0``). One job = one row crossed with one
value of every swept override, plus the scale preset (``experiment=...``).

Job identity is the job's **composed config** (Hydra compose API) with everything that does not
change the result removed (paths, logger, console extras, progress bar, the top-level ``gff``
flag that ``model.gff`` already carries): its hash is the job key, and the job runs in
``<root>/jobs/<key>/``. So ``+gff=false`` and no ``gff`` at all, or an explicit default such as
``data.synthetic.lidar.strength=1.0``, give the same job, and a job shared by several tables runs
once. A job is finished when ``<root>/jobs/<key>/test/metrics.json`` exists; re-running a sweep
skips finished jobs and resumes interrupted ones from their ``last.ckpt``.

Composing costs about a second per job, so keys are cached in ``<root>/job_keys.json``, keyed by
a hash of ``conf/`` and the config schemas: any config change recomputes them.

Over 500 lines: sweep spec, job identity, status, plan and estimate, the threaded runner and
the launcher batch; their split into files of one job each is issue 31's restructuring.
"""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, cast

import yaml

from dttd.utils.io import atomic_write_text

__all__ = [
    "SCALES",
    "SCALE_REPLACEMENTS",
    "ClaimSpec",
    "Job",
    "RowSpec",
    "RunOptions",
    "SweepSpec",
    "compose_job_config",
    "compose_job_configs",
    "expand",
    "job_dir",
    "job_status",
    "load_sweep",
    "multirun_commands",
    "run_jobs",
    "unique_jobs",
]

REPO = Path(__file__).resolve().parents[3]
CONF_DIR = REPO / "conf"
SWEEPS_DIR = REPO / "sweeps"
TRAIN_SCRIPT = REPO / "src" / "train.py"

#: Scale name -> the overrides that select it (part of every job's identity). The tiny scale
#: (the tests') sweeps the same data as the cpu and smoke scales (ablation_cpu selects
#: ``data=synthetic_tabletop_dttd``; ``experiment=tiny`` alone keeps the main job's tabletop
#: scenes): the ablation tables and the noise sweeps then share their identical jobs.
SCALES: dict[str, tuple[str, ...]] = {
    "cpu": ("experiment=ablation_cpu",),
    "smoke": ("experiment=ablation_smoke",),
    "paper": ("experiment=paper",),
    "tiny": ("experiment=tiny", "data=synthetic_tabletop_dttd"),
}

#: Scale name -> overrides that replace a sweep file's own (``--set``): the smoke scale runs one
#: seed of every sweep.
SCALE_REPLACEMENTS: dict[str, tuple[str, ...]] = {"smoke": ("seed=0",)}

#: Overrides added to every launched job that do not change its result (not part of the key).
RUNTIME_OVERRIDES: tuple[str, ...] = ("logger=csv", "callbacks.progress_bar.refresh_rate=0")

#: Config keys that do not change a job's result, removed before hashing.
_IGNORED_KEYS = ("hydra", "paths", "logger", "extras", "task_name", "tags", "gff", "ckpt_path")
_IGNORED_CALLBACKS = ("progress_bar", "model_summary", "text_progress")

#: Seconds per job for the up-front estimate, until this sweep root has timings of its own:
#: one job's wall time with the scale's default workers at once. cpu: the median job of the CPU
#: sweeps on the 2-core development machine (2026-12-21, mostly two at a time); smoke: the
#: median job of a `make ablation SCALE=smoke` there (22 jobs, two at a time); tiny: a tiny job
#: there; paper: a guess for one GPU (100 epochs of DTTD-Mobile), refined by the first job.
MEASURED_JOB_SECONDS: dict[str, float] = {
    "cpu": 260.0,
    "smoke": 41.0,
    "tiny": 20.0,
    "paper": 6 * 3600.0,
}
#: Local jobs at once (``--workers``) by default, at most one per usable core. On the 2-core
#: development machine two single-threaded jobs get more done than one job with two threads
#: (``tools/probe_sweep_threads.py`` measures it); a GPU job (paper) takes the whole device.
DEFAULT_WORKERS: dict[str, int] = {"cpu": 2, "smoke": 2, "tiny": 1, "paper": 1}
#: Seconds to generate one synthetic dataset at each scale (the first job on it pays them):
#: cpu: 500 frames of 320x240 in 16-17 s with 2 workers, plus indexing.
MEASURED_DATASET_SECONDS: dict[str, float] = {
    "cpu": 40.0,
    "smoke": 12.0,
    "tiny": 5.0,
    "paper": 600.0,
}


# --------------------------------------------------------------------------------------------
# Sweep files
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RowSpec:
    """One table row: a label, the key of its published figures (or None), its overrides; with
    ``at_scale`` (scale -> overrides added at that scale) the row exists only at the scales it
    names (e.g. an equal-time row whose epochs come from a step-time ratio measured there)."""

    label: str
    overrides: tuple[str, ...] = ()
    published: str | None = None
    at_scale: tuple[tuple[str, tuple[str, ...]], ...] | None = None


@dataclass(frozen=True)
class ClaimSpec:
    """A claim of the paper that a sweep tests: row ``better`` beats row ``than`` (paired, at
    every swept value); with ``grows_with`` (a swept key) also that the advantage is larger at
    the key's largest value than at its smallest."""

    claim: str
    better: str
    than: str
    grows_with: str | None = None


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file (see ``sweeps/README.md`` for the format)."""

    name: str
    title: str
    rows: tuple[RowSpec, ...]
    overrides: tuple[str, ...] = ()
    published_table: str | None = None
    per_object: bool = True
    path: Path | None = None
    claims: tuple[ClaimSpec, ...] = ()

    def at(self, scale: str) -> SweepSpec:
        """This sweep as run at ``scale``: rows with an ``at_scale`` entry for it get its
        overrides, rows without one (and the claims that name them) are left out."""
        rows, kept = [], set()
        for row in self.rows:
            if row.at_scale is not None:
                extra = dict(row.at_scale)
                if scale not in extra:
                    continue
                row = RowSpec(row.label, (*row.overrides, *extra[scale]), row.published)
            rows.append(row)
            kept.add(row.label)
        claims = tuple(c for c in self.claims if {c.better, c.than} <= kept)
        return dataclasses.replace(self, rows=tuple(rows), claims=claims)


_ROW_KEYS = frozenset({"label", "overrides", "published", "at_scale"})


def load_sweep(path_or_name: str | os.PathLike) -> SweepSpec:
    """Read ``sweeps/<name>.yaml`` (or a path). Raises ``ValueError`` naming what is wrong."""
    path = Path(path_or_name)
    if not path.suffix:
        path = SWEEPS_DIR / f"{path_or_name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in SWEEPS_DIR.glob("*.yaml"))
        raise ValueError(f"no sweep file {path} (sweeps in {SWEEPS_DIR}: {known})")
    raw = yaml.safe_load(path.read_text()) or {}
    unknown = set(raw) - {"name", "title", "published", "overrides", "rows", "per_object", "claims"}
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}")
    if not raw.get("rows"):
        raise ValueError(f"{path}: a sweep needs a non-empty 'rows' list")
    rows = []
    for i, row in enumerate(raw["rows"]):
        if not isinstance(row, Mapping) or "label" not in row:
            raise ValueError(f"{path}: rows[{i}] needs a 'label'")
        if set(row) - _ROW_KEYS:
            raise ValueError(f"{path}: rows[{i}]: unknown keys {sorted(set(row) - _ROW_KEYS)}")
        at_scale = row.get("at_scale")
        if at_scale is not None:
            if not isinstance(at_scale, Mapping) or not at_scale:
                raise ValueError(f"{path}: rows[{i}].at_scale must map scales to override lists")
            bad = sorted(set(map(str, at_scale)) - set(SCALES))
            if bad:
                raise ValueError(
                    f"{path}: rows[{i}].at_scale: unknown scales {bad} (known: {sorted(SCALES)})"
                )
            at_scale = tuple((str(k), tuple(str(o) for o in v or ())) for k, v in at_scale.items())
        rows.append(
            RowSpec(
                label=str(row["label"]),
                overrides=tuple(str(o) for o in row.get("overrides") or ()),
                published=row.get("published"),
                at_scale=at_scale,
            )
        )
    labels = [r.label for r in rows]
    if len(set(labels)) != len(labels):
        raise ValueError(f"{path}: row labels must be unique, got {labels}")
    claims = []
    for i, claim in enumerate(raw.get("claims") or ()):
        fields = {"claim", "better", "than", "grows_with"}
        if not isinstance(claim, Mapping) or not {"claim", "better", "than"} <= set(claim):
            raise ValueError(f"{path}: claims[{i}] needs 'claim', 'better' and 'than'")
        if set(claim) - fields:
            raise ValueError(f"{path}: claims[{i}]: unknown keys {sorted(set(claim) - fields)}")
        for side in ("better", "than"):
            if claim[side] not in labels:
                raise ValueError(
                    f"{path}: claims[{i}].{side} {claim[side]!r} is not a row label {labels}"
                )
        grows = claim.get("grows_with")
        if grows is not None and not any(_key_of(o) == grows for o in raw.get("overrides") or ()):
            raise ValueError(f"{path}: claims[{i}].grows_with {grows!r} is not a swept key")
        claims.append(
            ClaimSpec(str(claim["claim"]), str(claim["better"]), str(claim["than"]), grows)
        )
    return SweepSpec(
        name=str(raw.get("name", path.stem)),
        title=str(raw.get("title", path.stem)),
        rows=tuple(rows),
        overrides=tuple(str(o) for o in raw.get("overrides") or ()),
        published_table=raw.get("published"),
        per_object=bool(raw.get("per_object", True)),
        path=path,
        claims=tuple(claims),
    )


# --------------------------------------------------------------------------------------------
# Expansion
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class Job:
    """One training run of a sweep.

    ``params`` are the swept values other than the seed, as ``(key, value)`` pairs in sweep-file
    order (e.g. ``(("data.synthetic.lidar.strength", "0.25"),)``); ``overrides`` is the full
    override list that defines the job (scale preset first). ``error`` is set (and ``key`` is
    ``invalid-<hash of the overrides>``) when the overrides do not give a valid config: such a
    job is never launched, and its table cell says why.
    """

    sweep: str
    row: str
    params: tuple[tuple[str, str], ...]
    seed: str | None
    overrides: tuple[str, ...]
    key: str = ""
    error: str = ""


def _split_sweeps(overrides: Sequence[str]) -> list[list[str]]:
    """Each override as the list of its single-valued forms (one element unless it sweeps)."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(list(overrides))
    choices = []
    for text, o in zip(overrides, parsed):
        if o.is_sweep_override():
            choices.append([f"{o.get_key_element()}={v}" for v in o.sweep_string_iterator()])
        else:
            choices.append([text])
    return choices


def _key_of(override: str) -> str:
    return override.split("=", 1)[0].lstrip("~+")


def _value_of(override: str) -> str:
    return override.split("=", 1)[1] if "=" in override else ""


def replace_overrides(
    base: Sequence[str], replacements: Sequence[str], append: bool = True
) -> list[str]:
    """``base`` with every override whose key a replacement names swapped for the replacement
    (in place); replacements for keys not in ``base`` are appended (unless ``append=False``)."""
    by_key = {_key_of(r): r for r in replacements}
    out = [by_key.pop(_key_of(o), o) if _key_of(o) in by_key else o for o in base]
    return out + list(by_key.values()) if append else out


def job_overrides(
    spec: SweepSpec,
    row: RowSpec,
    scale: str,
    extra: Sequence[str] = (),
    replace: Sequence[str] = (),
) -> list[str]:
    """A row's override list, without repeated keys: the scale preset and the user's ``extra``
    overrides first, then the sweep's common overrides (with ``replace`` swapped in), then the
    row's; a later one of the same key replaces an earlier one (a sweep file that pins
    ``data.root=null`` keeps it whatever ``extra`` says)."""
    replace = [*SCALE_REPLACEMENTS.get(scale, ()), *replace]
    common = replace_overrides(spec.overrides, replace, append=False)
    return replace_overrides(replace_overrides([*SCALES[scale], *extra], common), row.overrides)


def expand(
    spec: SweepSpec, scale: str, *, extra: Sequence[str] = (), replace: Sequence[str] = ()
) -> list[Job]:
    """The jobs of ``spec`` at ``scale``, rows in file order, then swept values in order.

    ``extra`` overrides go to every job (e.g. ``data.root=...``); ``replace`` swaps the sweep's
    own overrides of the same key (e.g. ``seed=0`` runs one seed of a two-seed sweep) and is
    ignored by a sweep that has no override of that key.
    """
    if scale not in SCALES:
        raise ValueError(f"unknown scale {scale!r}; choose from {sorted(SCALES)}")
    spec = spec.at(scale)
    jobs = []
    for row in spec.rows:
        overrides = job_overrides(spec, row, scale, extra, replace)
        swept = [i for i, c in enumerate(_split_sweeps(overrides)) if len(c) > 1]
        for combo in itertools.product(*_split_sweeps(overrides)):
            seed = next((_value_of(o) for o in combo if _key_of(o) == "seed"), None)
            params = tuple(
                (_key_of(combo[i]), _value_of(combo[i]))
                for i in swept
                if _key_of(combo[i]) != "seed"
            )
            jobs.append(Job(spec.name, row.label, params, seed, tuple(combo)))
    return jobs


def multirun_commands(spec: SweepSpec, scale: str, extra: Sequence[str] = ()) -> list[str]:
    """The plain Hydra multirun command lines equivalent to ``spec`` (one per row)."""
    lines = []
    for row in spec.at(scale).rows:
        args = job_overrides(spec, row, scale, extra)
        lines.append("python src/train.py -m " + " ".join(_shell_quote(a) for a in args))
    return lines


def _shell_quote(arg: str) -> str:
    return f"'{arg}'" if any(c in arg for c in " ,()[]{}*$") else arg


# --------------------------------------------------------------------------------------------
# Job keys
# --------------------------------------------------------------------------------------------
_PATH_PLACEHOLDERS = {
    "root_dir": "<root>",
    "data_dir": "<data>",
    "log_dir": "<logs>",
    "output_dir": "<job>",
    "work_dir": "<cwd>",
}


def compose_job_configs(overrides_list: Sequence[Sequence[str]]) -> list[Any]:
    """The composed train configs of several override lists (paths filled with placeholders).

    One Hydra initialisation serves all of them (it dominates the cost of a compose).
    """
    from hydra import compose, initialize_config_dir
    from omegaconf import open_dict

    import dttd.lit.config  # noqa: F401  (registers the schemas and resolvers)

    configs = []
    with initialize_config_dir(config_dir=str(CONF_DIR), version_base="1.3"):
        for overrides in overrides_list:
            job_overrides = [o for o in overrides if not _key_of(o).startswith("hydra")]
            cfg = compose("train", overrides=job_overrides)
            with open_dict(cfg):
                for key, value in _PATH_PLACEHOLDERS.items():
                    cfg.paths[key] = value
            configs.append(cfg)
    return configs


def compose_job_config(overrides: Sequence[str]) -> Any:
    """The composed train config of one override list (see :func:`compose_job_configs`)."""
    return compose_job_configs([overrides])[0]


def identity_of(cfg: Any) -> dict:
    """The part of a composed config that determines a job's result, as plain Python.

    Resolved first, so ``model.gff`` (``${oc.select:gff,false}``) keeps what the dropped
    top-level ``gff`` flag said.
    """
    from omegaconf import OmegaConf

    from dttd.models.contract import full_model_config

    plain = cast(dict[str, Any], OmegaConf.to_container(cfg, resolve=True))  # a config: a dict
    # Constructor defaults written out: a default given explicitly or not is the same job.
    plain["model"] = full_model_config(plain["model"])
    for key in _IGNORED_KEYS:
        plain.pop(key, None)
    for key in _IGNORED_CALLBACKS:
        (plain.get("callbacks") or {}).pop(key, None)
    return plain


def _hash(obj: Any, n: int = 12) -> str:
    text = json.dumps(obj, sort_keys=True, default=str)
    return hashlib.sha256(text.encode()).hexdigest()[:n]


def config_fingerprint() -> str:
    """Hash of everything that shapes a composed config: ``conf/**`` and the schema module."""
    h = hashlib.sha256()
    files = [*sorted(CONF_DIR.rglob("*.yaml")), REPO / "src" / "dttd" / "lit" / "config.py"]
    for path in files:
        h.update(str(path.relative_to(REPO)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()[:16]


def _synthetic_dataset_name(cfg: Any) -> str | None:
    """``synthetic-<hash>`` of a composed config's generated dataset (None for real data)."""
    from omegaconf import OmegaConf

    from dttd.data.sources import get_source, synthetic_dataset_dir

    if not get_source(cfg.data.get("source")).generated or cfg.data.get("root"):
        return None
    synthetic = cast(dict[str, Any], OmegaConf.to_container(cfg.data.synthetic, resolve=True))
    return synthetic_dataset_dir("", synthetic).name


def _config_problem(overrides: Sequence[str]) -> str:
    """Why ``overrides`` cannot run (``""`` when they compose and validate), in one line."""
    try:
        cfg = compose_job_config(overrides)
        _validate(cfg)
    except Exception as err:  # Hydra and the schema raise several types; all mean "cannot run"
        return _one_line(err)
    return ""


def _validate(cfg: Any) -> None:
    """What ``src/train.py`` checks before any work (unknown keys, types, target arguments)."""
    from dttd.lit.config import TrainConfig, validate_config

    validate_config(cfg, TrainConfig)


def _one_line(err: BaseException) -> str:
    text = " ".join(line.strip() for line in str(err).splitlines() if line.strip())
    return f"{type(err).__name__}: {text}"[:600]


class KeyCache:
    """``overrides -> (job key, dataset name, error)``, persisted in ``<root>/job_keys.json``.

    Only valid jobs are cached; a job whose overrides do not compose or validate gets the key
    ``invalid-<hash of its overrides>`` and the error message (recomputed on every run).
    """

    def __init__(self, root: Path | None):
        self.path = None if root is None else Path(root) / "job_keys.json"
        self.fingerprint = config_fingerprint()
        self.entries: dict[str, list] = {}
        if self.path is not None and self.path.is_file():
            try:
                stored = json.loads(self.path.read_text())
            except json.JSONDecodeError:
                stored = {}
            if stored.get("fingerprint") == self.fingerprint:
                self.entries = stored.get("entries", {})

    def lookup_many(
        self, overrides_list: Sequence[Sequence[str]]
    ) -> list[tuple[str, str | None, str]]:
        """``(job key, synthetic dataset name or None, error or "")`` of each override list."""
        names = [json.dumps(list(o)) for o in overrides_list]
        new = list(dict.fromkeys(n for n in names if n not in self.entries))
        invalid: dict[str, list] = {}
        try:
            configs = compose_job_configs([json.loads(n) for n in new])
            for cfg in configs:
                _validate(cfg)
        except Exception:  # some job cannot run: find which, one by one (the others still run)
            configs = []
            for name in new:
                problem = _config_problem(json.loads(name))
                if problem:
                    invalid[name] = [f"invalid-{_hash(json.loads(name))}", None, problem]
                    configs.append(None)
                else:
                    configs.append(compose_job_config(json.loads(name)))
        for name, cfg in zip(new, configs):
            if cfg is not None:
                self.entries[name] = [_hash(identity_of(cfg)), _synthetic_dataset_name(cfg)]
        out = []
        for name in names:
            key, dataset, *_ = invalid.get(name) or self.entries[name]
            out.append((key, dataset, invalid[name][2] if name in invalid else ""))
        return out

    def save(self) -> None:
        if self.path is None:
            return
        self.path.parent.mkdir(parents=True, exist_ok=True)
        payload = {"fingerprint": self.fingerprint, "entries": self.entries}
        self.path.write_text(json.dumps(payload, indent=1) + "\n")


def assign_keys(jobs: Sequence[Job], cache: KeyCache) -> tuple[list[Job], dict[str, str | None]]:
    """``jobs`` with their keys filled in, and ``key -> synthetic dataset name``."""
    keyed, datasets = [], {}
    for job, (key, dataset, error) in zip(jobs, cache.lookup_many([j.overrides for j in jobs])):
        keyed.append(Job(job.sweep, job.row, job.params, job.seed, job.overrides, key, error))
        datasets[key] = dataset
    cache.save()
    return keyed, datasets


def unique_jobs(jobs: Iterable[Job]) -> list[Job]:
    """The first job of every key, in order (a job shared by several tables runs once)."""
    seen: dict[str, Job] = {}
    for job in jobs:
        seen.setdefault(job.key, job)
    return list(seen.values())


# --------------------------------------------------------------------------------------------
# Job directories and status
# --------------------------------------------------------------------------------------------
def job_dir(root: str | os.PathLike, key: str) -> Path:
    return Path(root) / "jobs" / key


@dataclass
class JobStatus:
    """``state``: done | failed | incomplete | missing; ``detail``: where to look."""

    state: str
    detail: str = ""
    seconds: float | None = None


def job_status(directory: str | os.PathLike) -> JobStatus:
    """What a job directory holds: finished results, a recorded failure, a partial run, nothing.

    A ``test/metrics.json`` that does not parse (a truncated write, a full disk) is not a result:
    the job counts as failed, and the next run of the sweep runs it again.
    """
    d = Path(directory)
    record = _read_record(d)
    seconds = record.get("seconds")
    metrics = d / "test" / "metrics.json"
    if metrics.is_file():
        if _metrics_readable(metrics):
            return JobStatus("done", str(metrics), seconds)
        return JobStatus("failed", f"unreadable {metrics} (truncated or corrupt)", seconds)
    if record.get("status") == "failed":
        code = record.get("returncode")
        return JobStatus("failed", f"{_exit_text(code)}, see {d / 'runner.log'}", seconds)
    if d.exists():
        return JobStatus("incomplete", f"interrupted or running, see {d}", seconds)
    return JobStatus("missing", "not run")


def _metrics_readable(path: Path) -> bool:
    try:
        metrics = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    return isinstance(metrics, dict) and isinstance(metrics.get("all"), dict)


def _exit_text(code: Any) -> str:
    """``exit 1``, or ``killed by SIGKILL`` for a job that a signal ended (the OOM killer, ...)."""
    if isinstance(code, int) and code < 0:
        try:
            name = signal.Signals(-code).name
        except ValueError:
            name = f"signal {-code}"
        return f"killed by {name}"
    return f"exit {code}"


def _read_record(d: Path) -> dict:
    try:
        return json.loads((d / "job.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def _write_record(d: Path, record: Mapping[str, Any]) -> None:
    atomic_write_text(d / "job.json", json.dumps(record, indent=2) + "\n")


# --------------------------------------------------------------------------------------------
# Running
# --------------------------------------------------------------------------------------------
@dataclass
class Plan:
    """What a run will do: the unique jobs, which are finished, which datasets are missing."""

    jobs: list[Job]
    todo: list[Job]
    running: list[Job]  # held by another live runner on this host
    invalid: list[Job]  # overrides that do not give a valid config: never launched
    datasets_to_generate: list[str]
    seconds_per_job: float
    seconds_per_dataset: float
    shared: dict[str, list[str]] = field(default_factory=dict)  # key -> "sweep: row" users
    workers: int = 1  # local jobs at once
    #: key -> expected seconds of each job to run: the median recorded time of the finished
    #: jobs of the same row (an equal-time row trains longer than its neighbours), else
    #: ``seconds_per_job``
    todo_seconds: dict[str, float] = field(default_factory=dict)
    #: recorded seconds of this plan's finished jobs (what they cost when they ran)
    done_seconds: list[float] = field(default_factory=list)

    def _job_seconds(self, job: Job) -> float:
        return self.todo_seconds.get(job.key, self.seconds_per_job)

    @property
    def estimate_seconds(self) -> float:
        """Wall time: the jobs ``workers`` at a time (their seconds are wall times measured
        with as many at once), the datasets one after another."""
        jobs = sum(self._job_seconds(job) for job in self.todo)
        longest = max((self._job_seconds(job) for job in self.todo), default=0.0)
        return (
            max(jobs / max(1, self.workers), longest)
            + len(self.datasets_to_generate) * self.seconds_per_dataset
        )

    @property
    def from_nothing_seconds(self) -> float:
        """Wall time of the whole plan from an empty root: the recorded times of its finished
        jobs plus the estimate of the others, ``workers`` at a time (datasets not counted)."""
        jobs = sum(self.done_seconds) + sum(self._job_seconds(job) for job in self.todo)
        jobs += len(self.running) * self.seconds_per_job
        return jobs / max(1, self.workers)


def _median(values: Sequence[float]) -> float | None:
    values = sorted(values)
    if not values:
        return None
    mid = len(values) // 2
    return values[mid] if len(values) % 2 else 0.5 * (values[mid - 1] + values[mid])


def plan_run(
    all_jobs: Sequence[Job],
    datasets: Mapping[str, str | None],
    root: Path,
    scale: str,
    data_dir: Path,
    workers: int = 1,
) -> Plan:
    """Deduplicate, find the unfinished jobs and the datasets they will generate, estimate."""
    jobs = unique_jobs(all_jobs)
    shared: dict[str, list[str]] = {}
    for job in all_jobs:
        shared.setdefault(job.key, []).append(f"{job.sweep}: {job.row}")
    invalid = [j for j in jobs if j.error]
    jobs_ok = [j for j in jobs if not j.error]
    status = {j.key: job_status(job_dir(root, j.key)) for j in jobs_ok}  # read once per job
    unfinished = [j for j in jobs_ok if status[j.key].state != "done"]
    running = [j for j in unfinished if running_elsewhere(job_dir(root, j.key))]
    todo = [j for j in unfinished if j not in running]
    missing = []
    for job in todo:
        name = datasets.get(job.key)
        if name and name not in missing and not _dataset_complete(data_dir / name):
            missing.append(name)
    measured = _median(finished_job_seconds(root))
    by_row: dict[str, list[float]] = {}
    done_seconds = []
    for job in jobs_ok:
        seconds = status[job.key].seconds
        if status[job.key].state == "done" and seconds:
            by_row.setdefault(job.row, []).append(float(seconds))
            done_seconds.append(float(seconds))
    todo_seconds = {j.key: s for j in todo if (s := _median(by_row.get(j.row, ()))) is not None}
    return Plan(
        jobs=jobs,
        todo=todo,
        running=running,
        invalid=invalid,
        datasets_to_generate=missing,
        seconds_per_job=measured or MEASURED_JOB_SECONDS[scale],
        seconds_per_dataset=MEASURED_DATASET_SECONDS[scale],
        shared=shared,
        workers=workers,
        todo_seconds=todo_seconds,
        done_seconds=done_seconds,
    )


def finished_job_seconds(root: Path) -> list[float]:
    """Recorded run times of every finished job under ``root`` (one root = one scale), also of
    jobs no sweep uses any more: the best guide to how long the next job takes here."""
    seconds = []
    for record_path in sorted(Path(root).glob("jobs/*/job.json")):
        status = job_status(record_path.parent)
        if status.state == "done" and status.seconds:
            seconds.append(float(status.seconds))
    return seconds


def running_elsewhere(directory: Path) -> bool:
    """True while another live runner on this host is running the job in ``directory`` (two
    ``make ablation`` at once then share the work instead of running a job twice)."""
    record = _read_record(directory)
    pid = record.get("runner_pid")
    if record.get("status") != "running" or not pid or pid == os.getpid():
        return False
    if record.get("host") != socket.gethostname():
        return False
    try:
        os.kill(int(pid), 0)
    except (ProcessLookupError, PermissionError, ValueError):
        return False
    return True


def _dataset_complete(root: Path) -> bool:
    try:
        return bool(json.loads((root / "generator_config.json").read_text()).get("complete"))
    except (OSError, json.JSONDecodeError):
        return False


def format_duration(seconds: float) -> str:
    if not math.isfinite(seconds):
        return "?"
    minutes, secs = divmod(round(seconds), 60)
    hours, minutes = divmod(minutes, 60)
    return f"{hours}h{minutes:02d}m" if hours else f"{minutes}m{secs:02d}s"


def describe_job(job: Job) -> str:
    params = " ".join(f"{k.rsplit('.', 1)[-1]}={v}" for k, v in job.params)
    seed = f" seed={job.seed}" if job.seed is not None else ""
    return f"{job.sweep}: {job.row}{' ' + params if params else ''}{seed}"


def job_command_overrides(
    job: Job, directory: Path, runtime: Sequence[str] = RUNTIME_OVERRIDES
) -> list[str]:
    """``job``'s overrides plus the result-neutral ones, resuming from ``last.ckpt`` if present."""
    overrides = [*job.overrides, *runtime]
    last = directory / "checkpoints" / "last.ckpt"
    if last.is_file():
        overrides.append(f"ckpt_path={last}")
    return overrides


def launch_command(
    job: Job, directory: Path, runtime: Sequence[str] = RUNTIME_OVERRIDES
) -> list[str]:
    """The ``src/train.py`` command line of ``job``, writing into ``directory``."""
    return [
        sys.executable,
        str(TRAIN_SCRIPT),
        *job_command_overrides(job, directory, runtime),
        f"hydra.run.dir={directory}",
    ]


def batch_command(jobs_file: Path, jobs_dir: Path, options: RunOptions) -> list[str]:
    """One Hydra multirun of the jobs listed in ``jobs_file`` through ``options.launcher``: the
    job-list sweeper (``hydra/sweeper=job_list``) gives each job its overrides and its own
    ``<jobs_dir>/<key>/`` directory."""
    return [
        sys.executable,
        str(TRAIN_SCRIPT),
        "-m",
        "hydra/sweeper=job_list",
        f"hydra.sweeper.jobs_file={jobs_file}",
        f"hydra/launcher={options.launcher}",
        f"hydra.sweep.dir={jobs_dir}",
        *options.launcher_options,
    ]


@dataclass(frozen=True)
class RunOptions:
    """How jobs are launched (none of it changes a job's key)."""

    runtime: tuple[str, ...] = RUNTIME_OVERRIDES
    launcher: str | None = None
    #: ``hydra.launcher.*`` settings of the one multirun (e.g. ``hydra.launcher.n_jobs=2``)
    launcher_options: tuple[str, ...] = ()
    timeout: float | None = None  # seconds per job; with a launcher, for the whole batch
    threads: int | None = None  # OMP/torch threads per job (None: torch's default)
    #: local jobs run at once (no launcher); with more than one, each job gets
    #: ``usable_cores() // workers`` threads unless ``threads`` is set
    workers: int = 1
    #: where the jobs' synthetic datasets live (``paths.data_dir``); a batch generates the
    #: missing ones here before it starts (None: the repository's ``data/``)
    data_dir: Path | None = None


def _prepare_job_dir(job: Job, root: Path) -> Path:
    """``<root>/jobs/<key>/``, created; a corrupt result of an earlier run is kept for
    inspection as ``metrics.json.corrupt`` and never counted as done."""
    if job.error:
        raise ValueError(f"{describe_job(job)}: invalid config, not launched: {job.error}")
    directory = job_dir(root, job.key)
    directory.mkdir(parents=True, exist_ok=True)
    metrics = directory / "test" / "metrics.json"
    if metrics.is_file() and not _metrics_readable(metrics):
        os.replace(metrics, metrics.with_name("metrics.json.corrupt"))
    return directory


def _start_record(job: Job, **extra: Any) -> dict[str, Any]:
    """``job.json`` of a job being started: what it is, who runs it, since when."""
    return {
        "key": job.key, "sweep": job.sweep, "row": job.row, "params": dict(job.params),
        "seed": job.seed, "overrides": list(job.overrides), **extra, "status": "running",
        "runner_pid": os.getpid(), "host": socket.gethostname(),
        "started": time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    }  # fmt: skip


def run_job(job: Job, root: Path, options: RunOptions = RunOptions()) -> JobStatus:
    """Run one job to completion in ``<root>/jobs/<key>/``; its output goes to ``runner.log``."""
    directory = _prepare_job_dir(job, root)
    metrics = directory / "test" / "metrics.json"
    command = launch_command(job, directory, options.runtime)
    record = _start_record(job, command=command)
    _write_record(directory, record)
    start = time.perf_counter()
    env = {**os.environ, "WANDB_MODE": os.environ.get("WANDB_MODE", "offline")}
    if options.threads:
        env["OMP_NUM_THREADS"] = str(options.threads)
    with open(directory / "runner.log", "a", encoding="utf-8") as log:
        log.write(f"$ {' '.join(command)}\n")
        log.flush()
        try:
            proc = subprocess.run(
                command,
                cwd=REPO,
                stdout=log,
                stderr=subprocess.STDOUT,
                env=env,
                timeout=options.timeout,
            )
            returncode = proc.returncode
        except subprocess.TimeoutExpired:
            log.write(f"\nkilled by the sweep runner after {options.timeout} s\n")
            returncode = -9
    seconds = round(time.perf_counter() - start, 1)
    finished = _metrics_readable(metrics)
    record.update(
        status="done" if returncode == 0 and finished else "failed",
        returncode=returncode,
        seconds=seconds,
        finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    )
    _write_record(directory, record)
    return job_status(directory)


def usable_cores() -> int:
    """CPU cores this process may run on (its affinity mask, not the machine's count)."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def run_jobs(
    plan: Plan,
    root: Path,
    options: RunOptions = RunOptions(),
    echo: Callable[[str], None] = print,
) -> dict[str, JobStatus]:
    """Run ``plan.todo`` locally, ``options.workers`` at a time, printing progress and a running
    ETA; with a launcher (``options.launcher``), hand them all to it at once
    (:func:`launch_batch`).

    With several workers the missing synthetic datasets are generated first, one after the
    other (two jobs would otherwise generate the same one into the same folder at once), and
    each job gets an equal share of the cores. A failing job is recorded and the sweep goes on:
    the tables mark it as failed.
    """
    if options.launcher:
        return launch_batch(plan, root, options, echo)
    workers = max(1, min(options.workers, len(plan.todo) or 1))
    if workers > 1:
        if options.threads is None:
            options = dataclasses.replace(options, threads=max(1, usable_cores() // workers))
        generate_missing_datasets(plan.todo, options.data_dir or REPO / "data", echo)
        echo(f"running {len(plan.todo)} jobs, {workers} at a time, {options.threads} "
             f"thread(s) each")  # fmt: skip
    results: dict[str, JobStatus] = {}
    total = len(plan.todo)
    per_job = plan.seconds_per_job
    durations: list[float] = []
    started = time.perf_counter()
    lock = threading.Lock()
    queue = iter(enumerate(plan.todo, start=1))
    done = 0

    def next_job() -> Job | None:
        # Another runner on this host (a second `make ablation`) may have taken or finished a
        # job since this plan was made: the runners share the work instead of repeating it.
        with lock:
            for i, job in queue:
                directory = job_dir(root, job.key)
                if running_elsewhere(directory) or job_status(directory).state == "done":
                    echo(f"[{i}/{total}] {describe_job(job)}: taken by another runner, skipped")
                    continue
                echo(f"[{i}/{total}] {describe_job(job)}  -> jobs/{job.key}")
                return job
        return None

    errors: list[BaseException] = []

    def worker() -> None:
        nonlocal per_job, done
        while not errors and (job := next_job()) is not None:
            try:
                status = run_job(job, root, options)
            except BaseException as err:  # the runner's own failure: stop, report after join
                errors.append(err)
                return
            with lock:
                results[job.key] = status
                done += 1
                if status.seconds:
                    durations.append(status.seconds)
                per_job = _median(durations) or per_job
                remaining = max(0, total - done) * per_job / workers
                elapsed = time.perf_counter() - started
                detail = "" if status.state == "done" else f" ({status.detail})"
                echo(
                    f"      {describe_job(job) + ': ' if workers > 1 else ''}{status.state}"
                    f"{detail} in {format_duration(status.seconds or 0)}; elapsed "
                    f"{format_duration(elapsed)}, about {format_duration(remaining)} left"
                )

    if workers == 1:
        worker()
    else:
        threads = [threading.Thread(target=worker, daemon=True) for _ in range(workers)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
    if errors:
        raise errors[0]
    return results


def generate_missing_datasets(
    jobs: Sequence[Job], data_dir: Path, echo: Callable[[str], None] = print
) -> list[Path]:
    """Generate every synthetic dataset ``jobs`` need that is not complete yet, one after the
    other, before a batch starts: jobs that run at once (joblib, SLURM) would otherwise each
    generate the same dataset into the same directory at the same time."""
    from omegaconf import OmegaConf

    from dttd.data.synthetic import SyntheticConfig, generate_dataset

    made, seen = [], set()
    for job, cfg in zip(jobs, compose_job_configs([j.overrides for j in jobs])):
        name = _synthetic_dataset_name(cfg)
        if name is None or name in seen:
            continue
        seen.add(name)
        root = Path(data_dir) / name
        if _dataset_complete(root):
            continue
        echo(f"generating {root} for the batch (first used by {describe_job(job)})")
        synthetic = cast(dict[str, Any], OmegaConf.to_container(cfg.data.synthetic, resolve=True))
        workers = int(cfg.data.get("generator_workers") or 1)
        generate_dataset(
            root, SyntheticConfig.from_dict(synthetic), workers=workers, progress=False
        )
        made.append(root)
    return made


def _job_seconds(directory: Path) -> float | None:
    """A batch job's wall time, from its own files: the resolved config (written at its start)
    to its test metrics (its end)."""
    try:
        start = (directory / "config_resolved.yaml").stat().st_mtime
        end = (directory / "test" / "metrics.json").stat().st_mtime
    except OSError:
        return None
    return round(end - start, 1) if end >= start else None


def launch_batch(
    plan: Plan,
    root: Path,
    options: RunOptions,
    echo: Callable[[str], None] = print,
) -> dict[str, JobStatus]:
    """Hand every job of ``plan.todo`` to ``options.launcher`` in one Hydra multirun.

    The job list goes to ``<root>/launches/<time>.json`` and the multirun's output to the
    ``.log`` beside it; each job writes to ``<root>/jobs/<key>/`` as in a local run, so finished
    jobs are found by the same rule (``test/metrics.json``) and a rerun resumes the others.
    """
    if not options.launcher:
        raise ValueError("launch_batch needs options.launcher (e.g. joblib, submitit_slurm)")
    launches = Path(root) / "launches"
    launches.mkdir(parents=True, exist_ok=True)
    stamp = time.strftime("%Y%m%d-%H%M%S")
    jobs_file, log_path = launches / f"{stamp}.json", launches / f"{stamp}.log"
    entries: list[dict[str, Any]] = []
    records: dict[str, dict[str, Any]] = {}
    for job in plan.todo:
        directory = _prepare_job_dir(job, root)
        overrides = job_command_overrides(job, directory, options.runtime)
        entries.append({"overrides": overrides, "subdir": job.key})
        records[job.key] = _start_record(job, launcher=options.launcher, batch=str(jobs_file))
        _write_record(directory, records[job.key])
    atomic_write_text(jobs_file, json.dumps(entries, indent=1) + "\n")
    generate_missing_datasets(plan.todo, options.data_dir or REPO / "data", echo)
    command = batch_command(jobs_file, Path(root) / "jobs", options)
    echo(f"handing {len(entries)} jobs to the {options.launcher} launcher in one multirun "
         f"(log: {log_path})")  # fmt: skip
    env = {**os.environ, "WANDB_MODE": os.environ.get("WANDB_MODE", "offline")}
    if options.threads:
        env["OMP_NUM_THREADS"] = str(options.threads)
    with open(log_path, "w", encoding="utf-8") as log:
        log.write(f"$ {' '.join(command)}\n")
        log.flush()
        try:
            proc = subprocess.run(command, cwd=REPO, stdout=log, stderr=subprocess.STDOUT,
                                  env=env, timeout=options.timeout)  # fmt: skip
            returncode = proc.returncode
        except subprocess.TimeoutExpired:
            log.write(f"\nkilled by the sweep runner after {options.timeout} s\n")
            returncode = -9
    results: dict[str, JobStatus] = {}
    for job in plan.todo:
        directory = job_dir(root, job.key)
        finished = _metrics_readable(directory / "test" / "metrics.json")
        record = records[job.key]
        record.update(
            status="done" if finished else "failed",
            returncode=0 if finished else (returncode or 1),
            seconds=_job_seconds(directory),
            finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            log=str(log_path),
        )
        _write_record(directory, record)
        results[job.key] = job_status(directory)
        state = results[job.key].state
        error = directory / "launch_error.txt"
        where = error if error.is_file() else log_path
        echo(f"  {describe_job(job)}: {state}" + ("" if finished else f" (see {where})"))
    return results
