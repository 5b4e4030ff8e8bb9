"""The paper's learning-rate schedule: linear warm-up from 0, then cosine to a minimum.

``lr(step) = scale * f(step)`` with ``f`` rising linearly from 0 to ``max_lr`` over
``warmup_steps`` and then following a half cosine from ``max_lr`` to ``min_lr`` at
``total_steps``. The DenseFusion-style decay multiplies *both* ``max_lr`` and ``min_lr`` by a
factor, i.e. multiplies ``scale``; ``scale`` lives in the scheduler's ``state_dict`` (as do the step
counter and the bounds), so resuming from a checkpoint continues the exact same curve.

With a ``progress`` callable (``optim.cosine_over=budget``) the cosine runs over whichever of
the step budget and the time budget (``trainer.max_time``) ends first: its position is
``max(step progress, progress())``, with ``progress()`` the used fraction of the time budget.
A run stopped by its time limit then ends annealed instead of wherever its step schedule was
(and is no longer reproducible step for step: the curve depends on the machine's speed).

A parameter group with an ``lr_scale`` entry follows the same curve times that factor
(:func:`scaled_param_groups`, ``optim.lr_scale``).
"""

from __future__ import annotations

import logging
import math
from collections.abc import Callable, Mapping
from typing import Any

import torch
from torch import Tensor, nn
from torch.optim import Optimizer
from torch.optim.lr_scheduler import LRScheduler

__all__ = ["WarmupCosineLR", "adamw_warmup_cosine", "scaled_param_groups", "warmup_cosine"]

log = logging.getLogger(__name__)


def warmup_cosine(
    step: int,
    *,
    max_lr: float,
    min_lr: float,
    warmup_steps: int,
    total_steps: int,
    time_progress: float = 0.0,
) -> float:
    """The learning rate at optimiser step ``step`` (0-based), before any decay; past the
    warm-up the cosine is at ``max(step progress, time_progress)`` (both in 0..1)."""
    if warmup_steps > 0 and step < warmup_steps:
        return max_lr * step / warmup_steps
    span = max(1, total_steps - warmup_steps)
    progress = min(1.0, max((step - warmup_steps) / span, time_progress))
    return min_lr + 0.5 * (max_lr - min_lr) * (1.0 + math.cos(math.pi * progress))


def scaled_param_groups(
    net: nn.Module, lr_scale: Mapping[str, float]
) -> tuple[list[dict[str, Any]], list[str]]:
    """``net``'s parameters as optimiser groups, ``lr_scale`` (``optim.lr_scale``) naming parts
    of it by submodule path (``"heads.conv_r"``, as in ``named_modules``) or by class name
    (``"AppearanceCopyClassifier"``) with their factor: each such part's parameters in a group
    with that ``lr_scale``, the rest in the first group (scale 1); the outermost named part
    counts. Returns the groups and the names that match no part of ``net`` (a network without
    that part: the caller says so). Raises ``ValueError`` for a scale that is not positive."""
    for name, scale in lr_scale.items():
        if not float(scale) > 0:
            raise ValueError(f"optim.lr_scale.{name}: the scale must be > 0, got {scale}")
    owner: dict[int, str] = {}
    for mname, module in net.named_modules():
        key = mname if mname in lr_scale else type(module).__name__
        if mname and key in lr_scale:
            for param in module.parameters():
                owner.setdefault(id(param), key)
    groups: dict[str, list[nn.Parameter]] = {"": []} | {name: [] for name in lr_scale}
    for param in net.parameters():
        groups[owner.get(id(param), "")].append(param)
    unmatched = [n for n in lr_scale if not groups[n]]
    scaled = [{"params": groups[n], "lr_scale": float(lr_scale[n])} for n in lr_scale if groups[n]]
    return [{"params": groups[""], "lr_scale": 1.0}, *scaled], unmatched


