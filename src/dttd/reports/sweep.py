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

This module is the runner (local workers, one process per job, or a launcher batch) and the
one import of the sweep API; its parts live beside it: ``sweep_spec`` (the files),
``job_keys`` (expansion, identity, keys), ``job_status`` (directories, records), ``plan``
(what a run will do, the estimate).
"""

from __future__ import annotations

import dataclasses
import json
import os
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, cast

from dttd.reports.job_keys import (  # noqa: F401  (the sweep API, one import)
    Job,
    KeyCache,
    assign_keys,
    compose_job_config,
    compose_job_configs,
    expand,
    identity_of,
    job_overrides,
    multirun_commands,
    replace_overrides,
    synthetic_dataset_name,
    unique_jobs,
)
from dttd.reports.job_status import (
    JobStatus,
    job_dir,
    job_status,
    metrics_readable,
    write_record,
)
from dttd.reports.plan import (  # noqa: F401
    DEFAULT_WORKERS,
    MEASURED_DATASET_SECONDS,
    MEASURED_JOB_SECONDS,
    Plan,
    dataset_complete,
    describe_job,
    finished_job_seconds,
    format_duration,
    median_of,
    plan_run,
    running_elsewhere,
)
from dttd.reports.sweep_spec import (  # noqa: F401
    CONF_DIR,
    REPO,
    RUNTIME_OVERRIDES,
    SCALE_REPLACEMENTS,
    SCALES,
    SWEEPS_DIR,
    TRAIN_SCRIPT,
    ClaimSpec,
    RowSpec,
    SweepSpec,
    load_sweep,
)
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
    #: GPU ids for the local workers: worker i runs its jobs with
    #: ``CUDA_VISIBLE_DEVICES=gpus[i % len(gpus)]`` (None: the environment's, untouched)
    gpus: tuple[str, ...] | None = None
    #: the one GPU this runner's jobs see (set per worker by :func:`run_jobs` from ``gpus``)
    device: str | None = None


def _prepare_job_dir(job: Job, root: Path) -> Path:
    """``<root>/jobs/<key>/``, created; a corrupt result of an earlier run is kept for
    inspection as ``metrics.json.corrupt`` and never counted as done."""
    if job.error:
        raise ValueError(f"{describe_job(job)}: invalid config, not launched: {job.error}")
    directory = job_dir(root, job.key)
    directory.mkdir(parents=True, exist_ok=True)
    metrics = directory / "test" / "metrics.json"
    if metrics.is_file() and not metrics_readable(metrics):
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
    write_record(directory, record)
    start = time.perf_counter()
    env = {**os.environ, "WANDB_MODE": os.environ.get("WANDB_MODE", "offline")}
    if options.threads:
        env["OMP_NUM_THREADS"] = str(options.threads)
    if options.device is not None:
        env["CUDA_VISIBLE_DEVICES"] = options.device
        record["gpu"] = options.device
        write_record(directory, record)
    with open(directory / "runner.log", "a", encoding="utf-8") as log:
        prefix = f"CUDA_VISIBLE_DEVICES={options.device} " if options.device is not None else ""
        log.write(f"$ {prefix}{' '.join(command)}\n")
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
    finished = metrics_readable(metrics)
    record.update(
        status="done" if returncode == 0 and finished else "failed",
        returncode=returncode,
        seconds=seconds,
        finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
    )
    write_record(directory, record)
    return job_status(directory)


def visible_gpus() -> tuple[str, ...]:
    """The CUDA devices this process may use, as ids for ``CUDA_VISIBLE_DEVICES``: the
    variable's own list where it is set, else ``0..n-1`` for torch's device count (none
    without CUDA)."""
    listed = os.environ.get("CUDA_VISIBLE_DEVICES")
    if listed is not None:
        return tuple(d.strip() for d in listed.split(",") if d.strip() and d.strip() != "-1")
    try:
        import torch

        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
    except Exception:  # a broken CUDA install: run without GPUs rather than fail the sweep
        count = 0
    return tuple(str(i) for i in range(count))


def parse_gpus(text: str) -> tuple[str, ...]:
    """``--gpus 0,1,3`` -> ``("0", "1", "3")``; ids must be non-negative integers (or GPU
    UUIDs, ``GPU-...``/``MIG-...``), no repeats."""
    ids = tuple(part.strip() for part in text.split(",") if part.strip())
    bad = [i for i in ids if not (i.isdigit() or i.startswith(("GPU-", "MIG-")))]
    if not ids or bad or len(set(ids)) != len(ids):
        raise ValueError(
            f"--gpus {text!r}: give a comma-separated list of distinct GPU ids, e.g. 0,1"
            + (f" ({', '.join(bad)} is not one)" if bad else "")
        )
    return ids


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
    each job gets an equal share of the cores. With ``options.gpus``, worker ``i`` runs every
    one of its jobs on GPU ``gpus[i % len(gpus)]`` (``CUDA_VISIBLE_DEVICES``; recorded as the
    job's ``gpu``), so N workers on N GPUs use one each. A failing job is recorded and the sweep
    goes on: the tables mark it as failed.
    """
    if options.launcher:
        return launch_batch(plan, root, options, echo)
    workers = max(1, min(options.workers, len(plan.todo) or 1))
    gpus = options.gpus if options.gpus is not None else ()
    if gpus:
        echo("GPUs: " + ", ".join(f"worker {i} -> CUDA_VISIBLE_DEVICES={gpus[i % len(gpus)]}"
                                   for i in range(workers)))  # fmt: skip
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

    def worker(index: int = 0) -> None:
        nonlocal per_job, done
        own = options if not gpus else dataclasses.replace(options, device=gpus[index % len(gpus)])
        while not errors and (job := next_job()) is not None:
            try:
                status = run_job(job, root, own)
            except BaseException as err:  # the runner's own failure: stop, report after join
                errors.append(err)
                return
            with lock:
                results[job.key] = status
                done += 1
                if status.seconds:
                    durations.append(status.seconds)
                per_job = median_of(durations) or per_job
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
        threads = [threading.Thread(target=worker, args=(i,), daemon=True) for i in range(workers)]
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
        name = synthetic_dataset_name(cfg)
        if name is None or name in seen:
            continue
        seen.add(name)
        root = Path(data_dir) / name
        if dataset_complete(root):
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


