"""The paper's learning-rate schedule: linear warm-up from 0, then cosine to a minimum.

``lr(step) = scale * f(step)`` with ``f`` rising linearly from 0 to ``max_lr`` over
``warmup_steps`` and then following a half cosine from ``max_lr`` to ``min_lr`` at
``total_steps``. The DenseFusion-style decay multiplies *both* ``max_lr`` and ``min_lr`` by a
factor, i.e. multiplies ``scale``; ``scale`` lives in the scheduler's ``state_dict`` (as do the step
counter and the bounds), so resuming from a checkpoint continues the exact same curve.
"""

from __future__ import annotations

import math

from torch import Tensor
from torch.optim import Optimizer
from torch.optim.lr_scheduler import LRScheduler

__all__ = ["WarmupCosineLR", "warmup_cosine"]


def warmup_cosine(
    step: int, *, max_lr: float, min_lr: float, warmup_steps: int, total_steps: int
) -> float:
    """The learning rate at optimiser step ``step`` (0-based), before any decay."""
    if warmup_steps > 0 and step < warmup_steps:
        return max_lr * step / warmup_steps
    span = max(1, total_steps - warmup_steps)
    progress = min(1.0, (step - warmup_steps) / span)
    return min_lr + 0.5 * (max_lr - min_lr) * (1.0 + math.cos(math.pi * progress))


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
        )

    def get_lr(self) -> list[float | Tensor]:  # LRScheduler's signature (these are floats)
        return [self.current() for _ in self.optimizer.param_groups]
