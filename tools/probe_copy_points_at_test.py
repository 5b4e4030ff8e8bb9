"""Does the copy classifier decide better at test time with more voting points? A probe.

The appearance copy classifier trains with ``copy_points`` of the observed points voting (its
cost grows with points x copies); at test time its cost matters little
(``model.copy_points_eval``). Runs one checkpoint
over a split once per voting count and scores each with the project's metric object, per family
and pooled. Nothing is written into the run's directory.

    python tools/probe_copy_points_at_test.py <run>/checkpoints/best.ckpt [--points 64 128]
"""

from __future__ import annotations

import argparse
from pathlib import Path

from scoring import SETTING_FIGURES, load_for_scoring, print_side_by_side, score_settings


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--split", choices=("val", "test"), default="test")
    ap.add_argument("--points", type=int, nargs="+", default=[64, 128])
    args = ap.parse_args()
    module, dm, loader, _ = load_for_scoring(args.ckpt, args.split)
    head = getattr(module.net, "symmetry_head", None)
    if head is None or not hasattr(head, "eval_points"):
        raise SystemExit(f"{args.ckpt}: the network has no field copy classifier")

    def voting(points: int):
        return lambda net: setattr(net.symmetry_head, "eval_points", points)

    settings = {f"{p} points": voting(p) for p in args.points}
    results = score_settings(module, dm, loader, settings)
    print_side_by_side(results, SETTING_FIGURES, f"{args.ckpt} ({args.split} split)")


if __name__ == "__main__":
    main()
