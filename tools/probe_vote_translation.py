"""Does the appearance copy vote wait for the translation? A probe on one checkpoint.

The appearance copy classifier scores each shape-symmetric copy by comparing the observed
points' colours with its colour field at the object coordinates the points get under the raw
pose ``(R, t)`` (the most confident point's). A translation a few centimetres off moves every
point by that much on a 5-10 cm object, whatever the copy. This probe runs one checkpoint over a
split once per setting of the ``t`` the vote uses (the reported pose is the network's own in
every setting) and scores each with the project's metric object:

* ``network``: the most confident point's raw translation (as trained);
* ``conf_mean``: the confidence-weighted mean of every point's raw translation;
* ``icp``: the most confident point's translation refined by a few steps of translation-only
  ICP of the observed points onto the object's model points (trimmed: the nearest 80 % of the
  points move it; the model's shape symmetries make the distances the same under every copy);
* ``gt``: the ground-truth translation (an oracle: how good the vote is once ``t`` is right);
* ``gt_pose``: the ground truth's pose itself, as the copy of it nearest the raw rotation (an
  oracle: how good the colour field is once the whole pose is right, i.e. what the field alone
  limits);
* ``search_1cm``, ``search_2cm``: the network's translation, and each copy scored by the best of
  7 votes, the pose's own and the pose shifted 1 (2) cm along each object axis both ways (the
  classifier's ``search_offset``); ``search_1cm_top8``: 1 cm, only the 8 copies with the best
  raw votes searched (``search_copies``).

Also prints the seconds the network's forward took per setting (the vote's cost).

    python tools/probe_vote_translation.py <run>/checkpoints/best.ckpt [--split val] \
        [--settings network search_1cm]
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import torch
from scoring import SETTING_FIGURES, load_for_scoring, metric_options, print_side_by_side

from dttd.geometry import equivalent_poses

SETTINGS = (
    "network",
    "conf_mean",
    "icp",
    "gt",
    "gt_pose",
    "search_1cm",
    "search_2cm",
    "search_1cm_top8",
)
#: setting -> (the classifier's search_offset in metres, its search_copies)
SEARCH = {"search_1cm": (0.01, 0), "search_2cm": (0.02, 0), "search_1cm_top8": (0.01, 8)}


def icp_translation(
    points: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    surface: torch.Tensor,
    iterations: int = 3,
    keep: float = 0.8,
) -> torch.Tensor:
    """``t (B, 3)`` moved so that ``points (B, N, 3)`` (camera, m) under ``(R, t)`` lie on
    ``surface (B, M, 3)`` (object frame, m): each step shifts by the mean offset of the nearest
    ``keep`` share of the points to their nearest surface points."""
    for _ in range(iterations):
        local = (points - t[:, None]) @ R  # (B, N, 3) object frame
        d = torch.cdist(local, surface)  # (B, N, M)
        dist, idx = d.min(-1)
        nearest = torch.gather(surface, 1, idx[..., None].expand(-1, -1, 3))
        k = max(1, int(keep * points.shape[1]))
        order = dist.argsort(-1)[:, :k]
        offset = torch.gather(nearest - local, 1, order[..., None].expand(-1, -1, 3)).mean(1)
        t = t - (R @ offset[..., None]).squeeze(-1)  # local + offset = R^T (x - t_new)
    return t


def nearest_gt_copy(
    R: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    copies: torch.Tensor,
    valid: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor]:
    """The ground truth's shape-symmetric copy ``(R_gt S_R, t_gt + R_gt S_t)`` whose rotation
    is nearest ``R (B, 3, 3)``: the raw pose the network would output with no error.
    ``copies (B, K, 4, 4)`` with ``valid (B, K)``; returns ``R (B, 3, 3)``, ``t (B, 3)`` (m)."""
    R_gt, t_gt = R_gt.to(R.dtype), t_gt.to(R.dtype)
    cand_R, cand_t = equivalent_poses(R_gt, t_gt, copies.to(R.dtype))  # (B, K, 3, 3), (B, K, 3)
    trace = (cand_R * R[:, None]).sum((-1, -2)).masked_fill(~valid, -torch.inf)  # cos of angle
    k = trace.argmax(1)
    pick = torch.arange(len(k), device=k.device)
    return cand_R[pick, k], cand_t[pick, k]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--split", choices=("val", "test"), default="val")
    ap.add_argument("--settings", nargs="+", choices=SETTINGS, default=list(SETTINGS))
    args = ap.parse_args()
    settings = tuple(args.settings)
    import dttd.models.dttdnet as dttdnet_module
    from dttd.metrics import PoseMetrics
    from dttd.models.heads import AppearanceCopyClassifier

    module, dm, loader, _ = load_for_scoring(args.ckpt, args.split)
    net: Any = module.net  # a DTTDNet: its copies' table and which of them exist
    head = getattr(module.net, "symmetry_head", None)
    if not isinstance(head, AppearanceCopyClassifier):
        raise SystemExit(f"{args.ckpt}: the network has no appearance copy classifier")
    original = dttdnet_module.select_pose
    state: dict[str, Any] = {}

    def vote_pose(
        out: Mapping[str, torch.Tensor],
    ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        R, t, conf = original(out)
        if state["setting"] == "conf_mean":
            w = out["conf"].float()[..., None]  # (B, N, 1)
            w = w / w.sum(1, keepdim=True).clamp_min(1e-12)
            t = (out["trans"].float() * w).sum(1).to(t.dtype)
        elif state["setting"] == "icp":
            pts = state["points"].float()[:, : head.voting_points()]
            t = icp_translation(pts, R.float(), t.float(), state["surface"]).to(t.dtype)
        elif state["setting"] == "gt":
            t = state["t_gt"].to(t.dtype)
        elif state["setting"] == "gt_pose":
            R, t = nearest_gt_copy(R, state["R_gt"], state["t_gt"], state["copies"], state["valid"])
        return R, t, conf

    loaders = loader if isinstance(loader, list) else [loader]  # one per evaluation set
    set_names = list(getattr(dm, "eval_set_names", [None]))[: len(loaders)]
    dttdnet_module.select_pose = vote_pose  # the forward's copy vote calls it by this name
    try:
        for set_name, set_loader in zip(set_names, loaders, strict=True):
            metrics = {name: PoseMetrics(**metric_options(dm)) for name in settings}
            seconds = dict.fromkeys(settings, 0.0)
            with torch.no_grad():
                for batch in set_loader:
                    for name in settings:
                        obj = batch["obj_id"]
                        state.update(setting=name, t_gt=batch["t"], points=batch["points"],
                                     surface=batch["model_points"].float(), R_gt=batch["R"],
                                     copies=net.symmetry_table[obj],
                                     valid=net.symmetry_valid[obj])  # fmt: skip
                        head.search_offset, head.search_copies = SEARCH.get(name, (0.0, 0))
                        start = time.perf_counter()
                        out = module(batch)
                        seconds[name] += time.perf_counter() - start
                        R, t, _ = original(out)  # the reported pose: the network's own choice
                        metrics[name].update(R, t, batch["R"], batch["t"], batch["obj_id"])
            results = {name: m.compute() for name, m in metrics.items()}
            label = dm.eval_set_label(set_name) if hasattr(dm, "eval_set_label") else args.split
            print_side_by_side(results, SETTING_FIGURES, f"{args.ckpt} ({args.split}: {label})")
            print("forward seconds: " + ", ".join(f"{k} {v:.1f}" for k, v in seconds.items()))
    finally:
        dttdnet_module.select_pose = original
        head.search_offset, head.search_copies = 0.0, 0


if __name__ == "__main__":
    main()
