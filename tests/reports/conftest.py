"""Fixtures of the report tests: one tiny sweep run shared by the CLI, figure and notebook tests."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]


def run_reports(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    """``python -m dttd.reports <args>`` as a user runs it; fails the test with its output."""
    env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", "OMP_NUM_THREADS": "1"}
    proc = subprocess.run([sys.executable, "-m", "dttd.reports", *args], cwd=REPO,
                          capture_output=True, text=True, timeout=timeout, env=env)  # fmt: skip
    if proc.returncode != 0:
        raise AssertionError(
            f"dttd.reports {' '.join(args)} exited {proc.returncode}\n"
            f"--- stdout ---\n{proc.stdout[-6000:]}\n--- stderr ---\n{proc.stderr[-6000:]}"
        )
    return proc


@pytest.fixture(scope="session")
def tiny_gff_sweep(tmp_path_factory):
    """The GFF sweep at the tiny scale, one seed: ``(sweep root, reports dir, data dir, stdout)``."""
    base = tmp_path_factory.mktemp("tiny_sweep")
    root, reports, data = base / "sweeps", base / "reports", base / "data"
    proc = run_reports("run", "ablation_gff", "--scale", "tiny", "--set", "seed=0",
                       "--root", str(root), "--reports", str(reports), "--data-dir", str(data),
                       "--threads", "1")  # fmt: skip
    return root, reports, data, proc.stdout
