"""Does a refactor change results? Compare two git revisions on composed configs and a seeded run.

For each revision (a temporary ``git worktree``; its own ``src/`` is put first on ``PYTHONPATH``,
so the installed package of the checkout does not leak in):

1. ``--configs``: the ``data`` node of ``train`` composed for every experiment preset x data
   choice (with ``data.root`` set, so the real sources compose without their environment), and
   the resolved ``model`` node for every preset x DTTDNet variant setting (m2p1, m8p4, m8p4+GFF,
   m2p1 with cdl=none), compared key by key;
2. ``--run``: ``src/train.py experiment=tiny logger=none seed=S`` on one shared generated data
   directory, and the pooled test figures of the two runs compared (deterministic on CPU:
   identical figures mean identical training).

    .venv/bin/python tools/compare_revisions.py 8becf18 HEAD --configs --run
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
EXPERIMENTS = ("cpu", "ablation_cpu", "tiny", "paper")
DATA = ("synthetic", "synthetic_tabletop", "dttd_mobile", "ycb_video")
FIGURES = ("add_auc", "adds_auc", "rot_err_median", "trans_err_median", "count")

_COMPOSE = """
import json, sys
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf
import dttd.lit.config  # registers the schemas
MODELS = ("model=m2p1", "model=m8p4", "model=m8p4 +gff=true", "model=m2p1 cdl=none")
out = {}
with initialize_config_dir(config_dir=sys.argv[1], version_base="1.3"):
    for exp in sys.argv[2].split(","):
        for data in sys.argv[3].split(","):
            cfg = compose("train", overrides=[f"experiment={exp}", f"data={data}", "data.root=/x"])
            out[f"{exp}/{data}"] = OmegaConf.to_container(cfg.data, resolve=False)
        for extra in MODELS:
            cfg = compose("train", overrides=[f"experiment={exp}", *extra.split()])
            out[f"model {exp}/{extra}"] = OmegaConf.to_container(cfg.model, resolve=True)
print(json.dumps(out))
"""


def _env(tree: Path) -> dict[str, str]:
    return {**os.environ, "PYTHONPATH": str(tree / "src")}


def composed(tree: Path) -> dict:
    args = [
        sys.executable,
        "-c",
        _COMPOSE,
        str(tree / "conf"),
        ",".join(EXPERIMENTS),
        ",".join(DATA),
    ]
    proc = subprocess.run(args, env=_env(tree), capture_output=True, text=True, check=True)
    return json.loads(proc.stdout.strip().splitlines()[-1])


def tiny_run(tree: Path, out: Path, data_dir: Path, seed: int) -> dict:
    args = [sys.executable, "src/train.py", "experiment=tiny", "logger=none", f"seed={seed}",
            f"paths.data_dir={data_dir}", f"hydra.run.dir={out}"]  # fmt: skip
    subprocess.run(args, cwd=tree, env=_env(tree), check=True, capture_output=True)
    return json.loads((out / "test" / "metrics.json").read_text())["all"]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--configs", action="store_true")
    ap.add_argument("--run", action="store_true")
    ap.add_argument("--seed", type=int, default=3)
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="dttd-compare-"))
    trees = {}
    for name, rev in (("old", args.old), ("new", args.new)):
        trees[name] = work / name
        subprocess.run(["git", "worktree", "add", "-q", "--detach", str(trees[name]), rev],
                       cwd=ROOT, check=True)  # fmt: skip
    same = True
    try:
        if args.configs:
            a, b = composed(trees["old"]), composed(trees["new"])
            differ = [k for k in a if a[k] != b.get(k)]
            print(f"composed data and model configs: {len(a)} compared, {len(differ)} differ")
            for k in differ:
                old, new = a[k], b.get(k) or {}
                keys = sorted(x for x in set(old) | set(new) if old.get(x) != new.get(x))
                print(f"  {k}: {[(x, old.get(x), new.get(x)) for x in keys]}")
            same &= not differ
        if args.run:
            data = work / "data"
            a = tiny_run(trees["old"], work / "run-old", data, args.seed)
            b = tiny_run(trees["new"], work / "run-new", data, args.seed)
            print(f"{'figure':<20} {args.old:>16} {args.new:>16}")
            for key in FIGURES:
                print(f"{key:<20} {a.get(key)!s:>16} {b.get(key)!s:>16}")
            same &= all(a.get(k) == b.get(k) for k in FIGURES)
    finally:
        for tree in trees.values():
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT)
    print("same results" if same else "RESULTS DIFFER")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
