"""Checkpoint files from elsewhere (truncated, garbage, foreign, unsafe, another variant) and the
atomic checkpoint writer: every bad file is refused with an error naming it."""

from __future__ import annotations

import os
import warnings
from pathlib import Path

import pytest
import torch

from dttd.checkpoint import CheckpointError, read_checkpoint
from dttd.jobs.run import check_resume_config, evaluate, train
from dttd.lit.callbacks import AtomicCheckpointIO
from dttd.lit.config import ConfigError

from ..compose import compose_config
from .train_support import compose_train, tiny_data


@pytest.fixture(scope="module")
def trained(tmp_path_factory):
    """A finished tiny run (1 epoch, default m8p4): its last.ckpt and the data dir."""
    data = tiny_data(tmp_path_factory)
    out = tmp_path_factory.mktemp("trained")
    summary = train(compose_train(("test=false",), out, data))
    return Path(summary["last_ckpt"]), data


class _Payload:
    def __reduce__(self):
        return (print, ("UNSAFE PAYLOAD RAN",))


def _bad_file(kind: str, good: Path, path: Path) -> Path:
    raw = good.read_bytes()
    if kind == "truncated":
        path.write_bytes(raw[: len(raw) // 2])
    elif kind == "empty":
        path.write_bytes(b"")
    elif kind == "garbage":
        path.write_bytes(os.urandom(4096))
    elif kind == "text":
        path.write_text("this is not a checkpoint\n")
    elif kind == "plain state_dict":
        torch.save(torch.nn.Linear(2, 2).state_dict(), path)
    elif kind == "other LightningModule":
        torch.save({"state_dict": {}, "pytorch-lightning_version": "2.6.0", "epoch": 0}, path)
    elif kind == "unsafe pickle":
        checkpoint = torch.load(good, weights_only=True)
        checkpoint["extra"] = _Payload()
        torch.save(checkpoint, path)
    return path


KINDS = {
    "truncated": "truncated or corrupt",
    "empty": "truncated or corrupt",
    "garbage": "checkpoint",
    "text": "checkpoint",
    "plain state_dict": "not a Lightning checkpoint",
    "other LightningModule": "not a DTTDLitModule checkpoint",
    "unsafe pickle": "unsafe unpickling",
}


@pytest.mark.parametrize("kind", list(KINDS))
def test_bad_checkpoint_refused_on_resume_and_eval(fault_case, trained, tmp_path, kind, capsys):
    good, data = trained
    bad = _bad_file(kind, good, tmp_path / f"{kind.replace(' ', '_')}.ckpt")
    cfg = compose_train((f"ckpt_path={bad}",), tmp_path / "resume", data)
    with fault_case.expect_error(
        f"resume from a {kind} .ckpt", CheckpointError, mentions=[bad, KINDS[kind]]
    ):
        train(cfg)
    with fault_case.expect_error(
        f"eval of a {kind} .ckpt", ConfigError, mentions=[bad, KINDS[kind]]
    ):
        read_checkpoint(bad)  # what src/eval.py's evaluate() reads first
    assert "UNSAFE PAYLOAD RAN" not in capsys.readouterr().out


def test_eval_refuses_truncated_checkpoint_end_to_end(fault_case, trained, tmp_path):
    good, data = trained
    run = tmp_path / "run" / "checkpoints"
    run.mkdir(parents=True)
    bad = _bad_file("truncated", good, run / "last.ckpt")
    overrides = ["experiment=tiny", "logger=none", f"ckpt_path={bad}"]
    cfg = compose_config(overrides, tmp_path / "ev", data, name="eval")
    with fault_case.expect_error("src/eval.py on a truncated .ckpt", ConfigError, mentions=[bad]):
        evaluate(cfg)


def test_resume_with_another_variant_is_refused(fault_case, trained, tmp_path):
    good, data = trained
    cfg = compose_train(("model=m2p1", "+gff=true", f"ckpt_path={good}"), tmp_path / "r", data)
    with fault_case.expect_error(
        "resume an m8p4 checkpoint as m2p1+GFF",
        CheckpointError,
        mentions=[good, "m8p4", "m2p1+GFF", "modality_layers"],
    ):
        train(cfg)


def test_resume_on_data_with_other_classes_is_refused(fault_case, trained, tmp_path):
    good, data = trained
    checkpoint = torch.load(good, weights_only=True)
    checkpoint["hyper_parameters"]["num_classes"] = 21
    other = tmp_path / "ycb_like.ckpt"
    torch.save(checkpoint, other)
    cfg = compose_train((f"ckpt_path={other}",), tmp_path / "r", data)
    with fault_case.expect_error(
        "resume a 21-class checkpoint on 10-class data", ValueError, mentions=[other, "21 classes"]
    ):
        train(cfg)


def test_resume_with_changed_optimiser_settings_warns(trained, tmp_path):
    good, data = trained
    cfg = compose_train(("optim.lr=0.5",), tmp_path / "r", data)
    with pytest.warns(UserWarning, match=r"optim\.lr.*0\.001 -> 0\.5"):
        check_resume_config(good, read_checkpoint(good), cfg)
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # the same config: silent
        check_resume_config(good, read_checkpoint(good), compose_train((), tmp_path / "s", data))


def test_resume_with_other_optimiser_groups_is_refused(fault_case, trained, tmp_path):
    """A checkpoint with one optimiser group, a config that makes two (optim.lr_scale)."""
    good, data = trained
    cfg = compose_train(
        (f"ckpt_path={good}", "+optim.lr_scale.AppearanceCopyClassifier=30"), tmp_path / "r", data
    )
    with fault_case.expect_error(
        "resume with optim.lr_scale other than the checkpoint's",
        CheckpointError,
        mentions=[good, "parameter groups", "optim.lr_scale={}", "start a new run"],
    ):
        train(cfg)


def test_failed_write_keeps_previous_checkpoint(fault_case, tmp_path, monkeypatch):
    target = tmp_path / "checkpoints" / "last.ckpt"
    io = AtomicCheckpointIO()
    io.save_checkpoint({"epoch": 0, "w": torch.ones(3)}, target)
    stale = target.parent / ".last.ckpt.killed.tmp.ckpt"
    stale.write_bytes(b"half")  # what a SIGKILL mid-write leaves

    def disk_full(obj, f, *args, **kwargs):
        Path(f).write_bytes(b"partial")
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(torch, "save", disk_full)
    with pytest.raises(OSError, match="No space"):
        io.save_checkpoint({"epoch": 1, "w": torch.zeros(3)}, target)
    monkeypatch.undo()
    kept = torch.load(target, weights_only=True)
    left = sorted(p.name for p in target.parent.iterdir())
    mode = target.stat().st_mode & 0o777
    fault_case.recovered(
        "disk full while writing last.ckpt",
        kept["epoch"] == 0 and left == ["last.ckpt"] and mode & 0o044 == 0o044 & ~_umask(),
        f"previous last.ckpt intact (epoch {kept['epoch']}), files left {left}, mode {oct(mode)}",
    )


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def test_checkpoints_of_the_platform_load_weights_only(trained):
    good, _ = trained
    checkpoint = torch.load(good, weights_only=True)
    assert read_checkpoint(good)["epoch"] == checkpoint["epoch"] == 0


def test_load_module_is_the_one_reader(fault_case, trained, tmp_path):
    """load_module gives the trained weights in eval mode, refuses every bad file like
    read_checkpoint, and names the file when the weights do not fit the network they name."""
    from dttd.checkpoint import load_module

    good, _ = trained
    module = load_module(good)
    state = torch.load(good, weights_only=True)["state_dict"]
    assert not module.training
    assert all(torch.equal(module.state_dict()[k], v) for k, v in state.items())
    bad = _bad_file("unsafe pickle", good, tmp_path / "unsafe.ckpt")
    with pytest.raises(CheckpointError, match="unsafe unpickling"):
        load_module(bad)
    checkpoint = torch.load(good, weights_only=True)
    checkpoint["state_dict"] = {
        k: v[..., :1] if v.ndim else v for k, v in checkpoint["state_dict"].items()
    }
    torch.save(checkpoint, tmp_path / "misfit.ckpt")
    with fault_case.expect_error(
        "weights that do not fit their network", CheckpointError,
        mentions=[tmp_path / "misfit.ckpt", "do not fit"],
    ):  # fmt: skip
        load_module(tmp_path / "misfit.ckpt")
