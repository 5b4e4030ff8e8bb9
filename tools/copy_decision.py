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

from scoring import (
    SETTING_FIGURES,
    load_for_scoring,
    metric_options,
    print_side_by_side,
    score_settings,
)

DECISIONS = ("argmax", "expected_add")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--split", choices=("val", "test"), default="test")
    args = ap.parse_args()
    module, dm, loader, _ = load_for_scoring(args.ckpt, args.split)
    net = module.net
    if getattr(net, "symmetry_head", None) is None:
        raise SystemExit(f"{args.ckpt}: the network has no symmetry head (no copy to decide)")
    if float(net.symmetry_cost.abs().max()) == 0:  # a checkpoint from before the cost table
        net.set_symmetries(net.symmetry_table, net.symmetry_valid.sum(1),
                           model_points=metric_options(dm)["model_points"])  # fmt: skip

    def deciding(decision: str):
        return lambda net: setattr(net, "copy_decision", decision)

    results = score_settings(module, dm, loader, {d: deciding(d) for d in DECISIONS})
    print_side_by_side(results, SETTING_FIGURES, f"{args.ckpt} ({args.split} split)")


if __name__ == "__main__":
    main()
