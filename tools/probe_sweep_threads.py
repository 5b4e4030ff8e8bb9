"""Seconds per training step of the sweep preset's M8P4 + GFF with 1 and 2 torch threads.

    python tools/probe_sweep_threads.py

Decides how to use a 2-core machine for `make ablation`: if one thread is less than twice as slow
as two, two single-threaded runners (`--threads 1`, started twice) finish the sweep sooner than
one two-threaded runner. Run it on a quiet machine: a job running beside it distorts both rows.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "benchmarks"))
from bench_models import _batch, _build, _train_step


def main() -> int:
    argparse.ArgumentParser(description=__doc__.splitlines()[0]).parse_args()
    cfg, _, net, loss = _build("ablation_cpu", ["model=m8p4", "+gff=true"])
    batch = _batch(int(cfg.data.batch_size), int(cfg.data.num_points), int(cfg.data.crop_size),
                   int(cfg.data.num_model_points), 72)  # fmt: skip
    step = _train_step(net, loss, batch)
    for threads in (2, 1, 2, 1):  # interleaved: a drifting machine hits both alike
        torch.set_num_threads(threads)
        step()
        times = []
        for _ in range(6):
            t0 = time.perf_counter()
            step()
            times.append(time.perf_counter() - t0)
        print(f"{threads} thread(s): {statistics.median(times):.3f} s per step (median of 6)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
