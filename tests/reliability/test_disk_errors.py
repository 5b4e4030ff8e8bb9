"""Disk: an output directory that is not writable, or that fills up, fails fast with a message.

Tests may run as root, where ``chmod`` does not stop writes: a path under a regular file and a
read-only system directory stand in for a read-only output directory there. A full disk is
simulated (``OSError(ENOSPC)`` from the checkpoint and table writers; ``shutil.disk_usage``
reporting little free space).
"""

from __future__ import annotations

import errno
import os
import shutil
from collections import namedtuple
from pathlib import Path

import pytest
import torch

import dttd.lit.config  # noqa: F401  (registers the schemas and resolvers)
from dttd.jobs import run as lit_run
from dttd.lit import callbacks as lit_callbacks
from dttd.lit import disk as lit_disk
from dttd.lit.module import DTTDLitModule

from ..compose import compose_config

REPO = Path(__file__).resolve().parents[2]
TINY = ["experiment=tiny", "logger=none", "callbacks.progress_bar.refresh_rate=0"]


def _cfg(output_dir: Path, data_dir: Path, *overrides: str):
    return compose_config([*TINY, *overrides], output_dir, data_dir)


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory) -> Path:
    """The tiny synthetic dataset, generated once for this module's training runs."""
    from hydra.utils import instantiate

    data = tmp_path_factory.mktemp("data")
    instantiate(_cfg(tmp_path_factory.mktemp("gen"), data).data).prepare_data()
    return data


def test_output_dir_not_creatable(fault_case, tmp_path):
    blocker = tmp_path / "file.txt"
    blocker.write_text("a regular file")
    out = blocker / "out"
    with fault_case.expect_error(
        "disk: output dir under a regular file", lit_disk.OutputDirError, mentions=[out],
        match="not writable",
    ):  # fmt: skip
        lit_run.train(_cfg(out, tmp_path / "data"))
    assert not (tmp_path / "data").exists()  # refused before any data generation


def test_output_dir_read_only(fault_case, tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        probe = ro / "probe"
        probe.touch()  # root (or CAP_DAC_OVERRIDE) ignores the mode: use a read-only mount
        probe.unlink()
        writable = True
    except OSError:
        writable = False
    if writable:
        ro.chmod(0o700)
        candidates = [Path("/sys/dttd_reliability_out"), Path("/proc/dttd_reliability_out")]
        out = next((c for c in candidates if not _can_create(c)), None)
        if out is None:
            pytest.skip("runs as root and no read-only location to stand in for one")
        case = f"disk: output dir on a read-only filesystem ({out.parent})"
    else:
        out = ro / "run"
        case = "disk: output dir in a read-only directory (chmod 500)"
    try:
        with fault_case.expect_error(case, lit_disk.OutputDirError, mentions=[out],
                                     match="not writable"):  # fmt: skip
            lit_run.train(_cfg(out, tmp_path / "data"))
    finally:
        ro.chmod(0o700)
    assert not (tmp_path / "data").exists()


def _can_create(path: Path) -> bool:
    try:
        path.mkdir()
    except OSError:
        return False
    path.rmdir()
    return True


def test_too_little_free_space_refused_before_work(fault_case, tmp_path, monkeypatch):
    usage = namedtuple("usage", "total used free")
    monkeypatch.setattr(shutil, "disk_usage", lambda p: usage(2**30, 2**30 - 5 * 2**20, 5 * 2**20))
    out = tmp_path / "run"
    with fault_case.expect_error("disk: almost full before the run (5 MB free)",
                                 lit_disk.OutputDirError, mentions=[out, "5 MB free"],
                                 match="full"):  # fmt: skip
        lit_run.train(_cfg(out, tmp_path / "data"))
    assert not (tmp_path / "data").exists()
    monkeypatch.setenv("DTTD_MIN_FREE_MB", "1")  # the minimum is adjustable
    lit_disk.check_output_dir(out)


@pytest.mark.slow
def test_disk_fills_up_while_saving_a_checkpoint(fault_case, tmp_path, data_dir, monkeypatch):
    out = tmp_path / "run"
    real_save = torch.save
    saves = []

    def filling_disk(obj, f, *args, **kwargs):
        saves.append(obj.get("epoch") if isinstance(obj, dict) else None)
        if isinstance(obj, dict) and obj.get("epoch", 0) >= 1:  # the second epoch's checkpoint
            Path(f).write_bytes(b"\x00" * 1024)  # part of it lands on disk, then the disk is full
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_save(obj, f, *args, **kwargs)

    monkeypatch.setattr(lit_callbacks.torch, "save", filling_disk)
    cfg = _cfg(out, data_dir, "trainer.max_epochs=2")
    with fault_case.expect_error("disk: fills up while saving the epoch-2 checkpoint",
                                 lit_disk.DiskFullError, mentions=[out, "last.ckpt"],
                                 match="disk full"):  # fmt: skip
        with lit_disk.disk_errors(cfg.paths.output_dir):  # what src/train.py wraps train() in
            lit_run.train(cfg)
    last = out / "checkpoints" / "last.ckpt"
    monkeypatch.setattr(lit_callbacks.torch, "save", real_save)
    try:
        checkpoint = torch.load(last, map_location="cpu", weights_only=False)
        intact = checkpoint.get("epoch") == 0 and "state_dict" in checkpoint
    except Exception as err:  # a truncated file: the atomic write did not hold
        intact, checkpoint = False, {"error": repr(err)}
    leftovers = sorted(p.name for p in (out / "checkpoints").glob(".*.tmp*"))
    fault_case.recovered(
        "disk: the epoch-1 checkpoint survives a full disk",
        intact and not leftovers,
        f"last.ckpt epoch {checkpoint.get('epoch')}, temporaries left {leftovers}",
    )


@pytest.mark.slow  # a second full training run
def test_disk_fills_up_while_writing_test_tables(fault_case, tmp_path, data_dir, monkeypatch):
    out = tmp_path / "run"

    def full(self, *args, **kwargs):
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC), str(out / "test" / "metrics.json"))

    monkeypatch.setattr(DTTDLitModule, "_write_test_outputs", full)
    cfg = _cfg(out, data_dir)
    with fault_case.expect_error("disk: fills up while writing the test tables",
                                 lit_disk.DiskFullError, mentions=[out, "metrics.json"],
                                 match="disk full"):  # fmt: skip
        with lit_disk.disk_errors(cfg.paths.output_dir):
            lit_run.train(cfg)
    assert (out / "checkpoints" / "last.ckpt").is_file()
