"""Pre-fitting an appearance copy classifier's colour field before the network trains.

The field of :class:`dttd.models.heads.AppearanceCopyClassifier` (``model.copy_fit_pose=gt``)
regresses each observed point's pixel colour at the point's ground-truth object coordinates: a
target that needs neither the network nor its pose. So it can be fitted first, on the training
batches alone, at the cost of the data and a small MLP: the network's copy vote then has a
fitted print to compare with as soon as its pose is good enough, instead of waiting for the
field to be learnt beside it (``optim.copy_prefit_steps``).
"""

from __future__ import annotations

import itertools
import logging
import time
from collections.abc import Iterable, Mapping
from typing import Any

import torch
from torch import nn

from dttd.models.heads import AppearanceCopyClassifier

__all__ = ["copy_field_prefit", "prefit_copy_field"]

log = logging.getLogger("dttd.progress")


def copy_field_prefit(net: nn.Module) -> AppearanceCopyClassifier | None:
    """The network's appearance copy classifier if it fits its field under the ground truth
    (what :func:`prefit_copy_field` trains), else None."""
    head = getattr(net, "symmetry_head", None)
    if isinstance(head, AppearanceCopyClassifier) and getattr(net, "wants_fit_pose", False):
        return head
    return None


def prefit_copy_field(
    head: AppearanceCopyClassifier,
    batches: Iterable[Mapping[str, Any]],
    steps: int,
    lr: float,
    weight_decay: float = 0.0,
    device: torch.device | str = "cpu",
) -> tuple[float, float]:
    """Fit ``head``'s colour field for ``steps`` batches of ``batches`` (cycled), AdamW at ``lr``.

    Each batch needs the training sample's ``rgb (B, 3, S, S)`` (normalised), ``choose (B, N)``
    flat pixel indices, ``points (B, N, 3)`` camera frame (m), ``R (B, 3, 3)``, ``t (B, 3)``
    (the ground truth) and ``obj_id (B,)``. Only the field and its class embedding are updated
    (the vote's scale is the copy cross-entropy's, which needs the network's pose).

    Returns:
        The mean fit (squared colour error, normalised units) of the first and the last tenth
        of the steps.
    """
    if steps < 1:
        raise ValueError(f"optim.copy_prefit_steps must be >= 1 here, got {steps}")
    params = [p for name, p in head.named_parameters() if name != "log_scale"]
    opt = torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay)
    was_training = head.training
    head.train()
    fits: list[float] = []
    for batch in itertools.islice(itertools.cycle(batches), steps):
        rgb, choose = batch["rgb"].to(device), batch["choose"].to(device)
        pixel = torch.gather(rgb.flatten(2), 2, choose[:, None].expand(-1, 3, -1))
        fit = head.fit_at(
            pixel.transpose(1, 2).float(),
            batch["points"].to(device).float(),
            batch["R"].to(device).float(),
            batch["t"].to(device).float(),
            batch["obj_id"].to(device),
        ).mean()
        opt.zero_grad(set_to_none=True)
        fit.backward()
        opt.step()
        fits.append(float(fit.detach()))
    head.train(was_training)
    tenth = max(1, len(fits) // 10)
    return sum(fits[:tenth]) / tenth, sum(fits[-tenth:]) / tenth


def run_prefit(module: Any, steps: int) -> None:
    """:func:`prefit_copy_field` for a LightningModule at the start of a fresh fit: on its
    datamodule's training batches, at the copy classifier's own learning rate (``optim.lr``
    times its ``optim.lr_scale``), logged to the run's log."""
    head = copy_field_prefit(module.net)
    if head is None:
        log.info("optim.copy_prefit_steps: %s has no ground-truth-fitted colour field; skipped",
                 type(module.net).__name__)  # fmt: skip
        return
    o = module.hparams["optim"]
    scale = {str(k): float(v) for k, v in (o.get("lr_scale") or {}).items()}
    lr = float(o["lr"]) * scale.get(type(head).__name__, scale.get("symmetry_head", 1.0))
    start = time.perf_counter()
    loader = module.trainer.datamodule.train_dataloader()
    first, last = prefit_copy_field(
        head, loader, steps, lr, float(o["weight_decay"]), module.device
    )
    log.info(
        f"[copy field] pre-fitted for {steps} batches in {time.perf_counter() - start:.1f} s at "
        f"lr {lr:g}: colour fit {first:.4f} -> {last:.4f}"
    )
