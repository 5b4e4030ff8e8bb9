"""Score a BOP 2019 results file against a BOP-format dataset, independently of the platform.

What the platform reports as AR MSSD and AR MSPD (``<run>/test/metrics.json``), recomputed from
its ``test/bop/*.csv`` and the dataset's own files with nothing of ``dttd``: the file read as
bop_toolkit reads it, MSSD and MSPD written from their definitions (bop_toolkit
``pose_error.mssd`` / ``mspd``, symmetries expanded as ``misc.get_symmetry_transformations``
with ``max_sym_disc_step`` 0.01), and estimates matched to the ground truth greedily by score at
every threshold (``pose_matching.match_poses``; thresholds 0.05..0.5 of the diameter for MSSD,
5..50 px at a 640-pixel-wide image for MSPD). VSD needs depth renders and is not recomputed.

The dataset: ``DATASET/models_eval/`` (else ``models/``) with ``models_info.json`` and
``obj_OBJID.ply`` (millimetres), and ``DATASET/SPLIT/SCENEID/`` with ``scene_gt.json`` and
``scene_camera.json``. Targets: ``DATASET/test_targets_bop19.json`` (``--targets``) where given,
else every annotated instance of every image of the split. Estimates for objects that an image
does not annotate are ignored, as BOP ignores them; a scene, image or object id the dataset
does not have is an error.

    .venv/bin/python tools/score_bop_csv.py run/test/bop/dttdnet-m2p1_synthetic-test.csv \
        --dataset path/to/DATASET [--split test] [--image-width 640] [--json]
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

HEADER = "scene_id,im_id,obj_id,score,R,t,time"
MSSD_THRESHOLDS = [0.05 * k for k in range(1, 11)]  # fractions of the diameter
MSPD_THRESHOLDS = [5.0 * k for k in range(1, 11)]  # pixels at a 640-pixel-wide image
MAX_SYM_DISC_STEP = 0.01


class ScoringError(ValueError):
    """A results file or dataset this tool cannot score; the message names what and where."""


@dataclass(frozen=True)
class Estimate:
    line: int
    scene_id: int
    im_id: int
    obj_id: int
    score: float
    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,) mm
    time: float


@dataclass(frozen=True)
class Gt:
    obj_id: int
    R: np.ndarray  # (3, 3)
    t: np.ndarray  # (3,) mm


def read_results(path: Path) -> list[Estimate]:
    """A BOP 2019 results file (bop_toolkit ``inout.load_bop_results``): the header line (if
    present) skipped, then 7 comma-separated fields per line, ``R`` 9 and ``t`` 3 numbers."""
    out = []
    with open(path, encoding="utf-8") as f:
        for n, line in enumerate(f, start=1):
            if n == 1 and HEADER in line:
                continue
            if not line.strip():
                continue
            fields = line.rstrip("\n").split(",")
            if len(fields) != 7:
                raise ScoringError(f"{path}:{n}: {len(fields)} comma-separated fields, not 7")
            try:
                R = np.array([float(x) for x in fields[4].split()])
                t = np.array([float(x) for x in fields[5].split()])
                est = Estimate(n, int(fields[0]), int(fields[1]), int(fields[2]),
                               float(fields[3]), R.reshape(3, 3), t.reshape(3), float(fields[6]))  # fmt: skip
            except ValueError as err:
                raise ScoringError(f"{path}:{n}: {err} (R needs 9 numbers, t 3)") from None
            out.append(est)
    return out


def _rotation(axis: np.ndarray, angle: float) -> np.ndarray:
    a = axis / np.linalg.norm(axis)
    K = np.array([[0, -a[2], a[1]], [a[2], 0, -a[0]], [-a[1], a[0], 0]])
    return np.eye(3) + math.sin(angle) * K + (1 - math.cos(angle)) * K @ K


def symmetries(info: dict) -> list[tuple[np.ndarray, np.ndarray]]:
    """``[(R (3, 3), t (3,) mm), ...]`` of a ``models_info.json`` entry, identity first."""
    disc = [(np.eye(3), np.zeros(3))]
    for T in info.get("symmetries_discrete", []):
        T = np.asarray(T, dtype=np.float64).reshape(4, 4)
        disc.append((T[:3, :3], T[:3, 3]))
    cont = []
    for sym in info.get("symmetries_continuous", []):
        axis, offset = np.asarray(sym["axis"], float), np.asarray(sym["offset"], float)
        steps = int(np.ceil(np.pi / MAX_SYM_DISC_STEP))
        for i in range(steps):
            R = _rotation(axis, i * 2.0 * np.pi / steps)
            cont.append((R, -R @ offset + offset))
    if not cont:
        return disc
    return [(Rc @ Rd, Rc @ td + tc) for Rd, td in disc for Rc, tc in cont]


Symmetries = Sequence[tuple[np.ndarray, np.ndarray]]


def mssd(est: Estimate, gt: Gt, pts: np.ndarray, syms: Symmetries) -> float:
    """Max over model points of the distance under the two poses, min over symmetries (mm)."""
    p_e = pts @ est.R.T + est.t
    return min(
        float(np.linalg.norm(p_e - (pts @ (gt.R @ R).T + (gt.R @ t + gt.t)), axis=1).max())
        for R, t in syms
    )


def mspd(est: Estimate, gt: Gt, K: np.ndarray, pts: np.ndarray, syms: Symmetries) -> float:
    """As :func:`mssd` with the points' projections (pixels)."""

    def project(R: np.ndarray, t: np.ndarray) -> np.ndarray:
        x = (pts @ R.T + t) @ K.T
        return x[:, :2] / x[:, 2:]

    p_e = project(est.R, est.t)
    return min(
        float(np.linalg.norm(p_e - project(gt.R @ R, gt.R @ t + gt.t), axis=1).max())
        for R, t in syms
    )


