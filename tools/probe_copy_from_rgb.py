"""Can the colour crop alone tell which shape-symmetric copy of the pose is the true one?

A control for the symmetry head: a plain small CNN (no points, no DTTDNet) trained on the same
crops the network sees, to classify the canonical copy index (``canonical_symmetric_target``: the
copy of the ground truth closest to the camera axes, among the object's shape symmetries). If
this CNN learns it, the print carries the information at this crop size; if it stays at the
majority rate, no loss on the pose network can get it from the colour branch either.

    python tools/probe_copy_from_rgb.py [--root data/synthetic-<hash>] [--crop 48] [--epochs 6]

Prints the validation accuracy per family beside the majority-class rate of that family.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import torch
from torch import nn


def labels(ds, table, valid):
    from dttd.models.losses import canonical_symmetric_target

    R = torch.stack([torch.as_tensor(r.R, dtype=torch.float32) for r in ds.records])
    t = torch.zeros(len(R), 3)
    obj = torch.tensor([r.obj_id for r in ds.records])
    _, _, k = canonical_symmetric_target(R, t, table[obj], valid[obj])
    return k, obj


class SmallCNN(nn.Module):
    def __init__(self, num_classes: int, copies: int, width: int = 32):
        super().__init__()
        w = width
        self.body = nn.Sequential(
            nn.Conv2d(3, w, 3, padding=1), nn.BatchNorm2d(w), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(w, 2 * w, 3, padding=1), nn.BatchNorm2d(2 * w), nn.ReLU(), nn.MaxPool2d(2),
            nn.Conv2d(2 * w, 4 * w, 3, padding=1), nn.BatchNorm2d(4 * w), nn.ReLU(),
            nn.MaxPool2d(2),
            nn.Conv2d(4 * w, 4 * w, 3, padding=1), nn.BatchNorm2d(4 * w), nn.ReLU(),
            nn.AdaptiveAvgPool2d(2), nn.Flatten(),
        )  # fmt: skip
        self.embed = nn.Embedding(num_classes, 16 * w)
        self.head = nn.Linear(16 * w, copies)

    def forward(self, rgb, obj):
        return self.head(torch.relu(self.body(rgb) + self.embed(obj)))


def main() -> None:
    from dttd.data.dttd_mobile import DTTDMobileDataset
    from dttd.data.synthetic.objects import OBJECTS
    from dttd.symmetry import shape_symmetry_table

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--root", type=Path, default=None)
    ap.add_argument("--crop", type=int, default=48)
    ap.add_argument("--epochs", type=int, default=6)
    args = ap.parse_args()
    root = args.root or sorted(Path("data").glob("synthetic-*"))[0]
    opts = dict(num_points=16, crop_size=args.crop, num_model_points=50, cache_crops="preload",
                progress=False)  # fmt: skip
    train = DTTDMobileDataset(root, "config/train_data_list.txt", augment=True, **opts)
    val = DTTDMobileDataset(root, "config/val_data_list.txt", augment=False, **opts)
    table, counts = shape_symmetry_table(train.object_info, train.num_classes, 36)
    valid = torch.arange(table.shape[1])[None] < counts[:, None]
    y_train, obj_train = labels(train, table, valid)
    y_val, obj_val = labels(val, table, valid)
    torch.manual_seed(0)
    net = SmallCNN(train.num_classes, table.shape[1])
    opt = torch.optim.AdamW(net.parameters(), 2e-3, weight_decay=1e-4)
    mask = valid
    start = time.perf_counter()
    for epoch in range(args.epochs):
        net.train()
        order = torch.randperm(len(train))
        for i in range(0, len(order), 64):
            idx = order[i : i + 64].tolist()
            rgb = torch.stack([train[j]["rgb"] for j in idx])
            logits = net(rgb, obj_train[idx]).masked_fill(~mask[obj_train[idx]], -1e4)
            loss = nn.functional.cross_entropy(logits, y_train[idx])
            opt.zero_grad()
            loss.backward()
            opt.step()
        net.eval()
        with torch.no_grad():
            rgb = torch.stack([val[j]["rgb"] for j in range(len(val))])
            pred = net(rgb, obj_val).masked_fill(~mask[obj_val], -1e4).argmax(-1)
        print(f"epoch {epoch + 1}: loss {loss.item():.3f}, val accuracy "
              f"{(pred == y_val).float().mean():.3f} [{time.perf_counter() - start:.0f}s]",
              flush=True)  # fmt: skip
    family = {i - 1: s.family for i, s in OBJECTS.items()}
    fam_val = [family.get(int(o), "?") for o in obj_val]
    print("family   accuracy  majority  (n)")
    for fam in sorted(set(fam_val)):
        m = torch.tensor([f == fam for f in fam_val])
        maj = torch.bincount(y_val[m]).max().item() / int(m.sum())
        acc = (pred[m] == y_val[m]).float().mean().item()
        print(f"{fam:8s} {acc:8.3f} {maj:9.3f}  ({int(m.sum())})")


if __name__ == "__main__":
    main()
