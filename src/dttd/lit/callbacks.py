"""Training callbacks and plugins: the DenseFusion-style decay, atomic checkpoint writes."""

from __future__ import annotations

import os
import tempfile
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from lightning.fabric.utilities.cloud_io import get_filesystem
from lightning.pytorch.plugins.io import TorchCheckpointIO
from lightning.pytorch.utilities import rank_zero_info

from dttd.lit.schedule import WarmupCosineLR

__all__ = ["AtomicCheckpointIO", "DenseFusionDecay"]


class DenseFusionDecay(pl.Callback):
    """When the mean validation ADD(S) falls below ``margin``, decay lr, min lr and ``w``.

    DenseFusion / DTTDNet schedule: on a decay, the schedule's lr and min lr and the confidence
    weight ``w`` of the ADD loss are multiplied by ``factor`` (0.3) and the margin shrinks by
    ``margin_factor`` (0.8), so later, finer improvements trigger further decays.

    The criterion is ``monitor`` (default ``val/add_mean``: the mean over validation instances of
    the ADD(S) distance of the predicted pose, in metres, from ``PoseMetrics`` over the full
    evaluation model points). ``margin``, the number of decays and their epochs are in this
    callback's ``state_dict``; the scheduler's ``scale`` and the loss's ``w`` are saved by the
    scheduler and the LightningModule, so a resumed run decays exactly like an uninterrupted one.
    """

    def __init__(
        self,
        margin: float = 0.033,
        factor: float = 0.3,
        margin_factor: float = 0.8,
        monitor: str = "val/add_mean",
    ) -> None:
        if margin <= 0 or not 0 < factor <= 1 or not 0 < margin_factor <= 1:
            raise ValueError(
                f"need margin > 0 and factors in (0, 1]: {margin}, {factor}, {margin_factor}"
            )
        self.margin = float(margin)
        self.factor = float(factor)
        self.margin_factor = float(margin_factor)
        self.monitor = monitor
        self.decay_epochs: list[int] = []

    @property
    def state_key(self) -> str:
        return "DenseFusionDecay"

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.sanity_checking or self.monitor not in trainer.callback_metrics:
            return
        value = float(trainer.callback_metrics[self.monitor])
        if not value < self.margin:
            return
        schedulers = [
            cfg.scheduler
            for cfg in trainer.lr_scheduler_configs
            if isinstance(cfg.scheduler, WarmupCosineLR)
        ]
        for scheduler in schedulers:
            scheduler.decay(self.factor)
        loss_fn = getattr(pl_module, "loss_fn", None)
        if loss_fn is not None and hasattr(loss_fn, "w"):
            loss_fn.w = float(loss_fn.w) * self.factor
        rank_zero_info(
            f"[decay] epoch {trainer.current_epoch}: {self.monitor}={value:.4f} m < margin "
            f"{self.margin:.4f} m -> lr, min lr and w x{self.factor}; margin x{self.margin_factor}"
        )
        self.margin *= self.margin_factor
        self.decay_epochs.append(int(trainer.current_epoch))

    def state_dict(self) -> dict[str, Any]:
        return {"margin": self.margin, "decay_epochs": list(self.decay_epochs)}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.margin = float(state_dict["margin"])
        self.decay_epochs = list(state_dict["decay_epochs"])


class AtomicCheckpointIO(TorchCheckpointIO):
    """Write checkpoints to a temporary file next to the target, then rename it into place.

    An interrupted save (kill, full disk, pre-emption) never leaves a truncated ``last.ckpt``.
    """

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: str | os.PathLike, storage_options: Any = None
    ) -> None:
        if storage_options is not None:
            raise TypeError("AtomicCheckpointIO takes no storage_options")
        fs = get_filesystem(path)
        if fs.protocol not in ("file", ("file", "local")) and "file" not in fs.protocol:
            super().save_checkpoint(checkpoint, path)
            return
        target = Path(path)
        target.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".tmp", dir=target.parent)
        try:
            with os.fdopen(fd, "wb") as f:
                torch.save(checkpoint, f)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, target)
        except BaseException:
            Path(tmp).unlink(missing_ok=True)
            raise
