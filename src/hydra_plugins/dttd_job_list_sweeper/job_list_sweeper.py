"""A Hydra sweeper that launches a given list of jobs as one batch.

Hydra's basic sweeper launches the cartesian product of the swept overrides; a sweep table's
pending jobs are an arbitrary list (different models, data, seeds, some already finished). The
sweep runner (``python -m dttd.reports run --launcher ...``) writes that list to a JSON file,
``[{"overrides": [...], "subdir": "<job key>"}, ...]``, and starts one multirun:

    python src/train.py -m hydra/sweeper=job_list hydra.sweeper.jobs_file=<file>
        hydra/launcher=<launcher> hydra.sweep.dir=<root>/jobs

The launcher (joblib, submitit/SLURM, ...) receives every job at once, and each job writes to
``<root>/jobs/<key>/``, the directory the runner reads its results from.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from hydra.core.plugins import Plugins
from hydra.core.utils import JobStatus
from hydra.plugins.sweeper import Sweeper
from hydra.types import HydraContext, TaskFunction
from omegaconf import DictConfig


def read_jobs_file(path: str | Path) -> list[dict[str, Any]]:
    """The job list: each entry ``{"overrides": [str, ...], "subdir": str}``; a clear error
    naming the file otherwise."""
    try:
        jobs = json.loads(Path(path).read_text())
    except (OSError, json.JSONDecodeError) as err:
        raise ValueError(f"job list {path}: cannot read it ({err})") from err
    if not isinstance(jobs, list) or not jobs:
        raise ValueError(f"job list {path}: expected a non-empty JSON list of jobs")
    for i, job in enumerate(jobs):
        if not isinstance(job, dict) or not isinstance(job.get("overrides"), list):
            raise ValueError(f"job list {path}: entry {i} needs an 'overrides' list")
        if not isinstance(job.get("subdir"), str) or not job["subdir"]:
            raise ValueError(f"job list {path}: entry {i} needs a non-empty 'subdir'")
    return jobs


class JobListSweeper(Sweeper):
    """Launch the jobs of ``jobs_file`` (one override list and output subdirectory each)."""

    def __init__(self, jobs_file: str | None = None) -> None:
        self.jobs_file = jobs_file
        self.launcher: Any = None
        self.config: DictConfig | None = None

    def setup(
        self, *, hydra_context: HydraContext, task_function: TaskFunction, config: DictConfig
    ) -> None:
        self.config = config
        self.launcher = Plugins.instance().instantiate_launcher(
            hydra_context=hydra_context, task_function=task_function, config=config
        )

    def sweep(self, arguments: Sequence[str]) -> Any:
        if not self.jobs_file:
            raise ValueError("hydra/sweeper=job_list needs hydra.sweeper.jobs_file=<file>")
        jobs = read_jobs_file(self.jobs_file)
        batch = [
            [*arguments, *job["overrides"], f"hydra.sweep.subdir={job['subdir']}"] for job in jobs
        ]
        returns = self.launcher.launch(batch, initial_job_idx=0)
        # Every job runs even when one fails (Hydra's basic sweeper stops at the first failure);
        # a failure is written into its own directory for the sweep runner and the user.
        sweep_dir = Path(str(self.config.hydra.sweep.dir)) if self.config is not None else None
        for job, ret in zip(jobs, returns):
            if getattr(ret, "status", None) == JobStatus.FAILED and sweep_dir is not None:
                error = getattr(ret, "_return_value", None)
                path = sweep_dir / job["subdir"] / "launch_error.txt"
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(f"{type(error).__name__}: {error}\n", encoding="utf-8")
        return returns
