"""Fixtures of the experiment-platform tests: composed tiny configs and one shared tiny dataset."""

from __future__ import annotations

import os
import subprocess
import sys
from collections.abc import Callable
from pathlib import Path

import pytest
from omegaconf import DictConfig

import dttd.lit.config  # noqa: F401  (registers schemas and resolvers)

from ..compose import compose_config

REPO = Path(__file__).resolve().parents[2]
CONF = REPO / "conf"
PYTHON = sys.executable

#: Overrides that make any run tiny, quiet and offline (combine with a variant, cdl, ...).
TINY = ("experiment=tiny", "logger=none")
#: Training only (src/eval.py has no callbacks group): no progress-bar redraws in test logs.
QUIET_TRAIN = ("callbacks.progress_bar.refresh_rate=0",)


@pytest.fixture(scope="session")
def tiny_data_dir(tmp_path_factory) -> Path:
    """A data dir holding the tiny synthetic dataset (generated once per session)."""
    from hydra.utils import instantiate

    data_dir = tmp_path_factory.mktemp("data")
    cfg = compose_config(TINY, tmp_path_factory.mktemp("gen"), data_dir)
    dm = instantiate(cfg.data)
    dm.prepare_data()
    return data_dir


@pytest.fixture
def tiny_cfg(tiny_data_dir, tmp_path) -> Callable[..., DictConfig]:
    """``tiny_cfg(*overrides, name="train", output_dir=None)`` -> a composed tiny config."""

    def make(*overrides: str, name: str = "train", output_dir: Path | None = None) -> DictConfig:
        out = output_dir or tmp_path / "run"
        quiet = QUIET_TRAIN if name == "train" else ()
        return compose_config([*TINY, *quiet, *overrides], out, tiny_data_dir, name=name)

    return make


def _run_script(
    script: str, *overrides: str, timeout: float = 240, env: dict | None = None
) -> subprocess.CompletedProcess:
    """Run ``src/<script>`` with Hydra overrides as a user would; fail with its output."""
    full_env = {**os.environ, "WANDB_MODE": "offline", "WANDB_SILENT": "true", **(env or {})}
    proc = subprocess.run(
        [PYTHON, str(REPO / "src" / script), *overrides],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
        env=full_env,
    )
    if proc.returncode != 0:
        raise AssertionError(
            f"{script} {' '.join(overrides)} exited {proc.returncode}\n"
            f"--- stdout ---\n{proc.stdout[-6000:]}\n--- stderr ---\n{proc.stderr[-6000:]}"
        )
    return proc


@pytest.fixture
def tiny_cli(tiny_data_dir, tmp_path) -> Callable[..., tuple[subprocess.CompletedProcess, Path]]:
    """``tiny_cli("train.py", *overrides)`` -> (process, its run dir) for a tiny CLI run."""
    counter = iter(range(1000))

    def run(script: str, *overrides: str, timeout: float = 240, env: dict | None = None):
        run_dir = tmp_path / f"cli{next(counter)}"
        proc = _run_script(
            script,
            *TINY,
            *(QUIET_TRAIN if script == "train.py" else ()),
            f"paths.data_dir={tiny_data_dir}",
            f"hydra.run.dir={run_dir}",
            *overrides,
            timeout=timeout,
            env=env,
        )
        return proc, run_dir

    return run


@pytest.fixture
def run_script() -> Callable[..., subprocess.CompletedProcess]:
    """``run_script("train.py", *overrides)``: a CLI run with exactly the given overrides."""
    return _run_script


def main_dataset_root(data_dir: Path) -> Path:
    """The tiny config's own synthetic dataset under ``data_dir`` (the data dir also holds the
    extra evaluation sets' datasets, ``data.extra_sets``)."""
    from hydra.utils import instantiate

    cfg = compose_config(TINY, data_dir / ".compose", data_dir)
    return Path(instantiate(cfg.data).synthetic_root())
