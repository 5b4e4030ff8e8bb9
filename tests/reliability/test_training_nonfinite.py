"""A NaN / inf training loss: ``nonfinite_loss.action=stop`` names where, ``skip`` counts (capped)."""

from __future__ import annotations

import json

import lightning.pytorch as pl
import pytest
import torch

from dttd.jobs.run import train
from dttd.lit.module import NonFiniteLossError

from .train_support import compose_train, tiny_data, weights


class NaNAt(pl.Callback):
    """Puts a NaN into the first sample's points before the given optimiser steps."""

    def __init__(self, steps=(), value=float("nan"), epoch_batch=None):
        self.steps = set(steps)
        self.epoch_batch = epoch_batch  # or (epoch, batch index): independent of the epoch length
        self.value = value
        self.frames = []
        self.where = []  # (global step, epoch, batch index) of each injection

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx):
        if (
            trainer.global_step in self.steps
            or (trainer.current_epoch, batch_idx) == self.epoch_batch
        ):
            batch["points"][0, 0, 0] = self.value
            self.frames.append((str(batch["frame"][0]), int(batch["obj_id"][0])))
            self.where.append((trainer.global_step, trainer.current_epoch, batch_idx))
            self.epoch_length = int(trainer.num_training_batches)


@pytest.fixture
def cfg(tmp_path_factory, tmp_path):
    data = tiny_data(tmp_path_factory)
    return lambda *o: compose_train(("trainer.max_epochs=1", *o), tmp_path / "run", data)


def _finite(state: dict) -> bool:
    return all(torch.isfinite(v.float()).all() for v in state.values())


def test_nan_loss_stops_naming_step_epoch_batch_and_sample(fault_case, cfg, tmp_path):
    inject = NaNAt(epoch_batch=(1, 1))  # the second epoch: a checkpoint exists from before it
    with pytest.raises(NonFiniteLossError) as err:
        train(cfg("trainer.max_epochs=2"), extra_callbacks=[inject])
    [(step, _, _)] = inject.where
    assert step > 1  # a step count distinct from the epoch and batch numbers
    with fault_case.expect_error(
        "NaN loss, action=stop: error names step, epoch, batch, sample",
        NonFiniteLossError,
        mentions=[f"global step {step}", "epoch 1", "batch 1", "loss=nan", "add=nan", "(points)"],
    ):
        raise err.value
    last = tmp_path / "run" / "checkpoints" / "last.ckpt"
    checkpoint = torch.load(last, weights_only=True)
    assert checkpoint["epoch"] == 0 and _finite(checkpoint["state_dict"])


def test_inf_loss_message_names_the_frame(fault_case, cfg):
    inject = NaNAt([1], value=float("inf"))
    with pytest.raises(NonFiniteLossError) as err:
        train(cfg(), extra_callbacks=[inject])
    frame, obj = inject.frames[0]
    with fault_case.expect_error(
        "inf loss, action=stop: error names the frame and object",
        NonFiniteLossError,
        mentions=[frame, f"{frame} obj {obj} (points)"],
    ):
        raise err.value


def test_nan_loss_skip_counts_and_reports(fault_case, cfg, tmp_path):
    overrides = ("nonfinite_loss.action=skip", "nonfinite_loss.max_fraction=0.7")
    summary = train(cfg(*overrides), extra_callbacks=[NaNAt([0, 2])])
    run = json.loads((tmp_path / "run" / "test" / "metrics.json").read_text())["run"]
    logged = summary["metrics"].get("train/nonfinite_skipped")
    last = torch.load(tmp_path / "run" / "checkpoints" / "last.ckpt", weights_only=True)
    ok = (
        logged == 2.0
        and run["nonfinite_skipped"] == 2
        and last["dttd"]["nonfinite_skipped"] == 2
        and _finite(weights(tmp_path / "run" / "checkpoints" / "last.ckpt"))  # BN stats too
        and all(torch.isfinite(torch.tensor(summary["metrics"][k])) for k in ("test/add_auc",))
    )
    fault_case.skipped(
        "NaN loss, action=skip: batch skipped, counted, weights stay finite",
        summary["nonfinite_skipped"] if ok else -1,
        2,
        f"train/nonfinite_skipped={logged}, metrics.json run.nonfinite_skipped="
        f"{run.get('nonfinite_skipped')}, weights and BatchNorm statistics finite",
    )


def test_skip_stops_after_too_many_consecutive(fault_case, cfg):
    overrides = (
        "nonfinite_loss.action=skip",
        "nonfinite_loss.max_consecutive=2",
        "nonfinite_loss.max_fraction=1.0",
    )
    with fault_case.expect_error(
        "NaN loss every batch, action=skip: stops at max_consecutive",
        NonFiniteLossError,
        mentions=["3 batches skipped", "max_consecutive=2", "global step 2"],
    ):
        train(cfg(*overrides), extra_callbacks=[NaNAt(range(100))])


def test_skip_stops_when_too_much_of_an_epoch_is_skipped(fault_case, cfg):
    overrides = ("nonfinite_loss.action=skip", "nonfinite_loss.max_fraction=0.2")
    inject = NaNAt([0, 2])
    with pytest.raises(NonFiniteLossError) as err:
        train(cfg(*overrides), extra_callbacks=[inject])
    # the tiny epoch (its own and the low-noise set's training frames) has 7-8 batches
    assert 2 / inject.epoch_length > 0.2
    with fault_case.expect_error(
        "NaN loss in 2 of an epoch's 7-8 batches, action=skip: stops at max_fraction",
        NonFiniteLossError,
        mentions=[
            f"2 of this epoch's {inject.epoch_length} batches",
            "max_fraction=0.2",
            "epoch 0",
        ],
    ):
        raise err.value


@pytest.mark.parametrize(
    ("override", "mentions"),
    [
        ("nonfinite_loss.action=skp", ["nonfinite_loss.action", "skp", "skip"]),
        ("nonfinite_loss.max_fraction=2.0", ["max_fraction", "2.0"]),
        ("nonfinite_loss.max_consecutiv=3", ["max_consecutiv"]),
    ],
    ids=["action-typo", "fraction-range", "key-typo"],
)
def test_bad_nonfinite_config_fails_fast(fault_case, cfg, override, mentions):
    with fault_case.expect_error(f"config {override}", Exception, mentions=mentions):
        train(cfg(override))