def _load_json(path: Path) -> dict | list:
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise ScoringError(f"{path} is missing") from None


def _models_dir(dataset: Path) -> Path:
    for name in ("models_eval", "models"):
        if (dataset / name / "models_info.json").is_file():
            return dataset / name
    raise ScoringError(f"{dataset}: no models_eval/ or models/ with a models_info.json")


def _points(models: Path, obj_id: int) -> np.ndarray:
    import trimesh

    path = models / f"obj_{obj_id:06d}.ply"
    if not path.is_file():
        raise ScoringError(f"{path} is missing (object {obj_id} of models_info.json)")
    model = trimesh.load(path, process=False)
    vertices = getattr(model, "vertices", None)
    if vertices is None or len(vertices) == 0:
        raise ScoringError(f"{path} has no vertices")
    return np.asarray(vertices, dtype=np.float64)


def _image_width(scene_dir: Path) -> float | None:
    import cv2

    for sub in ("rgb", "gray", "depth"):
        for image in sorted((scene_dir / sub).glob("*.*"))[:1]:
            img = cv2.imread(str(image), cv2.IMREAD_UNCHANGED)
            if img is not None:
                return float(img.shape[1])
    return None


def average_recall(
    estimates: Sequence[Estimate],
    gts: dict[tuple[int, int], list[Gt]],
    targets: dict[tuple[int, int], dict[int, int]],
    error: Callable[[Estimate, Gt], float],
    thresholds: Sequence[float],
) -> float:
    """Mean over ``thresholds`` of the share of targets matched by an estimate with
    ``error < threshold`` (``threshold`` in the error's units; greedy by decreasing score, the
    ``inst_count`` best estimates per image and object, each matched at most once). x100."""
    by_image_obj: dict[tuple[int, int, int], list[Estimate]] = defaultdict(list)
    for e in estimates:
        by_image_obj[(e.scene_id, e.im_id, e.obj_id)].append(e)
    total = sum(sum(per.values()) for per in targets.values())
    if total == 0:
        raise ScoringError("the dataset has no targets")
    cache: dict[tuple[int, int], float] = {}
    recalls = []
    for th in thresholds:
        matched = 0
        for (scene_id, im_id), per_obj in targets.items():
            image_gts = gts[(scene_id, im_id)]
            for obj_id, count in per_obj.items():
                ests = sorted(by_image_obj.get((scene_id, im_id, obj_id), []),
                              key=lambda e: e.score, reverse=True)[:count]  # fmt: skip
                # As bop_toolkit's pose matching: an estimate may match any annotated instance
                # of its object in the image (every GT is valid in BOP 2019); the inst_count
                # best-scored estimates are the ones considered.
                candidates = [k for k, g in enumerate(image_gts) if g.obj_id == obj_id]
                taken: set[int] = set()
                for e in ests:
                    best, best_err = -1, th
                    for k in candidates:
                        if k in taken:
                            continue
                        key = (e.line, k)
                        if key not in cache:
                            cache[key] = error(e, image_gts[k])
                        if cache[key] < best_err:
                            best, best_err = k, cache[key]
                    if best >= 0:
                        taken.add(best)
                matched += len(taken)
        recalls.append(matched / total)
    return 100.0 * sum(recalls) / len(recalls)


