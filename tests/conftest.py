"""Shared test set-up: deterministic, quiet, and offline."""

from __future__ import annotations

import os

# Never talk to the network from tests; W&B stays offline and silent.
os.environ.setdefault("WANDB_MODE", "offline")
os.environ.setdefault("WANDB_SILENT", "true")
os.environ.setdefault("HYDRA_FULL_ERROR", "1")

import numpy as np
import pytest
import torch


@pytest.fixture(autouse=True)
def _seed_everything():
    torch.manual_seed(0)
    np.random.seed(0)  # noqa: NPY002  (legacy global RNG, for third-party code that uses it)
    yield


@pytest.fixture
def rng() -> np.random.Generator:
    return np.random.default_rng(0)


def pytest_addoption(parser):
    parser.addoption(
        "--reliability-report",
        default=None,
        metavar="PATH",
        help="write every case of tests/reliability with its outcome as a Markdown table to PATH",
    )


def pytest_terminal_summary(terminalreporter, exitstatus, config):
    import sys

    harness = sys.modules.get("tests.reliability.harness")
    if harness is not None:  # the reliability suite ran (it prints its one-line summary)
        harness.terminal_summary(terminalreporter, config)
