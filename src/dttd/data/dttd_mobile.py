"""DTTD-Mobile on-disk layout (the official release's): writer here, the Dataset below it.

Layout (``root`` is the dataset root)::

    root/data/<scene>/data/<00000>_color.jpg   RGB, any size (1920x1440 in the release)
    root/data/<scene>/data/<00000>_depth.png   uint16, millimetres, same size as colour
    root/data/<scene>/data/<00000>_label.png   uint16, pixel = object id, 0 = background
    root/data/<scene>/data/<00000>_meta.json   {"objects": [ids], "object_poses": {"id": 4x4},
                                                "intrinsic": 3x3, "distortion": [...]}
    root/objects/<name>/points.xyz             "x y z" per line, metres, object frame
    root/objects/models_info.json              optional, BOP form: diameters, symmetries
                                               (keyed by the ids of objectids.csv)
    root/config/train_data_list.txt            one frame per line, e.g. "scene38/data/00001"
    root/config/test_data_list.txt
    root/config/objectids.csv                  header "id,name"

Extras this project writes beside a frame (the release has none; readers ignore unknown files):
``_depth_clean.png`` (uint16 mm, the noise-free reference depth) and ``_confidence.png``
(uint8, 0..2 like ARKit's confidence levels).

Frames are written atomically: every file goes to a temporary name first and the meta file is
renamed into place last, so a frame whose ``_meta.json`` exists is complete.

The reader validates every frame when it builds its index (see :mod:`dttd.data.checks` for
the full list): a bad file raises :class:`~dttd.data.checks.DatasetError` naming it. Units:
depth PNGs hold millimetres; a depth image whose values are all below 10 (metres stored as
integers) or whose median under an object is more than 10x off the pose's ``z`` (3x for every
object of a frame at once: tenths of a millimetre, centimetres) is refused.
"""

from __future__ import annotations

import csv
import json
import os
from collections.abc import Iterable, Mapping
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from dttd.data.checks import (
    DatasetError,
    check_depth_units,
    check_frame_depth_units,
    check_pose,
    check_raw_depth_units,
    find_objects_file,
    image_header,
    load_points_xyz,
    read_image,
    resolve_split,
)
from dttd.data.instances import (
    DatasetOptions,
    InstanceDataset,
    InstanceRecord,
    resolve_symmetric,
)
from dttd.data.object_info import listed_symmetric
from dttd.data.transforms import CropData, crop_box, depth_add, label_ids, mask_bbox
from dttd.symmetry import ObjectInfo, write_models_info
from dttd.utils.io import atomic_path, temporary_path

__all__ = [
    "MODELS_INFO",
    "DTTDMobileDataset",
    "frame_is_complete",
    "frame_paths",
    "read_objectids",
    "write_frame",
    "write_models_info_file",
    "write_object_points",
    "write_objectids",
    "write_split",
]

#: Where the layout keeps the objects' BOP-style info (diameters, symmetries), relative to the root.
MODELS_INFO = "objects/models_info.json"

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
    tmp = temporary_path(path)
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
    tmp_meta = temporary_path(paths["meta"])
    tmp_meta.write_text(json.dumps(meta, indent=1))
    for tmp, final in pending:
        os.replace(tmp, final)
    os.replace(tmp_meta, paths["meta"])  # last: marks the frame complete


def write_object_points(root: str | os.PathLike, name: str, points: np.ndarray) -> Path:
    """Write ``root/objects/<name>/points.xyz`` from ``(M, 3)`` object-frame points (metres)."""
    path = Path(root) / "objects" / name / "points.xyz"
    with atomic_path(path) as tmp:
        np.savetxt(tmp, np.asarray(points, dtype=np.float64), fmt="%.6f")
    return path


def write_models_info_file(
    root: str | os.PathLike, infos: Mapping[int, ObjectInfo], points: Mapping[int, np.ndarray]
) -> Path:
    """Write ``root/objects/models_info.json`` (BOP form) for the objects ``infos`` (keyed by
    their ids in ``objectids.csv``), with bounding boxes from their CAD ``points`` (metres)."""
    path = Path(root) / MODELS_INFO
    path.parent.mkdir(parents=True, exist_ok=True)
    return write_models_info(path, infos, points)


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


# --------------------------------------------------------------------------------------------
# Reader

MM = 1000.0  # depth PNGs store millimetres


def read_objectids(path: str | os.PathLike) -> dict[int, str]:
    """Id on disk (1-based) -> name from an ``objectids.csv`` with header ``id,name``."""
    path = Path(path)
    out: dict[int, str] = {}
    try:
        with open(path, newline="", encoding="utf-8") as f:
            rows = list(csv.DictReader(f))
        for line, r in enumerate(rows, start=2):
            i, name = int(r["id"]), r["name"].strip()
            if not name or "/" in name or "\\" in name:
                raise ValueError(f"line {line}: bad object name {r['name']!r}")
            if i in out:
                raise ValueError(f"line {line}: id {i} listed twice")
            out[i] = name
    except (OSError, KeyError, ValueError, TypeError, AttributeError, csv.Error) as e:
        raise DatasetError(f"{path}: not an 'id,name' objects list ({e!r})") from None
    if not out or min(out) < 1:
        raise DatasetError(f"{path}: objects list is empty or has ids < 1")
    return out