#: launcher name prefix -> the Hydra plugin module it needs (pyproject.toml's ``launchers`` extra)
LAUNCHER_PLUGINS = {"joblib": "hydra_plugins.hydra_joblib_launcher",
                    "slurm": "hydra_plugins.hydra_submitit_launcher",
                    "submitit": "hydra_plugins.hydra_submitit_launcher"}  # fmt: skip


def check_launcher_installed(launcher: str) -> None:
    """Refuse, before any job is prepared, a launcher whose Hydra plugin is not installed."""
    import importlib.util

    for prefix, module in LAUNCHER_PLUGINS.items():
        if launcher.startswith(prefix) and importlib.util.find_spec(module) is None:
            raise ValueError(
                f"--launcher {launcher} needs the Hydra plugin {module}, which is not installed: "
                "pip install -e '.[launchers]' (make install includes it)"
            )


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
    check_launcher_installed(options.launcher)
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
        write_record(directory, records[job.key])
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
        finished = metrics_readable(directory / "test" / "metrics.json")
        record = records[job.key]
        record.update(
            status="done" if finished else "failed",
            returncode=0 if finished else (returncode or 1),
            seconds=_job_seconds(directory),
            finished=time.strftime("%Y-%m-%dT%H:%M:%S%z"),
            log=str(log_path),
        )
        write_record(directory, record)
        results[job.key] = job_status(directory)
        state = results[job.key].state
        error = directory / "launch_error.txt"
        where = error if error.is_file() else log_path
        echo(f"  {describe_job(job)}: {state}" + ("" if finished else f" (see {where})"))
    return results
