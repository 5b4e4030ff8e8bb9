"""Does a trained network's per-point feature carry the rotation? A probe on frozen features.

Runs a checkpoint over the training and validation splits (no augmentation), takes the input of
the pose heads (the fused per-point features) of every instance, pools them (mean and max over the
points), and fits a small MLP probe from the pooled features to the ground-truth rotation (6D
form, L2 on the two first columns) on the training instances; reports the probe's median rotation
error on validation, per family, beside the network's own. A probe far better than the network
means the features hold the rotation and the head's training is what fails; a probe near chance
means the features do not hold it.

    python tools/probe_rotation_features.py <run>/checkpoints/last.ckpt [--max-train 4000]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import torch

from dttd.lit.checkpoint import load_module
from dttd.lit.run import load_run_config


def collect(module, loader, limit: int):
    feats, R_gt, R_net, obj = [], [], [], []
    captured = {}
    hook = module.net.heads.register_forward_pre_hook(lambda m, args: captured.update(x=args[0]))
    n = 0
    with torch.no_grad():
        for batch in loader:
            out = module(batch)
            x = captured["x"].float()  # (B, N, F)
            feats.append(torch.cat([x.mean(1), x.amax(1)], dim=-1))
            R_gt.append(batch["R"].float())
            R_net.append(module.net.select_pose(out)[0].float())
            obj.append(batch["obj_id"])
            n += len(batch["obj_id"])
            if n >= limit:
                break
    hook.remove()
    return torch.cat(feats), torch.cat(R_gt), torch.cat(R_net), torch.cat(obj)


def angle_deg(A, B):
    tr = (A.transpose(-1, -2) @ B).diagonal(dim1=-2, dim2=-1).sum(-1)
    return torch.rad2deg(torch.arccos(((tr - 1) / 2).clamp(-1, 1)))


def main() -> None:
    from hydra.utils import instantiate

    from dttd.models.heads import rotation_from_6d

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("--max-train", type=int, default=4000)
    ap.add_argument("--steps", type=int, default=1500)
    args = ap.parse_args()
    cfg = load_run_config(args.ckpt)
    dm = instantiate(cfg.data, augment=False, num_workers=0, cache_crops="none", progress=False)
    dm.prepare_data()
    dm.setup("fit")
    module = load_module(args.ckpt)
    train = collect(module, dm.train_dataloader(), args.max_train)
    val = collect(module, dm.val_dataloader(), 10**9)
    X, Xv = train[0], val[0]
    mu, sd = X.mean(0), X.std(0) + 1e-6
    X, Xv = (X - mu) / sd, (Xv - mu) / sd
    target = train[1][..., :2].transpose(-1, -2).reshape(len(X), 6)
    torch.manual_seed(0)
    probe = torch.nn.Sequential(torch.nn.Linear(X.shape[1], 256), torch.nn.ReLU(),
                                torch.nn.Linear(256, 6))  # fmt: skip
    opt = torch.optim.Adam(probe.parameters(), 1e-3, weight_decay=1e-4)
    for _ in range(args.steps):
        idx = torch.randint(0, len(X), (256,))
        loss = (probe(X[idx]) - target[idx]).square().mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        R_probe = rotation_from_6d(probe(Xv))
    err_probe, err_net = angle_deg(R_probe, val[1]), angle_deg(val[2], val[1])
    from dttd.data.synthetic.objects import OBJECTS

    family = {i - 1: s.family for i, s in OBJECTS.items()}
    print(f"validation instances {len(Xv)}; median rotation error (deg): probe / network")
    print(f"  all      {err_probe.median():6.1f} / {err_net.median():6.1f}")
    for fam in sorted(set(family.values())):
        m = torch.tensor([family.get(int(o), "") == fam for o in val[3]])
        if m.any():
            print(
                f"  {fam:8s} {err_probe[m].median():6.1f} / {err_net[m].median():6.1f}  (n={int(m.sum())})"
            )


if __name__ == "__main__":
    main()
