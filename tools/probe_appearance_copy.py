"""Would a colour field fitted to the pixels pick the symmetry head's copy better? A probe.

Runs a trained symmetry-head checkpoint over the training split (no augmentation) and a test
split, keeps each instance's raw pose (the most confident point's), its observed points and their
pixel colours, and trains only an :class:`~dttd.models.heads.AppearanceCopyClassifier` on the
training instances (its colour-field fit to the ground truth's copy plus the copy cross-entropy,
the weights the main job's loss gives them) with the network frozen. It then scores the test
split with the copy each decides, the network's own classifier beside the probe's, with the
project's metric object: copy accuracy, ADD AUC, ADD < 2 cm and the appearance-aware median
rotation error, per family and pooled. Nothing is written into the run.

``--pose gt`` replaces the raw pose by the ground truth's canonical copy (what a perfect raw pose
would be) for training and testing: how far the colours alone go once the geometry is right.
``--cache FILE`` keeps the collected instances (the slow part) for the next call.
``--points``, ``--width``, ``--frequencies``: the probe's field (the shipped field's defaults);
``--inlier-radius R`` (m): only the points within R of the model surface vote and fit;
``--lr``: the probe's learning rate (cosine from it over ``--steps``).

    python tools/probe_appearance_copy.py <run>/checkpoints/last.ckpt [--steps 1250] [--pose gt]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch
from scoring import load_for_scoring, metric_options, print_side_by_side

FIGURES = (("copy", "copy right %", 1), ("add_auc", "ADD AUC", 2), ("add_lt_2cm", "ADD<2cm %", 1),
           ("rot_err_sym_median", "R sym. deg", 1))  # fmt: skip


def collect(module, loader, limit: int) -> dict[str, torch.Tensor]:
    """Raw poses, points, pixel colours, ground truth and the network's copy of each instance."""
    from dttd.models.losses import canonical_symmetric_target

    net = module.net
    keys = (
        "R_raw",
        "t_raw",
        "points",
        "colours",
        "obj",
        "R",
        "t",
        "label",
        "net_copy",
        "R_canon",
        "t_canon",
    )
    rows: dict[str, list[torch.Tensor]] = {k: [] for k in keys}
    n = 0
    with torch.no_grad():
        for batch in loader:
            out = module(batch)
            raw = {"rot": out["rot_raw"], "trans": out["trans_raw"], "conf": out["conf"]}
            R_raw, t_raw, _ = net.select_pose(raw)
            rgb, choose = batch["rgb"].float(), batch["choose"]
            pixel = torch.gather(rgb.flatten(2), 2, choose[:, None].expand(-1, 3, -1))
            obj = batch["obj_id"]
            R_canon, t_canon, label = canonical_symmetric_target(
                batch["R"].float(), batch["t"].float(), net.symmetry_table[obj],
                net.symmetry_valid[obj])  # fmt: skip
            for key, value in (("R_raw", R_raw), ("t_raw", t_raw), ("points", batch["points"]),
                               ("colours", pixel.transpose(1, 2)), ("obj", obj),
                               ("R", batch["R"]), ("t", batch["t"]), ("label", label),
                               ("net_copy", out["sym_logits"].argmax(-1)),
                               ("R_canon", R_canon), ("t_canon", t_canon)):  # fmt: skip
                rows[key].append(value.float() if value.is_floating_point() else value)
            n += len(obj)
            if n >= limit:
                break
    return {k: torch.cat(v) for k, v in rows.items()}


