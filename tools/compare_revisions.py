"""Does a refactor change results? Compare two git revisions on composed configs and a seeded run.

For each revision (a temporary ``git worktree``; its own ``src/`` is put first on ``PYTHONPATH``,
so the installed package of the checkout does not leak in):

1. ``--configs``: the ``data`` node of ``train`` composed for every experiment preset x data
   choice (with ``data.root`` set, so the real sources compose without their environment), and
   the resolved ``model`` node for every preset x DTTDNet variant setting (m2p1, m8p4, m8p4+GFF,
   m2p1 with cdl=none), compared key by key;
2. ``--run``: ``src/train.py experiment=tiny logger=none seed=S`` (plus ``--set`` overrides,
   e.g. ``trainer.max_epochs=60`` for a few hundred steps) on one shared generated data
   directory, one thread and torch's native kernels (bit-for-bit deterministic on CPU), and
   the two runs' whole ``test/metrics.json`` blocks compared to the last digit (pooled, per
   object, per family);
3. ``--inference`` (with ``--run``): each revision's own run checkpoint exported to ONNX
   (``python -m dttd.export``) and run by ``PosePredictor`` from the checkpoint (torch) and
   from the ONNX file over the run's test frames: every pose of the two revisions compared,
   bit for bit.

    .venv/bin/python tools/compare_revisions.py 8becf18 HEAD --configs --run --inference \
        --set trainer.max_epochs=60 [--removed point_moments ...]

``--removed`` / ``--added``: config keys the new revision dropped (a lever that left the code,
off in the old one) or added (off by default) on purpose: listed, not counted as a difference.
A figure of ``test/metrics.json`` that only the new revision computes is listed as new.
``--renamed OLD=NEW``: a figure the new revision calls ``NEW`` and the old one ``OLD`` (a
rename): the old run's values are compared under the new name.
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

#: Run in each revision: its predictor over a DTTD-Mobile-layout split, from the checkpoint
#: (torch) and from the ONNX file; prints {route: {frame: [pose entries]}} as JSON.
_PREDICT = """
import json, sys
from pathlib import Path
from dttd import PosePredictor
try:
    from dttd.inference.frames import predict_frames
except ImportError:  # before the inference package held it
    from dttd.lit.predict import predict_frames
ckpt, onnx, root, split, out = sys.argv[1:6]
routes = {"torch": PosePredictor.from_checkpoint(ckpt), "onnx": PosePredictor.from_onnx(onnx)}
result = {}
for name, predictor in routes.items():
    done = predict_frames(predictor, frames_dir=root, frames_list=Path(root) / "config" / split,
                          output_dir=Path(out) / name, overlays=False)
    result[name] = done["results"]
