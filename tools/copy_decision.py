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

from dttd.lit.checkpoint import load_module
from dttd.lit.run import load_run_config

DECISIONS = ("argmax", "expected_add")
FIGURES = (("add_auc", "ADD AUC", 2), ("add_lt_2cm", "ADD<2cm %", 1),
           ("rot_err_sym_median", "R sym. deg", 1), ("mssd_ar", "AR MSSD", 2))  # fmt: skip


def main() -> None:
    from hydra.utils import instantiate

    from dttd.metrics import PoseMetrics

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--split", choices=("val", "test"), default="test")
    args = ap.parse_args()
    cfg = load_run_config(args.ckpt)
    if cfg is None:
        raise SystemExit(f"{args.ckpt}: no run config beside the checkpoint")
    dm = instantiate(cfg.data, num_workers=0, cache_crops="none", progress=False)
    dm.prepare_data()
    dm.setup("test" if args.split == "test" else "fit")
    module = load_module(args.ckpt).eval()
    net = module.net
    if getattr(net, "symmetry_head", None) is None:
        raise SystemExit(f"{args.ckpt}: the network has no symmetry head (no copy to decide)")
    points = {int(k): torch.as_tensor(v) for k, v in dm.eval_model_points.items()}
    if float(net.symmetry_cost.abs().max()) == 0:  # a checkpoint from before the cost table
        net.set_symmetries(net.symmetry_table, net.symmetry_valid.sum(1), model_points=points)
    options = dict(model_points=points, class_names=dm.class_names, object_info=dm.object_info,
                   symmetric_classes=[int(c) for c in dm.symmetric_classes])  # fmt: skip
    metrics = {d: PoseMetrics(**options) for d in DECISIONS}
    loader = dm.test_dataloader() if args.split == "test" else dm.val_dataloader()
    with torch.no_grad():
        for batch in loader:
            for decision in DECISIONS:
                net.copy_decision = decision
                R, t, _ = net.select_pose(module(batch))
                metrics[decision].update(R, t, batch["R"], batch["t"], batch["obj_id"])
    results = {d: m.compute() for d, m in metrics.items()}
    print(f"{args.ckpt} ({args.split} split); each cell: argmax / expected_add\n")
    print("| instances | " + " | ".join(label for _, label, _ in FIGURES) + " |")
    print("|---" * (len(FIGURES) + 1) + "|")
    rows = {"all (pooled)": "all"} | {f"family: {f}": f for f in results["argmax"]["per_family"]}
    for name, key in rows.items():
        blocks = [results[d]["all"] if key == "all" else results[d]["per_family"][key]
                  for d in DECISIONS]  # fmt: skip
        cells = [" / ".join(f"{b[fig]:.{digits}f}" for b in blocks) for fig, _, digits in FIGURES]
        print(f"| {name} ({blocks[0]['count']}) | " + " | ".join(cells) + " |")


if __name__ == "__main__":
    main()
