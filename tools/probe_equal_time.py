"""Training-step time of the comparison's two models at the sweep preset, and the DenseFusion
epochs that give it DTTDNet's time budget.

    python tools/probe_equal_time.py [--threads 1] [--repeats 8]

The comparison sweeps train DTTDNet (M8P4 + GFF, CDL on CAD) and DenseFusion for the same
steps (``experiment=ablation_cpu``: 3 epochs). Their steps do not cost the same, so a fair
equal-time row gives DenseFusion ``epochs x (DTTDNet step / DenseFusion step)`` epochs. The two
models are timed interleaved (A, B, A, B, ...) on a batch of the preset's sizes, so a drifting or
shared machine slows both alike; ``--threads 1`` matches a sweep worker on the 2-core machine.
Prints the median step times, their ratio and the rounded epochs.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

import torch

from dttd.utils.hardware import describe_cpu

#: benchmarks/ is not installed: its bench_models builds and times the two models.
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_models import _batch, _build, _interleaved, _train_step

MODELS = {
    "DTTDNet (M8P4 + GFF)": ["model=m8p4", "+gff=true", "cdl=cad"],
    "DenseFusion": ["model=densefusion"],
}


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeats", type=int, default=8)
    p.add_argument("--preset", default="ablation_cpu")
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    print(f"CPU: {describe_cpu()}; preset {args.preset}")
    steps, epochs = [], None
    for overrides in MODELS.values():
        cfg, _, net, loss = _build(args.preset, overrides)
        batch = _batch(int(cfg.data.batch_size), int(cfg.data.num_points), int(cfg.data.crop_size),
                       int(cfg.data.num_model_points), 72)  # fmt: skip
        steps.append(_train_step(net, loss, batch))
        epochs = int(cfg.trainer.max_epochs)
    times = _interleaved(steps, args.repeats)
    medians = [statistics.median(t) for t in times]
    for name, t, m in zip(MODELS, times, medians):
        print(f"{name:22s} {m:.3f} s per step (median of {len(t)}, {min(t):.3f}-{max(t):.3f})")
    ratio = medians[0] / medians[1]
    assert epochs is not None
    print(f"ratio DTTDNet / DenseFusion: {ratio:.2f}; equal time: DenseFusion "
          f"trainer.max_epochs={round(epochs * ratio)} (DTTDNet {epochs})")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
