"""Do an exported ONNX file and its checkpoint give the same poses on a run's real test frames?

Runs ``PosePredictor.from_checkpoint`` (torch eager, fp32) and ``PosePredictor.from_onnx``
(onnxruntime) over every frame of a DTTD-Mobile-layout split (the synthetic data's included) and
prints the largest and median rotation (deg) and translation (mm) differences over all objects.

    python -m dttd.export ckpt_path=<run>/checkpoints/best.ckpt            # writes <run>/export/
    python tools/predictor_parity.py <run>/checkpoints/best.ckpt <run>/export/best.onnx \\
        data/synthetic-<hash> [--split test]
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np
from tqdm.auto import tqdm

from dttd import PosePredictor
from dttd.data.checks import read_image
from dttd.data.dttd_mobile import MM, frame_paths, read_meta
from dttd.inference.export import (
    ROTATION_TOLERANCE_DEG,
    TRANSLATION_TOLERANCE_M,
    pose_parity,
)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("ckpt", type=Path)
    ap.add_argument("onnx", type=Path)
    ap.add_argument("root", type=Path, help="dataset root in the DTTD-Mobile layout")
    ap.add_argument("--split", default="test")
    args = ap.parse_args()
    eager = PosePredictor.from_checkpoint(args.ckpt)
    onnx = PosePredictor.from_onnx(args.onnx)
    frames = (args.root / "config" / f"{args.split}_data_list.txt").read_text().split()
    rot, trans, times = [], [], {"torch": 0.0, "onnxruntime": 0.0}
    for frame in tqdm(frames, unit="frame", mininterval=5):
        paths = frame_paths(args.root, frame)
        meta = read_meta(paths["meta"], require_poses=False)
        rgb = read_image(paths["color"], channels=3)
        depth = read_image(paths["depth"], dtype=np.uint16, channels=1)
        label = read_image(paths["label"])
        masks = {int(i): label == int(i) for i in meta["objects"]}
        out = {}
        for name, predictor in (("torch", eager), ("onnxruntime", onnx)):
            t0 = time.perf_counter()
            out[name] = predictor(rgb, depth, masks, meta["K"], depth_scale=MM)
            times[name] += time.perf_counter() - t0
        for obj, a in out["torch"].items():
            b = out["onnxruntime"][obj]
            if a.ok != b.ok:
                raise SystemExit(f"{frame} object {obj}: one route has a pose, the other not")
            if a.ok:
                r, t = pose_parity(a.R[None], a.t[None], b.R[None], b.t[None])
                rot.append(r)
                trans.append(t * 1000)
    print(f"{len(rot)} objects in {len(frames)} frames ({args.root}, {args.split})")
    off = sum(r > ROTATION_TOLERANCE_DEG or t > TRANSLATION_TOLERANCE_M * 1000
              for r, t in zip(rot, trans, strict=True))  # fmt: skip
    print(f"beyond {ROTATION_TOLERANCE_DEG} deg or {TRANSLATION_TOLERANCE_M * 1000} mm: {off}; "
          "their differences (deg, mm): " + ", ".join(
              f"{r:.3g}/{t:.3g}" for r, t in zip(rot, trans, strict=True)
              if r > ROTATION_TOLERANCE_DEG or t > TRANSLATION_TOLERANCE_M * 1000))  # fmt: skip
    print(f"rotation difference: max {max(rot):.2e} deg, median {np.median(rot):.2e} deg")
    print(f"translation difference: max {max(trans):.2e} mm, median {np.median(trans):.2e} mm")
    print("time per frame: " + ", ".join(f"{k} {v / len(frames) * 1000:.1f} ms"
                                         for k, v in times.items()))  # fmt: skip


if __name__ == "__main__":
    main()
