"""From a sweep to its jobs, and a job's identity: expansion of the swept overrides, the job's
composed config with what does not change its result removed, and its hash, the job key (the
directory a job runs in, shared by every table that needs the same job). Keys are cached in
``<root>/job_keys.json``, keyed by a hash of ``conf/`` and the config schemas."""

from __future__ import annotations

import hashlib
import itertools
import json
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from dttd.reports.sweep_spec import (
    CONF_DIR,
    REPO,
    SCALE_REPLACEMENTS,
    SCALES,
    RowSpec,
    SweepSpec,
    override_key,
    override_value,
)

#: Config keys that do not change a job's result, removed before hashing.
_IGNORED_KEYS = ("hydra", "paths", "logger", "extras", "task_name", "tags", "gff", "ckpt_path")
_IGNORED_CALLBACKS = ("progress_bar", "model_summary", "text_progress")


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
    #: seconds of training the job is built to spend (a cosine over its ``trainer.max_time``:
    #: it trains until the time is up), None for a job that ends by its steps
    budget_s: float | None = None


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


def replace_overrides(
    base: Sequence[str], replacements: Sequence[str], append: bool = True
) -> list[str]:
    """``base`` with every override whose key a replacement names swapped for the replacement
    (in place); replacements for keys not in ``base`` are appended (unless ``append=False``)."""
    by_key = {override_key(r): r for r in replacements}
    out = [by_key.pop(override_key(o), o) if override_key(o) in by_key else o for o in base]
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
            seed = next((override_value(o) for o in combo if override_key(o) == "seed"), None)
            params = tuple(
                (override_key(combo[i]), override_value(combo[i]))
                for i in swept
                if override_key(combo[i]) != "seed"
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
            job_overrides = [o for o in overrides if not override_key(o).startswith("hydra")]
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


def time_budget_seconds(cfg: Any) -> float | None:
    """The seconds of training a composed config is built to spend: its ``trainer.max_time``
    (``"DD:HH:MM:SS"``) when its cosine runs over that budget (``optim.cosine_over=budget``, the
    main job's kind: it trains until the time is up); None otherwise (a job that ends by its
    steps, where ``max_time`` is only a safety net)."""
    max_time = cfg.trainer.get("max_time")
    if cfg.optim.get("cosine_over") != "budget" or not isinstance(max_time, str):
        return None
    try:
        days, hours, minutes, seconds = (float(part) for part in max_time.split(":"))
    except ValueError:
        return None
    return ((days * 24 + hours) * 60 + minutes) * 60 + seconds


def synthetic_dataset_name(cfg: Any) -> str | None:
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
    ) -> list[tuple[str, str | None, str, float | None]]:
        """``(job key, synthetic dataset name or None, error or "", training budget in seconds
        or None)`` of each override list (:func:`time_budget_seconds`)."""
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
                self.entries[name] = [
                    _hash(identity_of(cfg)), synthetic_dataset_name(cfg), time_budget_seconds(cfg)
                ]  # fmt: skip
        out: list[tuple[str, str | None, str, float | None]] = []
        for name in names:
            if name in invalid:
                key, dataset, error = invalid[name]
                out.append((key, dataset, error, None))
            else:
                key, dataset, *budget = self.entries[name]
                out.append((key, dataset, "", budget[0] if budget else None))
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
    looked_up = cache.lookup_many([j.overrides for j in jobs])
    for job, (key, dataset, error, budget) in zip(jobs, looked_up):
        keyed.append(
            Job(job.sweep, job.row, job.params, job.seed, job.overrides, key, error, budget)
        )
        datasets[key] = dataset
    cache.save()
    return keyed, datasets


def unique_jobs(jobs: Iterable[Job]) -> list[Job]:
    """The first job of every key, in order (a job shared by several tables runs once)."""
    seen: dict[str, Job] = {}
    for job in jobs:
        seen.setdefault(job.key, job)
    return list(seen.values())
