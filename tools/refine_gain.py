"""What DenseFusion's iterative refiner adds: one checkpoint scored with 0, 1, ..., K iterations.

Runs a checkpoint of a refining network (``model.refine_iterations=K``, refinement started
during training) over a split once per iteration count, with the estimator alone for 0, and
prints the project's figures per row. The estimator is the same in every row (it is frozen once
the refiner starts), so the differences are the refiner's. Nothing is written into the run.

    python tools/refine_gain.py <run>/checkpoints/last.ckpt [--split test]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from scoring import load_for_scoring, metric_options

FIGURES = (("add_auc", "ADD AUC", 2), ("adds_auc", "ADD-S AUC", 2), ("add_lt_2cm", "ADD<2cm %", 1),
           ("rot_err_sym_median", "R sym. deg", 1), ("trans_err_median", "t median m", 4))  # fmt: skip


def main() -> None:
    from dttd.metrics import PoseMetrics

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--split", choices=("val", "test"), default="test")
    args = ap.parse_args()
    module, dm, loader, cfg = load_for_scoring(args.ckpt, args.split)
    net = module.net
    if getattr(net, "refiner", None) is None:
        raise SystemExit(f"{args.ckpt}: the network has no refiner (model.refine_iterations=0)")
    if not bool(net.refine_active):
        raise SystemExit(
            f"{args.ckpt}: the refiner never started (the mean validation ADD(S) stayed above "
            f"optim.refine_margin={cfg.optim.get('refine_margin')}): nothing to measure"
        )
    options = metric_options(dm)
    trained = net.refine_iterations
    rows = {}
    for iterations in range(trained + 1):
        metric = PoseMetrics(**options)
        net.refine_active.fill_(iterations > 0)
        net.refine_iterations = max(iterations, 1)
        with torch.no_grad():
            for batch in loader:
                R, t, _ = net.select_pose(module(batch))
                metric.update(R, t, batch["R"], batch["t"], batch["obj_id"])
        rows[iterations] = metric.compute()["all"]
    print(f"{args.ckpt} ({args.split} split, {rows[0]['count']} instances; trained with "
          f"{trained} iterations)\n")  # fmt: skip
    print("| refiner iterations | " + " | ".join(label for _, label, _ in FIGURES) + " |")
    print("|---" * (len(FIGURES) + 1) + "|")
    for iterations, block in rows.items():
        cells = [f"{block[key]:.{digits}f}" for key, _, digits in FIGURES]
        name = "0 (the estimator)" if iterations == 0 else str(iterations)
        print(f"| {name} | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
