"""Is a sweep job trained to its plateau? One configuration at several training lengths.

Runs ``src/train.py`` with the given overrides once per ``--epochs`` value (each a whole run: its
own cosine over its own steps, the test stage after it), and prints each run's steps, wall time
and test figures side by side, with the change from each length to the next. A sweep job is at
its plateau when doubling its training moves ADD AUC by less than a few points.

    python tools/probe_plateau.py --name ref --epochs 3 6 12 -- experiment=ablation_cpu \
        model=m8p4 cdl=cad +gff=true seed=0

Runs go to ``outputs/probes/plateau/<name>-e<epochs>/``; a finished run there is read again, not
retrained.
"""

from __future__ import annotations

import argparse
import itertools
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from dttd.metrics.spec import metric

ROOT = Path(__file__).resolve().parents[1]

#: the figures printed, keys of test/metrics.json's pooled block (labels and decimals from the
#: metric table, dttd.metrics.spec)
FIGURES = (
    "add_auc",
    "adds_auc",
    "rot_err_sym_median",
    "rot_err_shape_median",
    "trans_err_median",
    "mssd_ar",
)


def run(epochs: int, overrides: list[str], out_dir: Path) -> dict[str, Any]:
    """Train and test one length (or read a finished run); its metrics with the wall time."""
    metrics_path = out_dir / "test" / "metrics.json"
    timing = out_dir / "probe_seconds.txt"
    if not metrics_path.is_file():
        out_dir.mkdir(parents=True, exist_ok=True)
        cmd = [sys.executable, str(ROOT / "src" / "train.py"), "logger=none",
               f"paths.output_dir={out_dir}", f"trainer.max_epochs={epochs}", *overrides]  # fmt: skip
        start = time.perf_counter()
        with open(out_dir / "probe.log", "w") as log:
            proc = subprocess.run(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
        if proc.returncode != 0 or not metrics_path.is_file():
            raise SystemExit(f"{out_dir / 'probe.log'}: the run failed (exit {proc.returncode})")
        timing.write_text(f"{time.perf_counter() - start:.1f}\n")
    metrics = json.loads(metrics_path.read_text())
    info = metrics.get("run", {})
    return {**metrics["all"], "steps": info.get("global_step"),
            "seconds": float(timing.read_text()) if timing.is_file() else float("nan")}  # fmt: skip


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--name", required=True, help="the probe's name (its output folders)")
    p.add_argument("--epochs", type=int, nargs="+", required=True, help="training lengths")
    p.add_argument("overrides", nargs="*", help="Hydra overrides of the run (after --)")
    a = p.parse_args(argv)
    if any(e < 1 for e in a.epochs):
        p.error("--epochs must be >= 1")
    results = {}
    for epochs in a.epochs:
        out_dir = ROOT / "outputs" / "probes" / "plateau" / f"{a.name}-e{epochs}"
        results[epochs] = run(epochs, list(a.overrides), out_dir)
    print(f"{a.name}: {' '.join(a.overrides)}")
    print("| figure | " + " | ".join(f"{e} epochs" for e in results) + " |")
    print("|---" * (len(results) + 1) + "|")
    print("| steps | " + " | ".join(str(r["steps"]) for r in results.values()) + " |")
    print("| wall time (train + test) | "
          + " | ".join(f"{r['seconds'] / 60:.1f} min" for r in results.values()) + " |")  # fmt: skip
    for key in FIGURES:
        spec = metric(key)
        cells = " | ".join(f"{r[key]:.{spec.decimals}f}" for r in results.values())
        print(f"| {spec.label} | {cells} |")
    lengths = list(results)
    for short, long in itertools.pairwise(lengths):
        delta = results[long]["add_auc"] - results[short]["add_auc"]
        print(f"ADD AUC from {short} to {long} epochs: {delta:+.2f}")


if __name__ == "__main__":
    main()
