"""A job's directory and its state: finished (``test/metrics.json`` readable), failed (with
its exit), interrupted or running, from what the runner recorded (``job.json``)."""

from __future__ import annotations

import json
import os
import signal
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from dttd.utils.io import atomic_write_text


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
    record = read_record(d)
    seconds = record.get("seconds")
    metrics = d / "test" / "metrics.json"
    if metrics.is_file():
        if metrics_readable(metrics):
            return JobStatus("done", str(metrics), seconds)
        return JobStatus("failed", f"unreadable {metrics} (truncated or corrupt)", seconds)
    if record.get("status") == "failed":
        code = record.get("returncode")
        return JobStatus("failed", f"{_exit_text(code)}, see {d / 'runner.log'}", seconds)
    if d.exists():
        return JobStatus("incomplete", f"interrupted or running, see {d}", seconds)
    return JobStatus("missing", "not run")


def metrics_readable(path: Path) -> bool:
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


def read_record(d: Path) -> dict:
    try:
        return json.loads((d / "job.json").read_text())
    except (OSError, json.JSONDecodeError):
        return {}


def write_record(d: Path, record: Mapping[str, Any]) -> None:
    atomic_write_text(d / "job.json", json.dumps(record, indent=2) + "\n")
