"""DTTD-Mobile on-disk layout (the official release's): writer here, the Dataset below it.

Layout (``root`` is the dataset root)::

    root/data/<scene>/data/<00000>_color.jpg   RGB, any size (1920x1440 in the release)
    root/data/<scene>/data/<00000>_depth.png   uint16, millimetres, same size as colour
    root/data/<scene>/data/<00000>_label.png   uint16, pixel = object id, 0 = background
    root/data/<scene>/data/<00000>_meta.json   {"objects": [ids], "object_poses": {"id": 4x4},
                                                "intrinsic": 3x3, "distortion": [...]}
    root/objects/<name>/points.xyz             "x y z" per line, metres, object frame
    root/config/train_data_list.txt            one frame per line, e.g. "scene38/data/00001"
    root/config/test_data_list.txt
    root/config/objectids.csv                  header "id,name"

Extras this project writes beside a frame (the release has none; readers ignore unknown files):
``_depth_clean.png`` (uint16 mm, the noise-free reference depth) and ``_confidence.png``
(uint8, 0..2 like ARKit's confidence levels).

Frames are written atomically: every file goes to a temporary name first and the meta file is
renamed into place last, so a frame whose ``_meta.json`` exists is complete.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path

import cv2
import numpy as np

__all__ = [
    "frame_is_complete",
    "frame_paths",
    "write_frame",
    "write_object_points",
    "write_objectids",
    "write_split",
]

FRAME_SUFFIXES = {
    "color": "_color.jpg",
    "depth": "_depth.png",
    "label": "_label.png",
    "meta": "_meta.json",
    "depth_clean": "_depth_clean.png",
    "confidence": "_confidence.png",
}


def frame_paths(root: str | os.PathLike, frame: str) -> dict[str, Path]:
    """Paths of every file of ``frame`` (e.g. ``"scene38/data/00001"``) under ``root/data``."""
    base = Path(root) / "data" / frame
    return {key: base.with_name(base.name + suffix) for key, suffix in FRAME_SUFFIXES.items()}


def frame_is_complete(root: str | os.PathLike, frame: str) -> bool:
    """True when the frame's meta file exists (it is written last, see module docstring)."""
    return frame_paths(root, frame)["meta"].is_file()


def _atomic_image(path: Path, image: np.ndarray, params: list[int] | None = None) -> Path:
    tmp = path.with_name(path.name + ".tmp" + path.suffix)
    if not cv2.imwrite(str(tmp), image, params or []):
        raise OSError(f"could not write image {tmp}")
    return tmp


def write_frame(
    root: str | os.PathLike,
    frame: str,
    *,
    rgb: np.ndarray,
    depth_m: np.ndarray,
    label: np.ndarray,
    poses: Mapping[int, np.ndarray],
    intrinsic: np.ndarray,
    depth_clean_m: np.ndarray | None = None,
    confidence: np.ndarray | None = None,
    distortion: Iterable[float] = (),
    jpeg_quality: int = 95,
    extra_meta: Mapping | None = None,
) -> None:
    """Write one frame in the DTTD-Mobile layout.

    Args:
        rgb: ``(H, W, 3)`` uint8, RGB order.
        depth_m: ``(H, W)`` float depth in metres; 0 or non-finite = no measurement.
        label: ``(H, W)`` integer object ids, 0 = background.
        poses: object id -> ``(4, 4)`` object-to-camera pose (metres), one per visible object.
        intrinsic: ``(3, 3)`` camera matrix.
        depth_clean_m: optional noise-free depth (metres), stored as ``_depth_clean.png``.
        confidence: optional ``(H, W)`` uint8 confidence map (0 low .. 2 high).
    """
    paths = frame_paths(root, frame)
    paths["meta"].parent.mkdir(parents=True, exist_ok=True)
    H, W = label.shape
    if rgb.shape != (H, W, 3) or depth_m.shape != (H, W):
        raise ValueError(
            f"{frame}: rgb {rgb.shape}, depth {depth_m.shape} and label {label.shape} sizes differ"
        )

    def to_mm(d: np.ndarray) -> np.ndarray:
        d = np.where(np.isfinite(d) & (d > 0), d, 0.0)
        return np.clip(np.round(d * 1000.0), 0, 65535).astype(np.uint16)

    pending = [
        (
            _atomic_image(
                paths["color"],
                cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR),
                [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality],
            ),
            paths["color"],
        ),
        (_atomic_image(paths["depth"], to_mm(depth_m)), paths["depth"]),
        (_atomic_image(paths["label"], label.astype(np.uint16)), paths["label"]),
    ]
    if depth_clean_m is not None:
        pending.append(
            (_atomic_image(paths["depth_clean"], to_mm(depth_clean_m)), paths["depth_clean"])
        )
    if confidence is not None:
        pending.append(
            (_atomic_image(paths["confidence"], confidence.astype(np.uint8)), paths["confidence"])
        )
    meta = {
        "objects": sorted(int(k) for k in poses),
        "object_poses": {
            str(int(k)): np.asarray(v, dtype=float).tolist() for k, v in sorted(poses.items())
        },
        "intrinsic": np.asarray(intrinsic, dtype=float).tolist(),
        "distortion": [float(x) for x in distortion],
    }
    if extra_meta:
        meta.update(extra_meta)
    tmp_meta = paths["meta"].with_name(paths["meta"].name + ".tmp")
    tmp_meta.write_text(json.dumps(meta, indent=1))
    for tmp, final in pending:
        os.replace(tmp, final)
    os.replace(tmp_meta, paths["meta"])  # last: marks the frame complete


def write_object_points(root: str | os.PathLike, name: str, points: np.ndarray) -> Path:
    """Write ``root/objects/<name>/points.xyz`` from ``(M, 3)`` object-frame points (metres)."""
    path = Path(root) / "objects" / name / "points.xyz"
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    np.savetxt(tmp, np.asarray(points, dtype=np.float64), fmt="%.6f")
    os.replace(tmp, path)
    return path


def write_objectids(root: str | os.PathLike, objects: Mapping[int, str]) -> Path:
    """Write ``root/config/objectids.csv`` (header ``id,name``) from id -> name."""
    path = Path(root) / "config" / "objectids.csv"
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["id", "name"])
        for i, name in sorted(objects.items()):
            w.writerow([int(i), name])
    return path


def write_split(root: str | os.PathLike, split: str, frames: Iterable[str]) -> Path:
    """Write ``root/config/<split>_data_list.txt``, one frame id per line."""
    path = Path(root) / "config" / f"{split}_data_list.txt"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text("".join(f"{f}\n" for f in frames))
    return path
