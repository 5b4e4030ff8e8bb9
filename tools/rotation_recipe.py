"""Ablate the rotation recipe of the main job: one full `src/train.py` run per lever setting.

Each variant is the main job (`make train`'s defaults) plus a few Hydra overrides; a run that
already finished (its ``test/metrics.json`` exists) is not repeated, so the script is resumable
and a new variant costs one run. At the end it prints the test-split figures of every finished
run as a Markdown table and writes it to ``<out>/summary.md``.

    .venv/bin/python tools/rotation_recipe.py                      # every variant
    .venv/bin/python tools/rotation_recipe.py --only paper recipe  # some of them
    .venv/bin/python tools/rotation_recipe.py --table              # only the table

Each run takes as long as the main job (about 15 minutes on 2 cores), so the whole list takes
hours; ``--set`` adds overrides to every variant (e.g. ``--set data.root=PATH``). The README's
table up to the appearance copy classifier was measured with the earlier schedule, 8 full
epochs by steps: ``--set trainer.max_epochs=8 optim.cosine_over=steps
trainer.max_time=00:00:40:00`` (a 13-minute limit stops a run earlier on a loaded machine);
``recipe-budget`` is the shipped recipe with that schedule.
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]

#: The paper's settings at the CPU preset's widths (the main job before the rotation recipe).
PAPER = [
    "model.rotation_repr=quat",
    "model.center_points=false",
    "model.decoder_init_scale=1.0",
    "model.symmetry_copies=0",
    "model.dropout=0.1",
    "model.rgb_dropout=[0.3,0.15,0.15]",
    "loss.symmetry_target=nearest",
    "loss.symmetry_warmup_epochs=0",
    "optim.decay_margin=0.02",
]
#: The levers every later variant has: centred points, 6D rotation, an object-sized decoder
#: output at init, no lr/w decay.
LEVERS = [
    "model.center_points=true",
    "model.rotation_repr=6d",
    "model.decoder_init_scale=0.03",
    "optim.decay_margin=1e-6",
]
#: The variants measured (docs/results/main_job_history.md, in this order), each the main job
#: plus overrides. Variants whose lever left the code (``levers+coords``: the coordinate head;
#: ``recipe+texture_copy``; ``recipe+point_moments``) ran at commit d59cd50 and before.
#: ``recipe`` is the CPU preset as shipped (conf/experiment/cpu.yaml).
VARIANTS: dict[str, list[str]] = {
    "paper": PAPER,
    "levers+sym_warmup3": PAPER + LEVERS + ["loss.symmetry_warmup_epochs=3"],
    "levers+sym_loss": PAPER + LEVERS + ["loss.symmetry_warmup_epochs=8"],
    "recipe+sym_weight0.3": ["loss.symmetry_weight=0.3"],
    "recipe-head_context": ["model.head_context=false"],
    "recipe-budget": ["trainer.max_epochs=8", "optim.cosine_over=steps"],
    "recipe-head_norm": ["model.head_norm=false"],
    "recipe-appearance_copy": ["model.copy_classifier=pooled"],
    "recipe-fit_gt-copy64": ["model.copy_fit_pose=raw", "model.copy_points=32"],
    "recipe-copy64": ["model.copy_points=32"],
    "recipe+copy128": ["model.copy_points=128"],
    "recipe-fp32": ["trainer.precision=auto"],
    "recipe-field_lr-copy_eval128": ["optim.lr_scale={}", "model.copy_points_eval=0"],
    "recipe-field_lr30-copy_eval128": [
        "optim.lr_scale.AppearanceCopyClassifier=10",
        "model.copy_points_eval=0",
    ],
    "recipe-field_lr30": ["optim.lr_scale.AppearanceCopyClassifier=10"],
    "recipe+crop64": ["data.crop_size=64"],
    "recipe+rgb16": ["model.rgb_base_width=16"],
    "recipe": [],
}

FIGURES = [
    ("add_auc", "ADD AUC", 1, 1),
    ("add_lt_2cm", "ADD<2cm %", 1, 1),
    ("adds_auc", "ADD-S AUC", 1, 1),
    ("rot_err_median", "R med deg", 1, 1),
    ("rot_err_sym_median", "R sym deg", 1, 1),
    ("rot_err_shape_median", "R shape deg", 1, 1),
    ("trans_err_median", "t med cm", 2, 100),
    ("mssd_ar", "AR MSSD", 1, 1),
]


def run_variant(name: str, overrides: list[str], out: Path, extra: list[str]) -> bool:
    run_dir = out / name
    if (run_dir / "test" / "metrics.json").exists():
        print(f"[{name}] finished before, skipped")
        return True
    cmd = [sys.executable, str(ROOT / "src" / "train.py"), "logger=csv", "data.progress=false",
           f"hydra.run.dir={run_dir}", *overrides, *extra]  # fmt: skip
    print(f"[{name}] {' '.join(cmd[2:])}", flush=True)
    start = time.perf_counter()
    with open(out / f"{name}.log", "w") as log:
        rc = subprocess.call(cmd, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    print(f"[{name}] exit {rc} after {(time.perf_counter() - start) / 60:.1f} min", flush=True)
    return rc == 0


def _minutes(run_dir: Path) -> str:
    curve = run_dir / "learning_curve.csv"
    if not curve.exists():
        return ""
    rows = list(csv.DictReader(curve.open()))
    return f"{float(rows[-1]['minutes']):.1f}" if rows else ""


def table(out: Path) -> str:
    header = ["variant", *(label for _, label, _, _ in FIGURES), "train min", "overrides"]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name, overrides in VARIANTS.items():
        path = out / name / "test" / "metrics.json"
        if not path.exists():
            continue
        pooled = json.loads(path.read_text())["all"]
        cells = [f"{pooled[k] * scale:.{d}f}" for k, _, d, scale in FIGURES]
        shown = " ".join(overrides) if overrides else "(the CPU preset)"
        lines.append(
            f"| {name} | " + " | ".join(cells) + f" | {_minutes(out / name)} | `{shown}` |"
        )
    return "\n".join(lines) + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawTextHelpFormatter
    )
    parser.add_argument("--only", nargs="*", default=None, help=f"variants among {list(VARIANTS)}")
    parser.add_argument("--out", type=Path, default=ROOT / "outputs" / "rotation_recipe")
    parser.add_argument("--set", nargs="*", default=[], help="overrides added to every variant")
    parser.add_argument("--table", action="store_true", help="print the table, run nothing")
    args = parser.parse_args()
    unknown = set(args.only or []) - set(VARIANTS)
    if unknown:
        parser.error(f"unknown variants {sorted(unknown)}; known: {list(VARIANTS)}")
    args.out.mkdir(parents=True, exist_ok=True)
    if not args.table:
        for name in args.only or list(VARIANTS):
            run_variant(name, VARIANTS[name], args.out, args.set)
    text = table(args.out)
    (args.out / "summary.md").write_text(text)
    print(text)


if __name__ == "__main__":
    main()