def score(
    results: Path,
    dataset: Path,
    split: str = "test",
    image_width: float | None = None,
    targets_file: Path | None = None,
) -> dict[str, float | int | None]:
    """``{"ar_mssd", "ar_mspd" (None without an image width), "estimates", "targets",
    "ignored", "time_per_image"}`` of ``results`` on ``dataset``'s ``split``."""
    models = _models_dir(dataset)
    info = {int(k): v for k, v in dict(_load_json(models / "models_info.json")).items()}
    split_dir = dataset / split
    if not split_dir.is_dir():
        raise ScoringError(f"{split_dir} is not a split directory of {dataset}")
    gts: dict[tuple[int, int], list[Gt]] = {}
    cams: dict[tuple[int, int], np.ndarray] = {}
    widths: dict[int, float | None] = {}
    for scene_dir in sorted(p for p in split_dir.iterdir() if p.is_dir() and p.name.isdigit()):
        scene_id = int(scene_dir.name)
        scene_gt = dict(_load_json(scene_dir / "scene_gt.json"))
        scene_cam = dict(_load_json(scene_dir / "scene_camera.json"))
        widths[scene_id] = image_width or _image_width(scene_dir)
        for im, image_gt in scene_gt.items():
            gts[(scene_id, int(im))] = [
                Gt(int(a["obj_id"]), np.asarray(a["cam_R_m2c"], float).reshape(3, 3),
                   np.asarray(a["cam_t_m2c"], float).reshape(3)) for a in image_gt
            ]  # fmt: skip
            if im in scene_cam:
                cams[(scene_id, int(im))] = np.asarray(scene_cam[im]["cam_K"], float).reshape(3, 3)
    targets: dict[tuple[int, int], dict[int, int]] = defaultdict(dict)
    if targets_file is not None:
        for t in list(_load_json(targets_file)):
            key = (int(t["scene_id"]), int(t["im_id"]))
            if key not in gts:
                raise ScoringError(f"{targets_file}: target image {key} is not annotated")
            targets[key][int(t["obj_id"])] = int(t["inst_count"])
    else:
        for key, image_gts in gts.items():
            for g in image_gts:
                targets[key][g.obj_id] = targets[key].get(g.obj_id, 0) + 1
    estimates = read_results(results)
    kept, ignored = [], 0
    for e in estimates:
        if (e.scene_id, e.im_id) not in gts:
            raise ScoringError(f"{results}:{e.line}: scene {e.scene_id} image {e.im_id} is not "
                               f"in {split_dir} (no such scene_gt.json entry)")  # fmt: skip
        if e.obj_id not in info:
            raise ScoringError(f"{results}:{e.line}: object {e.obj_id} is not in "
                               f"{models / 'models_info.json'}")  # fmt: skip
        if e.obj_id in targets.get((e.scene_id, e.im_id), {}):
            kept.append(e)
        else:
            ignored += 1
    pts = {k: _points(models, k) for k in sorted({e.obj_id for e in kept})}
    syms = {k: symmetries(info[k]) for k in pts}

    def mssd_norm(e: Estimate, g: Gt) -> float:
        return mssd(e, g, pts[e.obj_id], syms[e.obj_id]) / float(info[e.obj_id]["diameter"])

    out: dict[str, float | int | None] = {
        "ar_mssd": average_recall(kept, gts, targets, mssd_norm, MSSD_THRESHOLDS),
        "ar_mspd": None,
    }
    if all(widths.get(s) for s, _ in targets) and all(k in cams for k in targets):

        def mspd_norm(e: Estimate, g: Gt) -> float:
            K = cams[(e.scene_id, e.im_id)]
            width = widths[e.scene_id]
            assert width is not None
            return mspd(e, g, K, pts[e.obj_id], syms[e.obj_id]) * 640.0 / width

        out["ar_mspd"] = average_recall(kept, gts, targets, mspd_norm, MSPD_THRESHOLDS)
    times: dict[tuple[int, int], float] = {}
    for e in estimates:
        key = (e.scene_id, e.im_id)
        if key in times and abs(times[key] - e.time) > 0.001:
            raise ScoringError(f"{results}:{e.line}: image {key} has two times")
        times.setdefault(key, e.time)
    valid = all(t >= 0 for t in times.values()) and times
    out["time_per_image"] = float(np.mean(list(times.values()))) if valid else None
    out["estimates"], out["ignored"] = len(kept), ignored
    out["targets"] = sum(sum(per.values()) for per in targets.values())
    return out


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        description="AR MSSD and AR MSPD of a BOP 2019 results file on a BOP-format dataset, "
        "computed without the platform's code."
    )
    parser.add_argument("results", type=Path, help="the results file (METHOD_DATASET-SPLIT.csv)")
    parser.add_argument("--dataset", type=Path, required=True,
                        help="the dataset folder (models_eval/ or models/, the split folders)")  # fmt: skip
    parser.add_argument("--split", default="test", help="split folder (default: test)")
    parser.add_argument("--image-width", type=float, default=None,
                        help="image width in pixels for MSPD (default: read from the images)")  # fmt: skip
    parser.add_argument("--targets", type=Path, default=None,
                        help="a test_targets_bop19.json (default: every annotated instance)")  # fmt: skip
    parser.add_argument("--json", action="store_true", help="print the scores as JSON")
    args = parser.parse_args(argv)
    try:
        scores = score(args.results, args.dataset, args.split, args.image_width, args.targets)
    except ScoringError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(scores, indent=1))
    else:
        for key, value in scores.items():
            print(f"{key:15s} {value}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
