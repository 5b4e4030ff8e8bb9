"""Which copy should a symmetry head report: the most probable one, or the one of least expected ADD?

Runs one checkpoint over a split once, keeps the raw poses and the copy classifier's logits, and
scores both decisions of ``SymmetryCopies`` (``copy_decision``: ``argmax`` and
``expected_add``, the copy minimising the ADD expected under the classifier's softmax) with the
project's metric object, per family and pooled. Nothing is written into the run's directory.

    python tools/copy_decision.py <run>/checkpoints/last.ckpt [--split test]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from scoring import load_for_scoring, metric_options, print_side_by_side

DECISIONS = ("argmax", "expected_add")
FIGURES = (("add_auc", "ADD AUC", 2), ("add_lt_2cm", "ADD<2cm %", 1),
           ("rot_err_sym_median", "R sym. deg", 1), ("mssd_ar", "AR MSSD", 2))  # fmt: skip


def main() -> None:
    from dttd.metrics import PoseMetrics

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--split", choices=("val", "test"), default="test")
    args = ap.parse_args()
    module, dm, loader, _ = load_for_scoring(args.ckpt, args.split)
    net = module.net
    if getattr(net, "symmetry_head", None) is None:
        raise SystemExit(f"{args.ckpt}: the network has no symmetry head (no copy to decide)")
    options = metric_options(dm)
    if float(net.symmetry_cost.abs().max()) == 0:  # a checkpoint from before the cost table
        net.set_symmetries(net.symmetry_table, net.symmetry_valid.sum(1),
                           model_points=options["model_points"])  # fmt: skip
    metrics = {d: PoseMetrics(**options) for d in DECISIONS}
    with torch.no_grad():
        for batch in loader:
            for decision in DECISIONS:
                net.copy_decision = decision
                R, t, _ = net.select_pose(module(batch))
                metrics[decision].update(R, t, batch["R"], batch["t"], batch["obj_id"])
    results = {d: m.compute() for d, m in metrics.items()}
    print_side_by_side(results, FIGURES, f"{args.ckpt} ({args.split} split)")


if __name__ == "__main__":
    main()
