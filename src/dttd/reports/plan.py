"""What a sweep run will do before it starts: the unique jobs, which are finished, running
elsewhere or invalid, the datasets to generate, and the time it will take (from the root's own
finished jobs, else a measured default per scale)."""

from __future__ import annotations

import json
import math
import os
import socket
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from dttd.reports.job_keys import Job, unique_jobs
from dttd.reports.job_status import job_dir, job_status, read_record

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
#: Seconds a job with a time budget (``Job.budget_s``, the main job's kind) spends beside its
#: training: loading and caching its crops and the test stage (the main job's two test splits
#: with the BOP scores took 53 s of evaluation, the crops about 40 s).
BUDGETED_JOB_EXTRA_SECONDS = 100.0
#: Local jobs at once (``--workers``) by default, at most one per usable core. On the 2-core
#: development machine two single-threaded jobs get more done than one job with two threads
#: (docs/results/cpu/README.md, "Wall times"; the probe, ``tools/probe_sweep_threads.py``, is
#: retired: ``git show 22ade90:tools/probe_sweep_threads.py``); a GPU job (paper) takes the
#: whole device.
DEFAULT_WORKERS: dict[str, int] = {"cpu": 2, "smoke": 2, "tiny": 1, "paper": 1}
#: Seconds to generate one synthetic dataset at each scale (the first job on it pays them):
#: cpu: 500 frames of 320x240 in 16-17 s with 2 workers, plus indexing.
MEASURED_DATASET_SECONDS: dict[str, float] = {
    "cpu": 40.0,
    "smoke": 12.0,
    "tiny": 5.0,
    "paper": 600.0,
}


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
        """The recorded median of the job's row, else its time budget plus the test stage (a
        budgeted job trains until its time is up), else ``seconds_per_job``."""
        if job.key in self.todo_seconds:
            return self.todo_seconds[job.key]
        if job.budget_s is not None:
            return job.budget_s + BUDGETED_JOB_EXTRA_SECONDS
        return self.seconds_per_job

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
        jobs += sum(self._job_seconds(job) for job in self.running)
        return jobs / max(1, self.workers)


def median_of(values: Sequence[float]) -> float | None:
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
        if name and name not in missing and not dataset_complete(data_dir / name):
            missing.append(name)
    measured = median_of(finished_job_seconds(root))
    by_row: dict[str, list[float]] = {}
    done_seconds = []
    for job in jobs_ok:
        seconds = status[job.key].seconds
        if status[job.key].state == "done" and seconds:
            by_row.setdefault(job.row, []).append(float(seconds))
            done_seconds.append(float(seconds))
    todo_seconds = {j.key: s for j in todo if (s := median_of(by_row.get(j.row, ()))) is not None}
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
    record = read_record(directory)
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


def dataset_complete(root: Path) -> bool:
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
