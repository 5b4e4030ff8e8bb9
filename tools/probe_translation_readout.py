"""Which of the per-point translations should a checkpoint report? A probe on one checkpoint.

DTTDNet (like DenseFusion) reports the pose of its most confident point. Every point also votes
a translation; this probe scores one checkpoint with the reported rotation unchanged and the
translation read out in several ways, side by side per family:

* ``best``: the most confident point's (as reported);
* ``mean``: the confidence-weighted mean of every point's;
* ``median``: the per-axis median of every point's;
* ``topK`` (e.g. ``top8``): the mean of the K most confident points'.

The copy vote inside the forward is the network's own in every setting (it reads the most
confident point's pose); only the reported translation changes.

    python tools/probe_translation_readout.py <run>/checkpoints/best.ckpt [--split val] \
        [--settings best mean top8]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from scoring import SETTING_FIGURES, load_for_scoring, metric_options, print_side_by_side


def read_out(
    setting: str, trans: torch.Tensor, conf: torch.Tensor, best: torch.Tensor
) -> torch.Tensor:
    """The translation ``(B, 3)`` metres of ``setting`` from the points' ``trans (B, N, 3)``,
    ``conf (B, N)`` and the most confident point's ``best (B, 3)``."""
    if setting == "best":
        return best
    if setting == "mean":
        w = conf / conf.sum(1, keepdim=True).clamp_min(1e-12)
        return (trans * w[..., None]).sum(1)
    if setting == "median":
        return trans.median(dim=1).values
    k = min(int(setting[3:]), trans.shape[1])
    idx = conf.topk(k, dim=1).indices
    return trans.gather(1, idx[..., None].expand(-1, -1, 3)).mean(1)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--split", choices=("val", "test"), default="val")
    ap.add_argument("--settings", nargs="+", default=["best", "mean", "median", "top8"])
    args = ap.parse_args()
    for s in args.settings:
        if s not in ("best", "mean", "median") and not (s.startswith("top") and s[3:].isdigit()):
            raise SystemExit(f"unknown setting {s!r}: best, mean, median or topK (e.g. top8)")
    from dttd.metrics import PoseMetrics
    from dttd.models.contract import select_pose

    module, dm, loader, _ = load_for_scoring(args.ckpt, args.split)
    loaders = loader if isinstance(loader, list) else [loader]  # one per evaluation set
    set_names = list(getattr(dm, "eval_set_names", [None]))[: len(loaders)]
    figures = (*SETTING_FIGURES, ("trans_err_median", "t median m", 4))
    for set_name, set_loader in zip(set_names, loaders, strict=True):
        metrics = {name: PoseMetrics(**metric_options(dm)) for name in args.settings}
        with torch.no_grad():
            for batch in set_loader:
                out = module(batch)
                R, t, _ = select_pose(out)
                trans, conf = out["trans"].float(), out["conf"].float()
                for name in args.settings:
                    t_out = read_out(name, trans, conf, t.float()).to(t.dtype)
                    metrics[name].update(R, t_out, batch["R"], batch["t"], batch["obj_id"])
        results = {name: m.compute() for name, m in metrics.items()}
        label = dm.eval_set_label(set_name) if hasattr(dm, "eval_set_label") else args.split
        print_side_by_side(results, figures, f"{args.ckpt} ({args.split}: {label})")


if __name__ == "__main__":
    main()
