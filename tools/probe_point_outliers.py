"""How far do a split's observed points lie from their object's surface under the ground truth?

Per object family: the median, 90th percentile and share within 5 mm / 1 cm of each observed
point's distance to the object's model points (every evaluation point the data has) mapped into
the camera with the ground-truth pose. The share beyond 1 cm is what
``model.copy_inlier_radius`` keeps out of the appearance copy classifier's vote (LiDAR's flying
pixels at the object's edges, background pixels in the mask).

    python tools/probe_point_outliers.py <run>/checkpoints/best.ckpt [--split test]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np
import torch
from scoring import load_for_scoring


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path, help="a run's checkpoint (its data config is used)")
    ap.add_argument("--split", choices=("val", "test"), default="test")
    args = ap.parse_args()
    _, dm, loader, _ = load_for_scoring(args.ckpt, args.split, augment=False)
    surface = {int(k): torch.as_tensor(v).float() for k, v in dm.eval_model_points.items()}
    by_family: dict[str, list[np.ndarray]] = {}
    for batch in loader:
        points, R, t = batch["points"].float(), batch["R"].float(), batch["t"].float()
        local = (points - t[:, None]) @ R  # (B, N, 3) object frame, metres
        for i, obj in enumerate(batch["obj_id"].tolist()):
            d = torch.cdist(local[i], surface[obj]).amin(-1).numpy()
            by_family.setdefault(dm.object_info[obj].family, []).append(d)
    print("| family | points | median (mm) | 90th pct (mm) | within 5 mm | within 1 cm |")
    print("|---|---|---|---|---|---|")
    rows = {f: np.concatenate(v) for f, v in sorted(by_family.items())}
    rows["all"] = np.concatenate(list(rows.values()))
    for fam, d in rows.items():
        print(f"| {fam} | {len(d)} | {1e3 * np.median(d):.1f} | {1e3 * np.percentile(d, 90):.1f} "
              f"| {(d < 0.005).mean():.0%} | {(d < 0.01).mean():.0%} |")  # fmt: skip


if __name__ == "__main__":
    main()