def train_probe(
    net,
    data,
    steps: int,
    batch: int,
    symmetry_weight: float,
    seed: int,
    surface,
    lr: float = 1e-3,
    **field_options,
):
    from dttd.models.heads import AppearanceCopyClassifier

    torch.manual_seed(seed)
    probe = AppearanceCopyClassifier(net.num_classes, **field_options)
    probe.set_surface(surface)
    opt = torch.optim.AdamW(probe.parameters(), lr=lr, weight_decay=0.0)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps, eta_min=1e-5)
    n = len(data["obj"])
    for step in range(steps):
        idx = torch.randint(0, n, (batch,))
        obj = data["obj"][idx]
        logits, fit = probe(data["colours"][idx], data["points"][idx], data["R_raw"][idx],
                            data["t_raw"][idx], net.symmetry_table[obj], obj)  # fmt: skip
        logits = logits.masked_fill(~net.symmetry_valid[obj], -1e4)
        label = data["label"][idx]
        ce = torch.nn.functional.cross_entropy(logits, label)
        loss = fit.gather(1, label[:, None]).mean() + symmetry_weight * ce
        opt.zero_grad()
        loss.backward()
        opt.step()
        sched.step()
        if step % max(1, steps // 5) == 0 or step == steps - 1:
            fitted = float(fit.detach().gather(1, label[:, None]).mean())
            print(f"  step {step:5d}  fit {fitted:.3f}  copy CE {float(ce.detach()):.3f}")
    return probe.eval()


def decide(probe, net, data, chunk: int = 256) -> torch.Tensor:
    picks = []
    with torch.no_grad():
        for s in range(0, len(data["obj"]), chunk):
            sl = slice(s, s + chunk)
            obj = data["obj"][sl]
            logits, _ = probe(data["colours"][sl], data["points"][sl], data["R_raw"][sl],
                              data["t_raw"][sl], net.symmetry_table[obj], obj)  # fmt: skip
            picks.append(logits.masked_fill(~net.symmetry_valid[obj], -1e4).argmax(-1))
    return torch.cat(picks)


def main() -> None:
    from dttd.metrics import PoseMetrics

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--split", choices=("val", "test"), default="test")
    ap.add_argument("--max-train", type=int, default=7000)
    ap.add_argument("--steps", type=int, default=1250)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--pose", choices=("network", "gt"), default="network")
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--points", type=int, default=32, help="points that vote (of N)")
    ap.add_argument("--width", type=int, default=32, help="the colour field's hidden width")
    ap.add_argument("--frequencies", type=int, default=5, help="Fourier octaves")
    ap.add_argument("--lr", type=float, default=1e-3, help="the probe's peak learning rate")
    ap.add_argument("--inlier-radius", type=float, default=0.0, help="m; 0: every point votes")
    args = ap.parse_args()
    module, dm, loader, cfg = load_for_scoring(args.ckpt, args.split, augment=False)
    dm.setup("fit")  # the probe trains on the training split
    net = module.net
    if getattr(net, "symmetry_head", None) is None:
        raise SystemExit(f"{args.ckpt}: the network has no symmetry head (no copy to decide)")
    if args.cache is not None and args.cache.is_file():
        train, held = torch.load(args.cache, weights_only=True)
    else:
        print("collecting the training split ...")
        train = collect(module, dm.train_dataloader(), args.max_train)
        held = collect(module, loader, 10**9)
        if args.cache is not None:
            torch.save((train, held), args.cache)
    if args.pose == "gt":
        for data in (train, held):
            data["R_raw"], data["t_raw"] = data["R_canon"], data["t_canon"]
    weight = float(cfg.loss.get("symmetry_weight", 0.02))
    print(f"training the probe on {len(train['obj'])} instances: {args.steps} steps x {args.batch}")
    field = {"points": args.points, "width": args.width, "frequencies": args.frequencies,
             "inlier_radius": args.inlier_radius}  # fmt: skip
    print(f"colour field: {field}")
    surface = {int(k): torch.as_tensor(v) for k, v in dm.eval_model_points.items()}
    probe = train_probe(
        net, train, args.steps, args.batch, weight, args.seed, surface, lr=args.lr, **field
    )
    decisions = {"network": held["net_copy"], "probe": decide(probe, net, held)}
    options = metric_options(dm)
    results = {}
    for name, k in decisions.items():
        S = net.symmetry_table[held["obj"], k]  # (B, 4, 4)
        R = held["R_raw"] @ S[:, :3, :3].transpose(1, 2)
        t = held["t_raw"] - (R @ S[:, :3, 3:]).squeeze(-1)
        metric = PoseMetrics(**options)
        metric.update(R, t, held["R"], held["t"], held["obj"])
        results[name] = metric.compute()
        hit = (k == held["label"]).float()
        results[name]["all"]["copy"] = 100 * float(hit.mean())
        for fam, block in results[name]["per_family"].items():
            mask = torch.tensor([dm.object_info[int(o)].family == fam
                                 for o in held["obj"].tolist()])  # fmt: skip
            block["copy"] = 100 * float(hit[mask].mean())
    print_side_by_side(results, FIGURES, f"{args.ckpt} ({args.split} split)")


if __name__ == "__main__":
    main()