print(json.dumps(result))
"""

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
    # One thread: multi-threaded kernels reduce in varying order, so seeded runs of the same
    # code would differ in the last digits.
    return {**os.environ, "PYTHONPATH": str(tree / "src"), "OMP_NUM_THREADS": "1",
            "WANDB_MODE": "offline"}  # fmt: skip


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


def tiny_run(tree: Path, out: Path, data_dir: Path, seed: int, extra: list[str]) -> dict:
    """The tree's ``src/train.py`` at the tiny preset; its ``test/metrics.json`` without the
    ``run`` block (paths, the revision's own config keys)."""
    args = [sys.executable, "src/train.py", "experiment=tiny", "logger=none", f"seed={seed}",
            f"paths.data_dir={data_dir}", f"hydra.run.dir={out}", *extra]  # fmt: skip
    subprocess.run(args, cwd=tree, env=_env(tree), check=True, capture_output=True)
    metrics = json.loads((out / "test" / "metrics.json").read_text())
    metrics.pop("run", None)
    return metrics


def inference(tree: Path, run: Path, data_dir: Path) -> dict:
    """The tree's predictor poses (torch and ONNX) on its own run's test frames."""
    ckpt = run / "checkpoints" / "best.ckpt"
    onnx = run / "export" / "best.onnx"
    subprocess.run([sys.executable, "-m", "dttd.export", f"ckpt_path={ckpt}", "format=onnx",
                    f"output={onnx}"], cwd=tree, env=_env(tree), check=True,
                   capture_output=True)  # fmt: skip
    # Every generated dataset the run used (the main split's and the extra sets'), the same
    # data for both revisions.
    roots = sorted(
        p for p in data_dir.glob("synthetic-*") if (p / "config" / "test_data_list.txt").is_file()
    )
    result: dict = {"torch": {}, "onnx": {}}
    for root in roots:
        proc = subprocess.run([sys.executable, "-c", _PREDICT, str(ckpt), str(onnx), str(root),
                               "test_data_list.txt", str(run / "predict" / root.name)], cwd=tree,
                              env=_env(tree), check=True, capture_output=True, text=True)  # fmt: skip
        poses = json.loads(proc.stdout.strip().splitlines()[-1])
        for route in result:
            result[route][root.name] = poses[route]
    return result


def _flatten(value: object, prefix: str = "") -> dict[str, object]:
    if isinstance(value, dict):
        out: dict[str, object] = {}
        for k, v in value.items():
            out.update(_flatten(v, f"{prefix}.{k}" if prefix else str(k)))
        return out
    if isinstance(value, list):
        out = {}
        for i, v in enumerate(value):
            out.update(_flatten(v, f"{prefix}[{i}]"))
        return out
    return {prefix: value}


def _renamed(flat: dict[str, object], renamed: dict[str, str]) -> dict[str, object]:
    """``flat`` (``_flatten``'s keys) with every key segment named in ``renamed`` replaced."""
    return {".".join(renamed.get(part, part) for part in key.split(".")): v
            for key, v in flat.items()}  # fmt: skip


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("old")
    ap.add_argument("new")
    ap.add_argument("--configs", action="store_true")
    ap.add_argument("--run", action="store_true")
    ap.add_argument("--inference", action="store_true")
    ap.add_argument("--seed", type=int, default=3)
    ap.add_argument("--set", nargs="*", default=[], help="Hydra overrides of the run")
    ap.add_argument("--removed", nargs="*", default=[],
                    help="config keys the new revision removed on purpose: listed, not a difference")  # fmt: skip
    ap.add_argument("--added", nargs="*", default=[],
                    help="config keys the new revision added (off): listed, not a difference")  # fmt: skip
    ap.add_argument("--renamed", nargs="*", default=[], metavar="OLD=NEW",
                    help="figures the new revision renamed: compared under the new name")  # fmt: skip
    args = ap.parse_args()
    try:
        renamed = dict(pair.split("=", 1) for pair in args.renamed)
    except ValueError:
        ap.error(f"--renamed takes OLD=NEW pairs, got {args.renamed}")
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
            differ, dropped = [], set()
            for k in a:
                old, new = a[k], b.get(k) or {}
                keys = sorted(x for x in set(old) | set(new) if old.get(x) != new.get(x))
                # a key dropped (or added) on purpose is absent from exactly the side it left
                on_purpose = {x for x in keys if (x in args.removed and x not in new)
                              or (x in args.added and x not in old)}  # fmt: skip
                dropped |= on_purpose
                real = [(x, old.get(x), new.get(x)) for x in keys if x not in on_purpose]
                if real:
                    differ.append(k)
                    print(f"  {k}: {real}")
            print(f"composed data and model configs: {len(a)} compared, {len(differ)} differ"
                  + (f" (removed or added on purpose: {sorted(dropped)})" if dropped else ""))  # fmt: skip
            same &= not differ
        if args.run:
            data = work / "data"
            a = tiny_run(trees["old"], work / "run-old", data, args.seed, args.set)
            b = tiny_run(trees["new"], work / "run-new", data, args.seed, args.set)
            print(f"{'figure (pooled)':<20} {args.old:>18} {args.new:>18}")
            for key in FIGURES:
                print(f"{key:<20} {a['all'].get(key)!s:>18} {b['all'].get(key)!s:>18}")
            fa, fb = _renamed(_flatten(a), renamed), _flatten(b)
            # a figure only the new revision computes (a new metric) is listed, not a change
            new_figures = sorted({k.rsplit(".", 1)[-1] for k in set(fb) - set(fa)})
            differ = sorted(k for k in set(fa) if fa.get(k) != fb.get(k))
            print(f"test/metrics.json: {len(fa)} values compared, {len(differ)} differ"
                  + (f" (first: {differ[:5]})" if differ else "")
                  + (f"; new figures: {new_figures}" if new_figures else ""))  # fmt: skip
            same &= not differ
        if args.run and args.inference:
            pa = inference(trees["old"], work / "run-old", data)
            pb = inference(trees["new"], work / "run-new", data)
            for route in ("torch", "onnx"):
                fa, fb = _flatten(pa[route]), _flatten(pb[route])
                differ = sorted(k for k in set(fa) | set(fb) if fa.get(k) != fb.get(k))
                print(
                    f"predictor poses ({route}): {len(fa)} values compared, "
                    f"{len(differ)} differ" + (f" (first: {differ[:3]})" if differ else "")
                )
                same &= not differ
    finally:
        for tree in trees.values():
            subprocess.run(["git", "worktree", "remove", "--force", str(tree)], cwd=ROOT)
    print("same results" if same else "RESULTS DIFFER")
    return 0 if same else 1


if __name__ == "__main__":
    raise SystemExit(main())