def read_meta(path: Path, require_poses: bool = True) -> dict:
    """A frame's meta JSON, checked (``objects`` integer ids, ``intrinsic`` a valid camera
    matrix, also as ``meta["K"]``; ``object_poses`` a mapping unless ``require_poses=False``,
    for frames without ground truth); a :class:`DatasetError` names the file and the problem."""
    try:
        meta = json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DatasetError(f"{path}: meta file is missing (frame not in the dataset?)") from None
    except (OSError, ValueError) as e:  # UnicodeDecodeError is a ValueError
        raise DatasetError(f"{path}: unreadable or truncated meta JSON ({e})") from None
    if not isinstance(meta, dict):
        raise DatasetError(f"{path}: meta JSON is a {type(meta).__name__}, expected an object")
    for key in (
        ("objects", "object_poses", "intrinsic") if require_poses else ("objects", "intrinsic")
    ):
        if key not in meta:
            raise DatasetError(f"{path}: meta has no '{key}'")
    objects = meta["objects"]
    if not isinstance(objects, list) or not all(_is_int_id(i) for i in objects):
        raise DatasetError(f"{path}: 'objects' must be a list of integer ids, got {objects!r:.200}")
    meta["objects"] = [int(i) for i in objects]
    if require_poses and not isinstance(meta["object_poses"], dict):
        raise DatasetError(f"{path}: 'object_poses' must map ids to 4x4 poses")
    K = _matrix(meta["intrinsic"], path, "'intrinsic'")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise DatasetError(f"{path}: 'intrinsic' is not a valid 3x3 camera matrix: {K.tolist()}")
    meta["K"] = K
    return meta


def _is_int_id(value) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, int):
        return True
    if isinstance(value, float) and value.is_integer():
        return True
    return isinstance(value, str) and value.strip().isdigit()


def _matrix(value, path: Path, what: str) -> np.ndarray:
    """A float64 array from a JSON value, or a :class:`DatasetError` naming ``path``."""
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{path}: {what} is not a numeric matrix ({e})") from None


