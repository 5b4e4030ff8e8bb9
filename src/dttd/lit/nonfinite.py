"""What a NaN / inf training loss does (``nonfinite_loss``): stop with the step, epoch, batch and
the frames at fault, or skip the batch, count it, and stop once too many were skipped."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, NoReturn

import torch
from lightning.pytorch.utilities import rank_zero_warn

__all__ = ["NONFINITE_DEFAULTS", "NonFiniteLossError", "NonfinitePolicy"]

#: The default handling of a non-finite loss (``conf/train.yaml``'s ``nonfinite_loss``).
NONFINITE_DEFAULTS = {"action": "stop", "max_consecutive": 10, "max_fraction": 0.1}


class NonFiniteLossError(RuntimeError):
    """A NaN or inf training loss (``nonfinite_loss.action=stop``, or too many skipped)."""


def nonfinite_message(batch: Mapping[str, Any], where: str, parts, bad: list[str]) -> str:
    """The error for a batch whose loss parts ``bad`` are not finite: their values, the
    batch's frames and objects, and which of its float inputs are themselves not finite."""
    values = ", ".join(f"{k}={float(parts[k].detach().float().mean())}" for k in bad)
    frames = [str(f) for f in batch.get("frame", [])]
    obj_ids = [int(i) for i in batch["obj_id"].tolist()]
    culprits = []
    for i in range(len(obj_ids)):
        for key, value in batch.items():
            if (
                isinstance(value, torch.Tensor)
                and value.is_floating_point()
                and value.shape[:1] == batch["obj_id"].shape
                and not bool(torch.isfinite(value[i]).all())
            ):
                name = frames[i] if i < len(frames) else f"#{i}"
                culprits.append(f"{name} obj {obj_ids[i]} ({key})")
    inputs = f"; non-finite inputs: {culprits}" if culprits else ""
    if not bad:
        values = "on another process"
    return (
        f"non-finite training loss at {where}: {values}; batch frames "
        f"{frames}, obj_id {obj_ids}{inputs}. The checkpoints on disk are from before this "
        "step. Set nonfinite_loss.action=skip to skip such batches (counted, capped)."
    )


class NonfinitePolicy:
    """``nonfinite_loss`` (``{"action": stop|skip, "max_consecutive", "max_fraction"}``) and its
    counts: ``skipped`` over the whole run (saved in the checkpoint), in this epoch, in a row."""

    def __init__(self, config: Mapping[str, Any] | None = None) -> None:
        self.config = {**NONFINITE_DEFAULTS, **dict(config or {})}
        if self.config["action"] not in ("stop", "skip"):
            raise ValueError(f"nonfinite_loss.action must be stop or skip: {self.config}")
        self.skipped = 0
        self.in_epoch = 0
        self.consecutive = 0

    @property
    def skips(self) -> bool:
        return self.config["action"] == "skip"

    def passed(self) -> None:
        """A finite step: the run of skipped batches is over."""
        self.consecutive = 0

    def new_epoch(self) -> None:
        self.in_epoch = 0

    def stop(self, batch: Mapping[str, Any], where: str, parts, bad: list[str]) -> NoReturn:
        raise NonFiniteLossError(nonfinite_message(batch, where, parts, bad))

    def skip(self, batch: Mapping[str, Any], where: str, parts, bad: list[str],
             batches_per_epoch: Any) -> None:  # fmt: skip
        """Count a skipped batch and warn; raise once more than ``max_consecutive`` in a row or
        more than ``max_fraction`` of an epoch's batches were skipped."""
        self.skipped += 1
        self.in_epoch += 1
        self.consecutive += 1
        cfg = self.config
        message = nonfinite_message(batch, where, parts, bad).split(". The ")[0]
        rank_zero_warn(f"skipping the batch ({self.skipped} skipped so far): {message}")
        too_many = (
            isinstance(batches_per_epoch, int)
            and batches_per_epoch > 0
            and self.in_epoch > float(cfg["max_fraction"]) * batches_per_epoch
        )
        if self.consecutive > int(cfg["max_consecutive"]) or too_many:
            limit = (
                f"more than nonfinite_loss.max_consecutive={cfg['max_consecutive']} batches in "
                "a row"
                if not too_many
                else f"{self.in_epoch} of this epoch's {batches_per_epoch} batches, more than "
                f"nonfinite_loss.max_fraction={cfg['max_fraction']}"
            )
            raise NonFiniteLossError(
                f"stopping: {self.skipped} batches skipped for a non-finite loss, "
                f"{limit} (last at {where}); the run has diverged or the data "
                f"holds bad samples. Last: {message}"
            )
