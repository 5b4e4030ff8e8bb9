"""How DenseFusion's CPU-preset widths were chosen: the candidate whose training step costs what
DTTDNet m2p1's does at the CPU preset (the main job is time-limited, so equal step cost gives
both models the same number of steps in its minutes).

Each candidate is ``experiment=cpu model=densefusion`` plus width overrides, built and trained
exactly as in ``benchmarks/bench_models.py`` (same loss, same random batch of the preset's
sizes), timed interleaved with m2p1 (medians). The shipped widths
(``conf/model/scale/densefusion/cpu.yaml``) are candidate C; "A" is a narrower first guess.

    .venv/bin/python tools/densefusion_cpu_widths.py [--repeats 5]
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
import bench_models

#: Candidate -> overrides on top of the shipped CPU widths (C = the shipped ones).
CANDIDATES = {
    "A": ["model.d_rgb=16", "model.up_channels=[32,16,16]", "model.point_widths=[16,32]",
          "model.fusion_widths=[64,128]", "model.head_widths=[64,32,32]"],
    "B": ["model.fusion_widths=[128,256]", "model.head_widths=[64,32,32]"],
    "C (shipped)": [],
    "D": ["model.rgb_base_width=16", "model.psp_channels=128", "model.up_channels=[64,32,32]",
          "model.fusion_widths=[128,256]"],
}  # fmt: skip


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeats", type=int, default=5)
    args = ap.parse_args()
    built = [bench_models._build("cpu", ["model=m2p1"])]
    built += [bench_models._build("cpu", ["model=densefusion", *o]) for o in CANDIDATES.values()]
    cfg = built[0][0]
    batch = bench_models._batch(
        int(cfg.data.batch_size), int(cfg.data.num_points), int(cfg.data.crop_size),
        int(cfg.data.num_model_points), 72,
    )  # fmt: skip
    steps = [bench_models._train_step(net, loss, batch) for _, _, net, loss in built]
    times = bench_models._interleaved(steps, args.repeats)
    ref = statistics.median(times[0])
    print(f"{'model':<24}{'step s':>10}{'/ m2p1':>9}{'parameters':>13}")
    names = ["m2p1 (reference)", *(f"DenseFusion {k}" for k in CANDIDATES)]
    for name, (_, _, net, _), t in zip(names, built, times, strict=True):
        params = sum(p.numel() for p in net.parameters())
        print(
            f"{name:<24}{statistics.median(t):>10.3f}{statistics.median(t) / ref:>9.2f}{params:>13,}"
        )


if __name__ == "__main__":
    main()