def _pose(meta: dict, obj: int, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """``R, t`` of object ``obj`` from the meta, validated (4x4, rigid, in front of the camera)."""
    T = _matrix(meta["object_poses"][str(obj)], path, f"pose of object {obj}")
    if T.shape != (4, 4):
        raise DatasetError(f"{path}: pose of object {obj} is not 4x4 (shape {T.shape})")
    where = f"{path} (object {obj})"
    check_pose(T[:3, :3], T[:3, 3], where)
    if not np.allclose(T[3], [0, 0, 0, 1], atol=1e-6):
        raise DatasetError(f"{where}: last row of the 4x4 pose is {T[3].tolist()}, not 0 0 0 1")
    if T[2, 3] <= 0:
        raise DatasetError(f"{where}: object behind the camera (pose z = {T[2, 3]:.4g} m)")
    return T[:3, :3], T[:3, 3]


class DTTDMobileDataset(InstanceDataset):
    """Object instances of a DTTD-Mobile split (real or synthetic frames), as samples.

    Args:
        root: dataset root (``data/``, ``objects/``, ``config/`` below it).
        split_file: frame list, absolute or relative to ``root``
            (e.g. ``"config/train_data_list.txt"``).
        objects_file: ``objectids.csv``; default: next to the split file, else
            ``root/config/objectids.csv``.
        options: the options every format shares (:class:`~dttd.data.instances.DatasetOptions`);
            keyword arguments (``num_points=...``) replace single fields. The default
            ``symmetric_classes`` are the classes with appearance symmetries in
            ``objects/models_info.json`` (none for the DTTD-Mobile release, which has no such
            file).

    Instances are the objects listed in a frame's meta ``objects`` that appear in its label.
    ``depth_add`` is measured against ``_depth_clean.png`` where present (synthetic frames),
    NaN otherwise. The meta ``distortion`` is ignored (the release's images are used as is).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split_file: str | os.PathLike,
        *,
        objects_file: str | os.PathLike | None = None,
        options: DatasetOptions | None = None,
        **option_overrides: Any,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: DTTD-Mobile root is not a directory")
        self._set_options(DatasetOptions.of(options, **option_overrides))
        split_path, self.frames = resolve_split(self.root, split_file)
        self.objects_file = find_objects_file(
            self.root, split_path, "objectids.csv", "config/objectids.csv", objects_file
        )
        ids = read_objectids(self.objects_file)
        self.class_names = {i - 1: name for i, name in sorted(ids.items())}
        self.num_classes = max(ids)
        self.eval_model_points = {
            c: torch.from_numpy(load_points_xyz(p))
            for c, name in self.class_names.items()
            if (p := self.root / "objects" / name / "points.xyz").is_file()
        }
        self.object_info_source = (self.root / MODELS_INFO, [])
        default = listed_symmetric(self.root / MODELS_INFO, self.class_names)
        self.symmetric_classes = resolve_symmetric(
            self.options.symmetric_classes,
            [self.class_names[c] for c in default],
            self.class_names,
        )
        self._build(split_path, (self.objects_file,))

    def _index_frame(self, position: int, frame: str) -> tuple[list[InstanceRecord], dict]:
        paths = frame_paths(self.root, frame)
        if not paths["meta"].is_file():
            raise DatasetError(
                f"{self.split_file}: line {position + 1} names frame {frame!r} but "
                f"{paths['meta']} is missing"
            )
        meta = read_meta(paths["meta"])
        label = read_image(paths["label"], channels=1)
        if label.dtype not in (np.uint8, np.uint16):
            raise DatasetError(f"{paths['label']}: expected uint16 object ids, got {label.dtype}")
        color_hwc = image_header(paths["color"])
        if color_hwc[:2] != label.shape or color_hwc[2] != 3:
            raise DatasetError(
                f"{paths['color']}: colour image is {color_hwc[0]}x{color_hwc[1]} with "
                f"{color_hwc[2]} channel(s), expected {label.shape[0]}x{label.shape[1]} RGB "
                "like the label"
            )
        depth = read_image(paths["depth"], dtype=np.uint16, channels=1)
        if depth.shape != label.shape:
            raise DatasetError(
                f"{paths['depth']}: size {depth.shape} differs from the label's {label.shape} "
                f"({paths['label'].name})"
            )
        depth_m = depth.astype(np.float32) / MM
        clean_m = None
        if paths["depth_clean"].is_file():
            clean_m = read_image(paths["depth_clean"], dtype=np.uint16, channels=1)
            if clean_m.shape != label.shape:
                raise DatasetError(
                    f"{paths['depth_clean']}: size {clean_m.shape} differs from the label's "
                    f"{label.shape}"
                )
            clean_m = clean_m.astype(np.float32) / MM
        poses = meta["object_poses"]
        listed = {int(i) for i in meta["objects"]}
        records: list[InstanceRecord] = []
        skipped: dict[str, int] = {}
        ratios: list[tuple[float, float] | None] = []
        H, W = label.shape
        for obj in label_ids(label):
            if obj - 1 not in self.class_names:
                raise DatasetError(
                    f"{paths['label']}: object id {obj} is not in {self.objects_file}"
                )
            if str(obj) not in poses:
                raise DatasetError(f"{paths['meta']}: no pose for labelled object {obj}")
            if obj not in listed:
                skipped["not_in_meta_objects"] = skipped.get("not_in_meta_objects", 0) + 1
                continue
            R, t = _pose(meta, obj, paths["meta"])
            tight = mask_bbox(label == obj)
            box = crop_box(tight, H, W)
            # every later test on the tight box only: the release's frames are 1920x1440
            win = np.s_[tight[0] : tight[1], tight[2] : tight[3]]
            mask, d_m = label[win] == obj, depth_m[win]
            n_valid = int(np.count_nonzero(mask & (d_m > 0)))
            if n_valid < max(1, self.min_valid_pixels):
                skipped["too_few_valid_pixels"] = skipped.get("too_few_valid_pixels", 0) + 1
                continue
            where = f"{paths['depth']} (object {obj})"
            ratios.append(check_depth_units(d_m, mask, float(t[2]), where, pose_file=paths["meta"]))
            da = float("nan") if clean_m is None else depth_add(d_m, clean_m[win], mask)
            records.append(
                InstanceRecord(
                    frame=frame,
                    obj_id=obj - 1,
                    R=R.tolist(),
                    t=t.tolist(),
                    K=meta["K"].tolist(),
                    box=box,
                    n_valid=n_valid,
                    depth_add=da,
                    extra={"label_id": obj},
                )
            )
        check_frame_depth_units(ratios, f"{paths['depth']} (poses in {paths['meta'].name})")
        # after the per-object checks (they say more), for frames where none applied
        check_raw_depth_units(depth, paths["depth"], "millimetres")
        return records, skipped

    def _frame_files(self, frame: str) -> list[Path]:
        paths = frame_paths(self.root, frame)
        return [paths[k] for k in ("meta", "label", "depth", "color", "depth_clean")]

    def _frame_location(self, frame: str) -> Path:
        return self.root / "data" / frame

    def _read_crop(self, rec: InstanceRecord) -> CropData:
        paths = frame_paths(self.root, rec.frame)
        rgb = read_image(paths["color"], dtype=np.uint8, channels=3)
        label = read_image(paths["label"], channels=1)
        depth = read_image(paths["depth"], dtype=np.uint16, channels=1)
        if rgb.shape[:2] != label.shape or depth.shape != label.shape:
            raise DatasetError(
                f"{paths['color']}: colour {rgb.shape[:2]}, depth {depth.shape} and label "
                f"{label.shape} sizes differ"
            )
        assert rec.extra is not None  # _index_frame gives every record its extra
        r0, r1, c0, c1 = rec.box
        return CropData(
            rgb=np.ascontiguousarray(rgb[r0:r1, c0:c1]),
            depth_m=depth[r0:r1, c0:c1].astype(np.float32) / MM,
            mask=label[r0:r1, c0:c1] == rec.extra["label_id"],
            box=rec.box,
        )
