"""Where should the copy vote read a pixel whose depth is off the object? A probe on one checkpoint.

The appearance copy classifier compares each voting pixel's colour with its colour field where
the pixel's 3D point lands under the raw pose. Under DTTD-Mobile-level depth noise many points
are not on the object at all (a standing marker's depth is mostly the room behind it; misaligned
depth gives a can's rim the table's), and the field is then read far from where the colour came
from. ``model.copy_ray_tolerance`` reads such a pixel where its camera ray meets the posed model
surface instead. This probe runs one checkpoint over a split with the vote's tolerance set at
evaluation time (the weights unchanged; the classifier's surface filled from the data's model
points where the checkpoint has none) and prints the settings side by side, per family:

* ``off``: every pixel where its depth puts it (as trained, for a checkpoint trained without);
* ``T`` (a number, metres): pixels farther than ``T`` from the surface under the raw pose are
  read along their rays.

    python tools/probe_ray_vote.py <run>/checkpoints/best.ckpt [--split val] \
        [--settings off 0.01 0.02]
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

import torch
from scoring import SETTING_FIGURES, load_for_scoring, metric_options, print_side_by_side


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--split", choices=("val", "test"), default="val")
    ap.add_argument("--settings", nargs="+", default=["off", "0.01"],
                    help="'off' or a tolerance in metres, each evaluated in turn")  # fmt: skip
    args = ap.parse_args()
    tolerances = {s: 0.0 if s == "off" else float(s) for s in args.settings}
    if any(t < 0 for t in tolerances.values()):
        raise SystemExit(f"tolerances must be >= 0 (metres), got {args.settings}")
    from dttd.metrics import PoseMetrics
    from dttd.models.contract import select_pose
    from dttd.models.heads import AppearanceCopyClassifier

    module, dm, loader, _ = load_for_scoring(args.ckpt, args.split)
    head: Any = getattr(module.net, "symmetry_head", None)
    if not isinstance(head, AppearanceCopyClassifier):
        raise SystemExit(f"{args.ckpt}: the network has no appearance copy classifier")
    if head.surface.shape[1] == 0:  # trained without a surface: fill one from the data
        head.surface = torch.zeros(head.surface.shape[0], 1024, 3)
        head.ray_tolerance = 1.0  # any > 0: set_surface fills the buffer
        head.set_surface({int(k): torch.as_tensor(v) for k, v in dm.eval_model_points.items()})
    trained = head.ray_tolerance
    loaders = loader if isinstance(loader, list) else [loader]  # one per evaluation set
    set_names = list(getattr(dm, "eval_set_names", [None]))[: len(loaders)]
    try:
        for set_name, set_loader in zip(set_names, loaders, strict=True):
            metrics = {name: PoseMetrics(**metric_options(dm)) for name in tolerances}
            with torch.no_grad():
                for batch in set_loader:
                    for name, tolerance in tolerances.items():
                        head.ray_tolerance = tolerance
                        R, t, _ = select_pose(module(batch))
                        metrics[name].update(R, t, batch["R"], batch["t"], batch["obj_id"])
            results = {name: m.compute() for name, m in metrics.items()}
            label = dm.eval_set_label(set_name) if hasattr(dm, "eval_set_label") else args.split
            print_side_by_side(results, SETTING_FIGURES, f"{args.ckpt} ({args.split}: {label})")
    finally:
        head.ray_tolerance = trained


if __name__ == "__main__":
    main()
