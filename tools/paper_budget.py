"""Device-hours of `make ablation SCALE=paper`, per table, from a measured per-sample time.

    python tools/paper_budget.py --measure                     # time one training step here
    python tools/paper_budget.py --seconds dttdnet=7.1 densefusion=0.9

Every sweep of sweeps/ is expanded at the paper scale (the paper's widths, 1000 points, 160-px
crops, 100 epochs) with the runner's own job keys, so a job shared by several tables is counted
once (in the first table that uses it, in file order). A job's time is

    epochs x training samples per epoch x seconds per training sample

with seconds per sample measured on this device (``--measure``: forward, loss, backward and
AdamW step of the preset's network on a batch of the preset's size, median of repeats, the same
step as ``benchmarks/bench_models.py``) or given (``--seconds``). Training samples per epoch:
DTTD-Mobile's 8,622 real + ~20,000 synthetic training frames (``--dttd-samples``; one object per
frame and step, as the release's loader draws them: a loader over every instance multiplies
this by the objects per frame), and for the noise sweeps' generated data the instance count of
its training frames (``--synthetic-samples``: 1,600 frames of about 4.2 objects). Validation,
testing and data generation are not counted. On a CPU the figures are CPU-hours of this
machine; run it on the cluster's GPU (``--measure``) for GPU-hours.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

import torch

from dttd.reports.report import expand_all
from dttd.reports.sweep import SWEEPS_DIR, Job, load_sweep, unique_jobs

REPO = Path(__file__).resolve().parents[1]
#: benchmarks/ is not installed: --measure imports its bench_models from there.
sys.path.insert(0, str(REPO / "benchmarks"))

DTTD_MOBILE_TRAIN_FRAMES = 8622 + 20000
SYNTHETIC_TRAIN_SAMPLES = 1600 * 4.2


def _family(job: Job) -> str:
    return "densefusion" if "model=densefusion" in job.overrides else "dttdnet"


def _generated(job: Job) -> bool:
    return any(o.startswith("data=synthetic") for o in job.overrides)


def measure(repeats: int = 3) -> dict[str, float]:
    """Seconds per training sample of M8P4 + GFF and DenseFusion at the paper preset here."""
    from bench_models import _batch, _build, _train_step

    device = "cuda" if torch.cuda.is_available() else "cpu"
    out = {}
    for family, overrides in (("dttdnet", ["model=m8p4", "+gff=true"]),
                              ("densefusion", ["model=densefusion"])):  # fmt: skip
        cfg, model_cfg, net, loss = _build("paper", overrides)
        B = int(cfg.data.batch_size) if device == "cuda" else 1
        batch = _batch(B, int(cfg.data.num_points), int(cfg.data.crop_size),
                       int(cfg.data.num_model_points), int(model_cfg.get("symmetry_copies", 0)) or 1)  # fmt: skip
        net = net.to(device)
        batch = {k: v.to(device) if hasattr(v, "to") else v for k, v in batch.items()}
        step = _train_step(net, loss, batch)
        step()  # warm-up
        times = []
        for _ in range(repeats):
            if device == "cuda":
                torch.cuda.synchronize()
            t0 = time.perf_counter()
            step()
            if device == "cuda":
                torch.cuda.synchronize()
            times.append((time.perf_counter() - t0) / B)
        out[family] = statistics.median(times)
        print(f"measured {family}: {out[family]:.3f} s per training sample on {device} "
              f"(batch {B}, median of {repeats})", flush=True)  # fmt: skip
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--measure", action="store_true", help="time a training step on this device")
    p.add_argument("--seconds", nargs="*", default=[], help="FAMILY=SECONDS per training sample")
    p.add_argument("--epochs", type=int, default=100)
    p.add_argument("--dttd-samples", type=float, default=DTTD_MOBILE_TRAIN_FRAMES)
    p.add_argument("--synthetic-samples", type=float, default=SYNTHETIC_TRAIN_SAMPLES)
    args = p.parse_args(argv)
    seconds = {k: float(v) for k, v in (s.split("=", 1) for s in args.seconds)}
    if args.measure:
        seconds.update(measure())
    if set(seconds) != {"dttdnet", "densefusion"}:
        p.error("give --measure or --seconds dttdnet=S densefusion=S")
    names = sorted(p.stem for p in SWEEPS_DIR.glob("*.yaml"))
    specs = [load_sweep(n) for n in names]
    jobs, _ = expand_all(specs, "paper", REPO / "outputs" / "sweeps" / "paper")
    seen: set[str] = set()
    print(f"\n| table | new jobs (DTTDNet / DenseFusion) | device-hours | "
          f"({args.epochs} epochs; s per sample: DTTDNet {seconds['dttdnet']:.3g}, "
          f"DenseFusion {seconds['densefusion']:.3g}) |")  # fmt: skip
    print("|---|---|---|---|")
    total = 0.0
    for spec in specs:
        mine = [j for j in unique_jobs(jobs) if j.sweep == spec.name and j.key not in seen]
        seen.update(j.key for j in mine)
        hours = 0.0
        for job in mine:
            samples = args.synthetic_samples if _generated(job) else args.dttd_samples
            hours += args.epochs * samples * seconds[_family(job)] / 3600.0
        total += hours
        n_df = sum(_family(j) == "densefusion" for j in mine)
        print(f"| {spec.name} | {len(mine) - n_df} / {n_df} | {hours:,.0f} | |")
    print(f"| all ({len(seen)} distinct jobs) | | {total:,.0f} | |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
