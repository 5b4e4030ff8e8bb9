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

import math
from collections.abc import Callable, Mapping
from typing import Any

from torch import Tensor, nn
from torch.optim import Optimizer
from torch.optim.lr_scheduler import LRScheduler

__all__ = ["WarmupCosineLR", "scaled_param_groups", "warmup_cosine"]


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
