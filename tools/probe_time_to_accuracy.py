"""How soon the main job gets there: run it with some overrides for a few minutes of training
and read its learning curve.

    python tools/probe_time_to_accuracy.py --minutes 6 --name lr2e-3 -- optim.lr=2e-3

Each run is the real main job (its 13-minute cosine included) stopped at its first validation
past ``--minutes`` of training, so the curve up to there is the one the full run would draw. Prints, per validation,
the minutes, steps and both splits' ADD AUC and appearance-aware median, and the first minute
at which the low-noise split's validation ADD AUC reaches ``--target`` (the main job's target:
70 within 3 minutes). Runs go to ``outputs/probes/time_to_accuracy/<name>/``; an existing
curve there is read again without training (``--reuse``).

``--steps N`` stops at the first validation at or past step N instead, and ``--fixed-schedule``
makes the learning rate a function of the step alone (a cosine over the steps of the 6 epochs
the 13-minute budget holds on a 2-core machine, no time budget), so that two probes compare at
equal steps even when the machine's speed differs between them (another job beside one, or
another machine): the main job's own cosine follows the minutes.
"""

from __future__ import annotations

import argparse
import csv
import math
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: (column of learning_curve.csv, printed name)
COLUMNS = (
    ("val/add_auc", "ADD AUC dttd"),
    ("val/rot_err_sym_median", "R app. dttd"),
    ("val_low_noise/add_auc", "ADD AUC low"),
    ("val_low_noise/rot_err_sym_median", "R app. low"),
)


def read_curve(path: Path) -> list[dict[str, float]]:
    """The rows of a run's ``learning_curve.csv`` as floats (empty cells as NaN)."""
    with open(path) as f:
        return [
            {k: float(v) if v else math.nan for k, v in row.items()} for row in csv.DictReader(f)
        ]


def first_reaching(rows: list[dict[str, float]], key: str, target: float) -> float | None:
    """The minutes of the first validation whose ``key`` is at least ``target`` (None: never)."""
    for row in rows:
        if row.get(key, math.nan) >= target:
            return row["minutes"]
    return None


#: --fixed-schedule: the main job's cosine over 6 epochs of steps instead of over the minutes
FIXED_SCHEDULE = ("optim.cosine_over=steps", "trainer.max_epochs=6", "trainer.max_time=null")


def train_for(
    minutes: float, overrides: list[str], out_dir: Path, steps: int | None = None
) -> None:
    """Run ``src/train.py`` until its curve passes ``minutes`` of training (or ``steps``
    steps), then stop it."""
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "overrides.txt").write_text("\n".join(overrides) + "\n")
    cmd = [sys.executable, str(ROOT / "src" / "train.py"), "logger=none", "test=false",
           f"paths.output_dir={out_dir}", "callbacks.progress_bar.refresh_rate=0", *overrides]  # fmt: skip
    log = open(out_dir / "probe.log", "w")
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT,
                            start_new_session=True)  # fmt: skip
    curve = out_dir / "learning_curve.csv"
    try:
        while proc.poll() is None:
            time.sleep(5)
            if curve.is_file():
                rows = read_curve(curve)
                if rows and (
                    rows[-1]["step"] >= steps
                    if steps is not None
                    else rows[-1]["minutes"] >= minutes
                ):
                    break
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGTERM)
            proc.wait(timeout=60)
        log.close()
    if not curve.is_file():
        raise SystemExit(f"{out_dir / 'probe.log'}: the run wrote no learning curve")


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--minutes", type=float, default=6.0, help="minutes of training to run")
    p.add_argument("--name", required=True, help="the probe's name (its output folder)")
    p.add_argument("--target", type=float, default=70.0, help="low-noise validation ADD AUC")
    p.add_argument("--steps", type=int, default=None, help="stop at this step instead")
    p.add_argument("--fixed-schedule", action="store_true",
                   help="learning rate by step alone (" + " ".join(FIXED_SCHEDULE) + ")")  # fmt: skip
    p.add_argument("--reuse", action="store_true", help="read an existing curve, train nothing")
    p.add_argument("overrides", nargs="*", help="Hydra overrides of the main job (after --)")
    a = p.parse_args(argv)
    if a.minutes <= 0 or (a.steps is not None and a.steps <= 0):
        p.error("--minutes and --steps must be > 0")
    overrides = [*FIXED_SCHEDULE, *a.overrides] if a.fixed_schedule else list(a.overrides)
    out_dir = ROOT / "outputs" / "probes" / "time_to_accuracy" / a.name
    if not a.reuse:
        train_for(a.minutes, overrides, out_dir, a.steps)
    rows = read_curve(out_dir / "learning_curve.csv")
    saved = out_dir / "overrides.txt"
    overrides = saved.read_text().split() if saved.is_file() else overrides
    print(f"{a.name}: {' '.join(overrides) or '(the main job)'}")
    print("minutes  step  " + "  ".join(name for _, name in COLUMNS))
    for row in rows:
        cells = [f"{row.get(k, math.nan):>{len(n)}.1f}" for k, n in COLUMNS]
        print(f"{row['minutes']:7.2f} {row['step']:5.0f}  " + "  ".join(cells))
    reached = first_reaching(rows, "val_low_noise/add_auc", a.target)
    when = (
        f"{reached:.2f} min" if reached is not None else f"not within {rows[-1]['minutes']:.1f} min"
    )
    print(f"low-noise validation ADD AUC >= {a.target:g}: {when}")


if __name__ == "__main__":
    main()
