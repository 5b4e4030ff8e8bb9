"""Resume and long-run visibility: the W&B run continues on resume, progress shows without a TTY."""

from __future__ import annotations

import logging

import lightning.pytorch as pl
import pytest
from lightning.pytorch.loggers import WandbLogger

from dttd.jobs.run import train
from dttd.lit.callbacks import TextProgress

from .train_support import compose_train, tiny_data


class _RunIds(pl.Callback):
    def __init__(self):
        self.ids = []

    def on_fit_start(self, trainer, pl_module):
        self.ids += [lg.version for lg in trainer.loggers if isinstance(lg, WandbLogger)]


@pytest.mark.slow
def test_resume_continues_the_wandb_run(fault_case, tmp_path_factory, tmp_path, monkeypatch):
    monkeypatch.setenv("WANDB_MODE", "offline")
    data = tiny_data(tmp_path_factory)
    first, second = _RunIds(), _RunIds()
    run = train(
        compose_train(("logger=wandb", "test=false"), tmp_path / "first", data),
        extra_callbacks=[first],
    )
    cfg = compose_train(
        ("logger=wandb", "test=false", "trainer.max_epochs=2", f"ckpt_path={run['last_ckpt']}"),
        tmp_path / "second",
        data,
    )
    train(cfg, extra_callbacks=[second])
    offline = sorted(p.name for p in (tmp_path / "second" / "wandb").glob("offline-run-*"))
    ok = (
        len(first.ids) == 1
        and second.ids == first.ids
        and all(name.endswith(first.ids[0]) for name in offline)
    )
    fault_case.recovered(
        "resume with ckpt_path continues the W&B run (offline)",
        ok,
        f"first run id {first.ids}, resumed run id {second.ids}, offline dirs {offline}",
    )


@pytest.mark.parametrize(("isatty", "lines"), [(False, 2), (True, 0)])
def test_text_progress_when_stdout_is_not_a_terminal(caplog, monkeypatch, isatty, lines):
    """(The CLI runs of test_training_kill check the lines in a real ``src/train.py`` log.)"""
    import sys
    from types import SimpleNamespace

    monkeypatch.setattr(sys.stdout, "isatty", lambda: isatty, raising=False)
    metrics = {"train/loss_step": 0.5, "train/add_dist_step": 0.04, "train/lr": 1e-3}
    trainer = SimpleNamespace(
        callback_metrics=metrics,
        num_training_batches=4,
        current_epoch=0,
        max_epochs=3,
        global_step=2,
        is_global_zero=True,
        sanity_checking=False,
    )
    progress = TextProgress(every_n_steps=2)
    with caplog.at_level(logging.INFO, logger="dttd.progress"):
        progress.on_train_batch_end(trainer, None, None, None, 0)  # not a multiple of 2
        progress.on_train_batch_end(trainer, None, None, None, 1)
        metrics.update({"train/loss_epoch": 0.4, "val/add_auc": 12.5, "val/add_mean": 0.05})
        progress.on_train_epoch_end(trainer, None)
    got = [r.getMessage() for r in caplog.records if r.name == "dttd.progress"]
    assert len(got) == lines, got
    if lines:
        assert got[0].startswith("epoch 1/3 batch 2/4 step 2: loss 0.5, ADD m 0.04, lr 0.001")
        assert got[1].startswith("epoch 1/3 done, step 2: train loss 0.4, val ADD AUC 12.5")


def test_text_progress_rejects_a_bad_mode():
    with pytest.raises(ValueError, match="auto, always or never"):
        TextProgress(when="sometimes")
