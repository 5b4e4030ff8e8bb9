"""Shared pieces of the training / checkpoint reliability tests: tiny configs and CLI runs."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import pytest
import torch
from omegaconf import DictConfig

import dttd.lit.config  # noqa: F401  (registers schemas and resolvers)

from ..compose import compose_config

REPO = Path(__file__).resolve().parents[2]
HERE = Path(__file__).resolve().parent
TINY = ("experiment=tiny", "logger=none", "callbacks.progress_bar.refresh_rate=0")
_DATA: dict[str, Path] = {}


def compose_train(overrides: Sequence[str], output_dir: Path, data_dir: Path) -> DictConfig:
    """A tiny training config (``overrides`` replace the tiny defaults of the same key)."""
    groups = {o.split("=", 1)[0] for o in overrides}
    base = [o for o in TINY if o.split("=", 1)[0] not in groups]
    return compose_config([*base, *overrides], output_dir, data_dir)


def tiny_data(tmp_path_factory) -> Path:
    """The tiny synthetic dataset, generated once per session."""
    if "dir" not in _DATA:
        from hydra.utils import instantiate

        data_dir = tmp_path_factory.mktemp("data")
        dm = instantiate(compose_train((), tmp_path_factory.mktemp("gen"), data_dir).data)
        dm.prepare_data()
        _DATA["dir"] = data_dir
    return _DATA["dir"]


@pytest.fixture
def one_thread():
    """One thread and torch's native kernels: seeded CPU runs agree bit for bit (as the CLI runs
    of the suite, which run with OMP_NUM_THREADS=1)."""
    threads, mkldnn = torch.get_num_threads(), torch.backends.mkldnn.enabled
    torch.set_num_threads(1)
    torch.backends.mkldnn.enabled = False
    yield
    torch.set_num_threads(threads)
    torch.backends.mkldnn.enabled = mkldnn


def run_train_cli(
    run_dir: Path, data_dir: Path, *overrides: str, timeout: float = 240
) -> subprocess.CompletedProcess:
    """``src/train.py`` of the tiny preset in ``run_dir`` (stdout is a pipe, not a terminal)."""
    env = {
        **os.environ,
        "WANDB_MODE": "offline",
        "WANDB_SILENT": "true",
        "OMP_NUM_THREADS": "1",
        "PYTHONPATH": os.pathsep.join([str(HERE), os.environ.get("PYTHONPATH", "")]),
    }
    return subprocess.run(
        [
            sys.executable,
            str(REPO / "src" / "train.py"),
            *TINY,
            f"paths.data_dir={data_dir}",
            f"hydra.run.dir={run_dir}",
            *overrides,
        ],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=env,
    )


def read_test_metrics(run_dir: Path) -> dict:
    return json.loads((Path(run_dir) / "test" / "metrics.json").read_text())["all"]


def weights(path: Path) -> dict:
    return torch.load(path, weights_only=True)["state_dict"]


def same_weights(a: dict, b: dict) -> bool:
    return a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a)


def stray_temporaries(run_dir: Path) -> list[Path]:
    return sorted((Path(run_dir) / "checkpoints").glob(".*.tmp*"))