class WarmupCosineLR(LRScheduler):
    """Step-wise warm-up + cosine schedule with a multiplicative ``scale`` for decays."""

    def __init__(
        self,
        optimizer: Optimizer,
        *,
        max_lr: float,
        min_lr: float,
        warmup_steps: int,
        total_steps: int,
        progress: Callable[[], float] | None = None,
        last_epoch: int = -1,
    ) -> None:
        if not 0 <= min_lr <= max_lr:
            raise ValueError(f"need 0 <= min_lr <= max_lr, got min_lr={min_lr}, max_lr={max_lr}")
        if warmup_steps < 0 or total_steps < 1:
            raise ValueError(f"bad step counts: warmup {warmup_steps}, total {total_steps}")
        self.max_lr = max_lr
        self.min_lr = min_lr
        self.warmup_steps = warmup_steps
        self.total_steps = total_steps
        self.scale = 1.0
        self.progress = progress
        super().__init__(optimizer, last_epoch)

    def decay(self, factor: float) -> None:
        """Multiply the whole curve (lr and min lr) by ``factor``, effective immediately."""
        self.scale *= factor
        for group in self.optimizer.param_groups:
            group["lr"] *= factor

    def current(self) -> float:
        return self.scale * warmup_cosine(
            max(self.last_epoch, 0),
            max_lr=self.max_lr,
            min_lr=self.min_lr,
            warmup_steps=self.warmup_steps,
            total_steps=self.total_steps,
            time_progress=min(1.0, max(0.0, float(self.progress()))) if self.progress else 0.0,
        )

    def state_dict(self) -> dict[str, Any]:
        """The scheduler's state without the ``progress`` callable (it is the run's clock, not
        state: a resumed run keeps its own, which ``load_state_dict`` leaves in place, and
        checkpoints stay loadable with weights_only)."""
        return {k: v for k, v in super().state_dict().items() if k != "progress"}

    def get_lr(self) -> list[float | Tensor]:  # LRScheduler's signature (these are floats)
        """Each parameter group at the curve times its ``lr_scale`` (1 where it has none)."""
        lr = self.current()
        return [lr * float(g.get("lr_scale", 1.0)) for g in self.optimizer.param_groups]


def adamw_warmup_cosine(net: nn.Module, o: Mapping[str, Any], trainer: Any) -> dict[str, Any]:
    """The optimiser and schedule of a run, as Lightning's ``configure_optimizers`` returns
    them: AdamW over :func:`scaled_param_groups` (``optim.lr_scale``), a step-wise
    :class:`WarmupCosineLR` over the trainer's stepping batches (warm-up in epochs), its cosine
    over the time budget too with ``optim.cosine_over=budget``. ``o``: the ``optim`` config."""
    lr_scale = {str(k): float(v) for k, v in (o.get("lr_scale") or {}).items()}
    groups, unmatched = scaled_param_groups(net, lr_scale)
    if unmatched:  # e.g. the CPU preset's copy classifier scale on a network without one
        log.info("optim.lr_scale: %s is no part of %s, not applied",
                 ", ".join(unmatched), type(net).__name__)  # fmt: skip
    optimizer = torch.optim.AdamW(
        groups,
        lr=float(o["lr"]),
        weight_decay=float(o["weight_decay"]),
        betas=(float(o["betas"][0]), float(o["betas"][1])),
        fused=bool(o.get("fused", False)),
    )
    total = trainer.estimated_stepping_batches
    if not math.isfinite(total):
        raise ValueError("the cosine schedule needs a finite trainer.max_epochs or max_steps")
    batches = trainer.num_training_batches
    accumulate = trainer.accumulate_grad_batches
    steps_per_epoch = max(1, math.ceil(batches / accumulate)) if math.isfinite(batches) else 1
    warmup = round(float(o["warmup_epochs"]) * steps_per_epoch)
    scheduler = WarmupCosineLR(
        optimizer,
        max_lr=float(o["lr"]),
        min_lr=float(o["min_lr"]),
        warmup_steps=min(warmup, max(0, int(total) - 1)),
        total_steps=max(1, int(total)),
        progress=time_budget_progress(trainer, str(o.get("cosine_over", "steps"))),
    )
    return {
        "optimizer": optimizer,
        "lr_scheduler": {"scheduler": scheduler, "interval": "step", "frequency": 1},
    }


def time_budget_progress(trainer: Any, cosine_over: str) -> Callable[[], float] | None:
    """``optim.cosine_over``: ``steps`` (the paper's schedule) -> None; ``budget`` -> the used
    fraction of ``trainer.max_time`` (Lightning's Timer, which resumes with the run), or None
    when the run has no time limit."""
    from lightning.pytorch.callbacks import Timer

    if cosine_over not in ("steps", "budget"):
        raise ValueError(f"optim.cosine_over must be steps or budget, got {cosine_over!r}")
    timers = [c for c in trainer.callbacks if isinstance(c, Timer)]
    if cosine_over == "steps" or not timers or timers[0].time_remaining() is None:
        return None
    timer = timers[0]

    def used() -> float:
        elapsed, left = timer.time_elapsed(), timer.time_remaining() or 0.0
        return elapsed / max(elapsed + left, 1e-9)

    return used
