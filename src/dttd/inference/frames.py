"""Pose prediction on unlabeled frames in the DTTD-Mobile layout (no ``object_poses``), with
:class:`~dttd.inference.PosePredictor` (the test split's own preprocessing).

Input: ``<frames_dir>/data/<frame>_{color.jpg,depth.png,label.png,meta.json}`` with ``meta``
holding ``intrinsic`` and ``objects`` (ids on disk), ``<frames_dir>/objects/<name>/points.xyz``
and ``<frames_dir>/config/objectids.csv``. Output, under ``output_dir``: ``poses.json`` (per
frame and object: ``R`` 3x3, ``t`` metres, the 4x4 ``pose`` object -> camera, ``confidence``) and,
with ``overlays``, ``overlays/<frame>.png``: the model points projected with the predicted poses
and each object's axes (x red, y green, z blue) drawn over the RGB.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from tqdm.auto import tqdm

from dttd.data.checks import DatasetError, load_points_xyz, read_image
from dttd.data.dttd_mobile import MM, frame_paths, read_meta, read_objectids
from dttd.inference.predictor import PosePredictor, PredictorError
from dttd.utils.io import atomic_write_text

__all__ = ["draw_overlay", "find_frames", "predict_frames"]

_COLOURS = [(230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48),
            (145, 30, 180), (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 190)]  # fmt: skip


def find_frames(frames_dir: Path, frames_list: str | os.PathLike | None = None) -> list[str]:
    """Frame ids (``scene/data/00001``) from a list file, or every ``*_meta.json`` found."""
    if frames_list is not None:
        path = Path(frames_list)
        path = path if path.is_absolute() else frames_dir / path
        lines = path.read_text().splitlines()
        return [ln.strip() for ln in lines if ln.strip()]
    metas = sorted((frames_dir / "data").rglob("*_meta.json"))
    return [str(p.relative_to(frames_dir / "data"))[: -len("_meta.json")] for p in metas]


def _project(points: np.ndarray, K: np.ndarray) -> np.ndarray:
    z = np.clip(points[:, 2:3], 1e-6, None)
    return (points[:, :2] / z) * np.array([K[0, 0], K[1, 1]]) + np.array([K[0, 2], K[1, 2]])


def draw_overlay(
    rgb: np.ndarray,
    K: np.ndarray,
    predictions: list[dict[str, Any]],
    model_points: Mapping[int, np.ndarray],
) -> np.ndarray:
    """RGB ``(H, W, 3)`` uint8 with each prediction's model points and axes drawn on it."""
    canvas = cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
    scale = max(1, round(max(rgb.shape[:2]) / 640))
    for i, pred in enumerate(predictions):
        R, t = np.asarray(pred["R"]), np.asarray(pred["t"])
        pts = model_points[pred["id"]]
        colour = _COLOURS[i % len(_COLOURS)][::-1]
        for u, v in _project(pts @ R.T + t, K).round().astype(int):
            if 0 <= v < canvas.shape[0] and 0 <= u < canvas.shape[1]:
                cv2.circle(canvas, (int(u), int(v)), scale, colour, -1)
        length = float(np.linalg.norm(pts.max(0) - pts.min(0))) / 2
        axes = np.vstack([np.zeros(3), np.eye(3) * length]) @ R.T + t
        (o, x, y, z) = _project(axes, K).round().astype(int)
        for end, axis_colour in ((x, (0, 0, 255)), (y, (0, 255, 0)), (z, (255, 0, 0))):
            cv2.line(canvas, tuple(map(int, o)), tuple(map(int, end)), axis_colour, 2 * scale)
        cv2.putText(canvas, pred["name"], tuple(map(int, o)), cv2.FONT_HERSHEY_SIMPLEX,
                    0.4 * scale, colour, scale)  # fmt: skip
    return cv2.cvtColor(canvas, cv2.COLOR_BGR2RGB)


def predict_frames(
    predictor: PosePredictor,
    *,
    frames_dir: str | os.PathLike,
    frames_list: str | os.PathLike | None,
    output_dir: str | os.PathLike,
    overlays: bool = True,
) -> dict[str, Any]:
    """Predict every listed object of every frame with ``predictor``; write ``poses.json``
    (+ overlays). Objects whose mask holds too few pixels with depth are listed with
    ``"skipped"`` and the reason."""
    root = Path(frames_dir)
    out = Path(output_dir)
    if not (root / "data").is_dir():
        raise DatasetError(f"{root}: not a DTTD-Mobile layout (no data/ directory)")
    frames = find_frames(root, frames_list)
    if not frames:
        raise DatasetError(f"{root}: no frames (*_meta.json) found")
    names = read_objectids(root / "config" / "objectids.csv")
    full_points: dict[int, np.ndarray] = {}
    results: dict[str, Any] = {}
    if overlays:
        (out / "overlays").mkdir(parents=True, exist_ok=True)
    for frame in tqdm(frames, desc="frames", unit="frame", disable=len(frames) < 20):
        paths = frame_paths(root, frame)
        meta = read_meta(paths["meta"], require_poses=False)
        K = meta["K"]
        rgb = read_image(paths["color"], channels=3)
        depth = read_image(paths["depth"], dtype=np.uint16, channels=1)
        label = read_image(paths["label"])
        masks = {int(obj): label == int(obj) for obj in meta["objects"]}
        try:
            poses = predictor(rgb, depth, masks, K, depth_scale=MM)
        except PredictorError as err:
            raise DatasetError(f"{paths['meta']}: {err}") from None
        entries = []
        for obj, pred in poses.items():
            entry = pred.to_dict()
            entry["name"] = names.get(obj, pred.name)  # the frames' own names
            entries.append(entry)
        results[frame] = entries
        if overlays:
            drawn = [e for e in entries if "R" in e]
            for e in drawn:
                if e["id"] not in full_points:
                    full_points[e["id"]] = load_points_xyz(
                        root / "objects" / e["name"] / "points.xyz"
                    )
            image = draw_overlay(rgb, K, drawn, full_points)
            target = out / "overlays" / f"{frame.replace('/', '__')}.png"
            cv2.imwrite(str(target), cv2.cvtColor(image, cv2.COLOR_RGB2BGR))
    out.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out / "poses.json", json.dumps(results, indent=2) + "\n")
    return {"frames": len(frames), "poses": str(out / "poses.json"), "results": results}
