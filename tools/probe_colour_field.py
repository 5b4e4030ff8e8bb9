"""How fast can a colour field learn the prints? Fields fitted alone, at the ground truth.

The appearance copy classifier tells which shape-symmetric copy a pose is by comparing the
points' colours with a colour field. This probe takes the network out: each field setting is
fitted on the training split's pixels at their ground-truth object coordinates (the loss's
``appearance`` term under ``model.copy_fit_pose=gt``, nothing else), and every ``--every``
steps the vote is scored on the validation splits at the ground truth: each instance's pose is
replaced by a random one of its copies, and the error is the angle between the copy the vote
picks and that one (0 when the field tells the copy; what the appearance-aware error would be
with a perfect raw pose). Prints the median per family and split at each evaluation step.

    python tools/probe_colour_field.py <run>/checkpoints/best.ckpt [--steps 1500] \
        [--settings grid24 mlp]

The checkpoint gives the data (its run's config) and the copies' table; its own weights are not
used. Settings: ``mlp`` (the shared MLP field, width 32), ``gridG`` (a G^3 grid per object,
``model.copy_grid_size``), ``...-nowd`` (no weight decay); every field at the main job's rate
for the classifier (``optim.lr`` x its ``lr_scale``, constant) and weight decay 0.05.
"""

from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path
from typing import Any

import torch
from scoring import load_for_scoring

LR = 2e-3 * 30.0  # the CPU preset's optim.lr x optim.lr_scale.AppearanceCopyClassifier
WEIGHT_DECAY = 0.05


def build(setting: str, num_classes: int, model_points: dict[int, torch.Tensor]) -> Any:
    """The classifier of one setting (64 voting points in training, 128 in eval)."""
    from dttd.models.heads import AppearanceCopyClassifier

    name = setting.removesuffix("-nowd")
    grid = int(name.removeprefix("grid")) if name.startswith("grid") else 0
    if name != "mlp" and not grid:
        raise SystemExit(f"unknown setting {setting!r}: mlp, gridG, with -nowd")
    clf = AppearanceCopyClassifier(num_classes, points=64, eval_points=128, grid_size=grid)
    clf.set_surface(model_points)
    return clf


def colours_of(batch: dict[str, torch.Tensor]) -> torch.Tensor:
    """Each point's pixel colour, ``(B, N, 3)``, as the network reads it."""
    rgb, choose = batch["rgb"], batch["choose"]
    return torch.gather(rgb.flatten(2), 2, choose[:, None].expand(-1, 3, -1)).transpose(1, 2)


def copy_errors(
    clf: Any, loader: Any, table: torch.Tensor, valid: torch.Tensor, seed: int = 0
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(obj_id (n,), error deg (n,))`` of the vote at a random copy of the ground truth."""
    gen = torch.Generator().manual_seed(seed)
    ids, errors = [], []
    clf.eval()
    with torch.no_grad():
        for batch in loader:
            obj, R_gt, t_gt = batch["obj_id"], batch["R"].float(), batch["t"].float()
            copies, ok = table[obj], valid[obj]  # (B, K, 4, 4), (B, K)
            weights = ok.float() / ok.float().sum(1, keepdim=True)
            k = torch.multinomial(weights, 1, generator=gen)[:, 0]
            S = copies[torch.arange(len(k)), k]
            R_raw = R_gt @ S[:, :3, :3]
            t_raw = t_gt + (R_gt @ S[:, :3, 3:]).squeeze(-1)
            logits, _ = clf(colours_of(batch), batch["points"].float(), R_raw, t_raw, copies,
                            obj, ok)  # fmt: skip
            pick = logits.masked_fill(~ok, -torch.inf).argmax(1)
            S_pick = copies[torch.arange(len(k)), pick, :3, :3]
            rel = S_pick.transpose(1, 2) @ S[:, :3, :3]
            cos = ((rel.diagonal(dim1=1, dim2=2).sum(-1) - 1) / 2).clamp(-1, 1)
            ids.append(obj)
            errors.append(torch.rad2deg(torch.acos(cos)))
    clf.train()
    return torch.cat(ids), torch.cat(errors)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--steps", type=int, default=1500)
    ap.add_argument("--every", type=int, nargs="+", default=[100, 300, 650, 1500],
                    help="the steps at which the fields are scored")  # fmt: skip
    ap.add_argument("--settings", nargs="+", default=["grid24", "mlp"])
    args = ap.parse_args()
    torch.manual_seed(0)
    module, dm, val_loaders, _ = load_for_scoring(args.ckpt, "val", cache_crops="preload")
    net: Any = module.net
    table, valid = net.symmetry_table.float(), net.symmetry_valid
    points = {int(c): torch.as_tensor(p).float() for c, p in dm.eval_model_points.items()}
    family = {int(c): (info.family or str(c)) for c, info in dm.object_info.items()}
    val_loaders = val_loaders if isinstance(val_loaders, list) else [val_loaders]
    names = list(getattr(dm, "eval_set_names", [None]))[: len(val_loaders)]
    labels = [dm.eval_set_label(n) if hasattr(dm, "eval_set_label") else "val" for n in names]
    C = table.shape[0]
    fields = {s: build(s, C, points) for s in args.settings}
    opts = {s: torch.optim.AdamW(f.parameters(), lr=LR,
                                 weight_decay=0.0 if s.endswith("-nowd") else WEIGHT_DECAY)
            for s, f in fields.items()}  # fmt: skip
    seconds = dict.fromkeys(fields, 0.0)
    step = 0
    print(f"{args.ckpt}: fields fitted alone at the ground truth, lr {LR:g}; median copy error "
          "(deg) at the ground truth's pose, per split and family")  # fmt: skip
    while step < args.steps:
        for batch in dm.train_dataloader():
            step += 1
            colours = colours_of(batch)
            for s, clf in fields.items():
                start = time.perf_counter()
                fit = clf.fit_at(colours, batch["points"].float(), batch["R"].float(),
                                 batch["t"].float(), batch["obj_id"])  # fmt: skip
                opts[s].zero_grad()
                fit.mean().backward()
                opts[s].step()
                seconds[s] += time.perf_counter() - start
            if step in args.every or step == args.steps:
                for label, loader in zip(labels, val_loaders, strict=True):
                    for s, clf in fields.items():
                        obj, err = copy_errors(clf, loader, table, valid)
                        rows = {f: [e for o, e in zip(obj.tolist(), err.tolist()) if family[o] == f]
                                for f in sorted(set(family.values()))}  # fmt: skip
                        cells = "  ".join(f"{f} {statistics.median(v):5.1f}"
                                          for f, v in rows.items() if v)  # fmt: skip
                        print(
                            f"step {step:5d}  {label:<11} {s:<12} all {err.median():5.1f}  "
                            f"{cells}  (fit {seconds[s]:.1f} s)",
                            flush=True,
                        )
            if step >= args.steps:
                break


if __name__ == "__main__":
    main()
