"""YCB-Video reader: ``YCBVideoDataset`` over object instances (docs/REFERENCE.md section 2).

Layout (``root`` is the dataset root)::

    root/data/NNNN/NNNNNN-color.png   RGB
    root/data/NNNN/NNNNNN-depth.png   uint16, metres = value / factor_depth
    root/data/NNNN/NNNNNN-label.png   uint8, 1-based class index, 0 = background
    root/data/NNNN/NNNNNN-meta.mat    poses 3x4xK, cls_indexes Kx1 (1-based), factor_depth,
                                      intrinsic_matrix 3x3, ...
    root/data_syn/NNNNNN-*            synthetic frames (same files)
    root/models/<name>/points.xyz     metres, object frame (~2,600 points)
    root/models/models_info.json      optional, BOP form (diameters, symmetries), keyed by the
                                      1-based class index
    root/image_sets/classes.txt       one class name per line (1-based)
    root/image_sets/keyframe.txt      test keyframes, e.g. "0048/000001"
    root/results_PoseCNN_RSS2018/NNNNNN.mat   PoseCNN segmentation, by keyframe order

Split lines may carry the ``data/`` prefix (DenseFusion-style lists, which also list
``data_syn/`` frames) or not (the release's image sets); frame ids are normalised to the
prefixed form, e.g. ``"data/0048/000001"``.

Every frame is validated when the index is built (see :mod:`dttd.data.checks`): a bad file
raises :class:`~dttd.data.checks.DatasetError` naming it. Units: metres = depth value /
``factor_depth`` (10000 in the release); a depth image whose values are all below 10 or whose
median under an object is more than 10x off the pose's ``z`` (3x for every object of a frame
at once: a ``factor_depth`` of 1000) is refused.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path
from typing import Any

import numpy as np
import scipy.io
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
from dttd.data.transforms import CropData, crop_box, label_ids, mask_bbox

__all__ = [
    "MODELS_INFO",
    "YCB_CAMERAS",
    "YCB_SYMMETRIC",
    "YCBVideoDataset",
    "camera_for_frame",
    "normalize_frame",
    "read_classes",
]

log = logging.getLogger(__name__)

#: The objects' BOP-style info (diameters, symmetries), relative to the root; optional.
MODELS_INFO = "models/models_info.json"
YCB_SYMMETRIC = (
    "024_bowl",
    "036_wood_block",
    "051_large_clamp",
    "052_extra_large_clamp",
    "061_foam_brick",
)
# The two cameras of the release (docs/REFERENCE.md): videos < 60 and data_syn, videos >= 60.
YCB_CAMERAS = {
    1: np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1]]),
    2: np.array([[1077.836, 0, 323.7872], [0, 1078.189, 279.6921], [0, 0, 1]]),
}
POSECNN_DIR = "results_PoseCNN_RSS2018"


def read_classes(path: str | os.PathLike) -> dict[int, str]:
    """0-based class index -> name from ``classes.txt`` (trailing newline optional)."""
    path = Path(path)
    try:
        names = [ln.strip() for ln in path.read_text(encoding="utf-8").splitlines() if ln.strip()]
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: cannot read the classes list ({e})") from None
    if not names:
        raise DatasetError(f"{path}: classes list is empty")
    bad = [n for n in names if "/" in n or "\\" in n or "\x00" in n]
    if bad:
        raise DatasetError(f"{path}: class names must not contain path separators: {bad[:3]}")
    return dict(enumerate(names))


def _array(meta: dict, key: str, path: Path) -> np.ndarray:
    """``meta[key]`` as a float64 array, or a :class:`DatasetError` naming ``path``."""
    try:
        return np.asarray(meta[key], dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{path}: '{key}' is not numeric ({type(e).__name__}: {e})") from None


def normalize_frame(line: str) -> str:
    """``"0048/000001"`` or ``"data/0048/000001"`` -> ``"data/0048/000001"``; ``data_syn/`` kept."""
    line = line.strip().strip("/")
    if line.startswith(("data/", "data_syn/")):
        return line
    return f"data/{line}"


def camera_for_frame(frame: str) -> int:
    """1 for videos < 60 and ``data_syn`` frames, 2 for videos >= 60 (normalised frame id)."""
    parts = frame.split("/")
    if parts[0] == "data_syn":
        return 1
    try:
        return 1 if int(parts[1]) < 60 else 2
    except (IndexError, ValueError):
        raise DatasetError(
            f"frame id {frame!r} is not 'data/NNNN/NNNNNN' or 'data_syn/NNNNNN'"
        ) from None


def _loadmat(path: Path, what: str) -> dict:
    if not path.is_file():
        raise DatasetError(f"{path}: {what} is missing")
    try:
        return scipy.io.loadmat(path)
    except Exception as e:  # scipy raises several types for a damaged file
        raise DatasetError(
            f"{path}: unreadable or truncated {what} ({type(e).__name__}: {e})"
        ) from None


class YCBVideoDataset(InstanceDataset):
    """Object instances of a YCB-Video split, as samples.

    Args:
        root: dataset root (``data/``, ``data_syn/``, ``models/``, ``image_sets/`` below it).
        split_file: frame list, absolute or relative to ``root`` (e.g.
            ``"image_sets/keyframe.txt"``), lines with or without the ``data/`` prefix.
        objects_file: ``classes.txt``; default: next to the split file, else
            ``root/image_sets/classes.txt``.
        mask_source: ``"gt"`` (the label images) or ``"posecnn"`` (segmentation results in
            ``posecnn_dir``, ``NNNNNN.mat`` = line NNNNNN of the split file, so the split must
            be the keyframe list in its release order). With PoseCNN masks every ground-truth
            object of the meta file is an instance; one without a segmentation (or without any
            valid depth under it) is kept as a ``valid=False`` sample, never dropped.
        posecnn_dir: default ``root/results_PoseCNN_RSS2018``.
        intrinsics_tolerance: relative deviation of the meta ``intrinsic_matrix`` from the
            documented camera of the video above which a warning is logged.
        The default ``symmetric_classes`` are the classes with appearance symmetries in ``models/models_info.json`` where the
            release has one (ids it leaves out keep :data:`YCB_SYMMETRIC`), else
            :data:`YCB_SYMMETRIC`. ``object_info`` (diameters, symmetries) reads that file, or
            estimates the shape symmetries from the points and gives :data:`YCB_SYMMETRIC` them
            as appearance ones (:mod:`dttd.data.object_info`).

        options, keyword arguments: the options every format shares
            (:class:`~dttd.data.instances.DatasetOptions`).

    ``depth_add`` is NaN (YCB-Video has no reference depth).
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split_file: str | os.PathLike,
        *,
        objects_file: str | os.PathLike | None = None,
        options: DatasetOptions | None = None,
        mask_source: str = "gt",
        posecnn_dir: str | os.PathLike | None = None,
        intrinsics_tolerance: float = 0.02,
        **option_overrides: Any,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: YCB-Video root is not a directory")
        if mask_source not in ("gt", "posecnn"):
            raise ValueError(f"mask_source must be 'gt' or 'posecnn', got {mask_source!r}")
        self._set_options(DatasetOptions.of(options, **option_overrides))
        self.mask_source = mask_source
        self.intrinsics_tolerance = float(intrinsics_tolerance)
        self.intrinsics_mismatch = 0
        split_path, lines = resolve_split(self.root, split_file)
        self.frames = [normalize_frame(ln) for ln in lines]
        self.posecnn_dir = None
        if mask_source == "posecnn":
            d = Path(posecnn_dir) if posecnn_dir is not None else self.root / POSECNN_DIR
            self.posecnn_dir = d if d.is_absolute() else self.root / d
            if not self.posecnn_dir.is_dir():
                raise DatasetError(f"{self.posecnn_dir}: PoseCNN results directory is missing")
        self.objects_file = find_objects_file(
            self.root, split_path, "classes.txt", "image_sets/classes.txt", objects_file
        )
        self.class_names = read_classes(self.objects_file)
        self.num_classes = len(self.class_names)
        self.eval_model_points = {
            c: torch.from_numpy(load_points_xyz(p))
            for c, name in self.class_names.items()
            if (p := self.root / "models" / name / "points.xyz").is_file()
        }
        listed = resolve_symmetric(None, YCB_SYMMETRIC, self.class_names)
        self.object_info_source = (self.root / MODELS_INFO, listed)
        default = listed_symmetric(self.root / MODELS_INFO, self.class_names, listed)
        self.symmetric_classes = resolve_symmetric(
            self.options.symmetric_classes,
            [self.class_names[c] for c in default],
            self.class_names,
        )
        self._build(split_path, (self.objects_file,))
        if self.intrinsics_mismatch:
            log.warning(
                "%s: %d frames have meta intrinsics that differ from the documented camera "
                "by more than %.0f%%; the meta values are used",
                split_path,
                self.intrinsics_mismatch,
                100 * self.intrinsics_tolerance,
            )

    def _index_key_parts(self) -> dict:
        return {
            "min_valid_pixels": self.min_valid_pixels,
            "mask_source": self.mask_source,
            "posecnn_dir": str(self.posecnn_dir),
        }

    def _paths(self, frame: str) -> dict[str, Path]:
        base = self.root / frame
        return {k: Path(f"{base}-{k}.{ext}") for k, ext in
                (("color", "png"), ("depth", "png"), ("label", "png"), ("meta", "mat"))}  # fmt: skip

    def _intrinsics(self, meta: dict, frame: str, path: Path) -> np.ndarray:
        documented = YCB_CAMERAS[camera_for_frame(frame)]
        if "intrinsic_matrix" not in meta:
            return documented
        K = _array(meta, "intrinsic_matrix", path)
        if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
            raise DatasetError(f"{path}: 'intrinsic_matrix' is not a valid 3x3 camera matrix")
        dev = np.abs(K[:2, :3] - documented[:2, :3]).max() / documented[0, 0]
        if dev > self.intrinsics_tolerance:
            self.intrinsics_mismatch += 1
        return K

    def _index_frame(self, position: int, frame: str) -> tuple[list[InstanceRecord], dict]:
        paths = self._paths(frame)
        if not paths["meta"].is_file():
            raise DatasetError(
                f"{self.split_file}: line {position + 1} names frame {frame!r} but "
                f"{paths['meta']} is missing"
            )
        meta = _loadmat(paths["meta"], "meta file")
        for key in ("poses", "cls_indexes", "factor_depth"):
            if key not in meta:
                raise DatasetError(f"{paths['meta']}: meta has no '{key}'")
        cls_f = _array(meta, "cls_indexes", paths["meta"]).ravel()
        if cls_f.size == 0 or not np.all(np.isfinite(cls_f)) or np.any(cls_f != np.round(cls_f)):
            raise DatasetError(
                f"{paths['meta']}: 'cls_indexes' must be non-empty integer class ids, got "
                f"{cls_f.tolist()}"
            )
        cls = cls_f.astype(np.int64)
        poses = _array(meta, "poses", paths["meta"])
        if poses.ndim == 2:
            poses = poses[:, :, None]
        if poses.shape[:2] != (3, 4) or poses.shape[2] != cls.size:
            raise DatasetError(
                f"{paths['meta']}: 'poses' has shape {poses.shape}, expected 3x4x{cls.size} "
                "(one pose per cls_indexes entry)"
            )
        factor_a = _array(meta, "factor_depth", paths["meta"]).ravel()
        factor = float(factor_a[0]) if factor_a.size == 1 else float("nan")
        if not (np.isfinite(factor) and factor > 0):
            raise DatasetError(
                f"{paths['meta']}: factor_depth must be one finite number > 0, got "
                f"{factor_a.tolist()}"
            )
        K = self._intrinsics(meta, frame, paths["meta"])
        label = read_image(paths["label"], channels=1)
        if label.dtype not in (np.uint8, np.uint16):
            raise DatasetError(f"{paths['label']}: expected uint8 class ids, got {label.dtype}")
        color_hwc = image_header(paths["color"])
        if color_hwc[:2] != label.shape or color_hwc[2] not in (3, 4):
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
        depth_m = depth.astype(np.float32) / factor
        in_label = set(label_ids(label))
        unknown = sorted(in_label - {int(c) for c in cls})
        if unknown:
            raise DatasetError(f"{paths['meta']}: no pose for labelled object(s) {unknown}")
        seg = None
        if self.mask_source == "posecnn":
            assert self.posecnn_dir is not None  # set by __init__ for mask_source="posecnn"
            seg_path = self.posecnn_dir / f"{position:06d}.mat"
            seg = _loadmat(seg_path, "PoseCNN result")
            if "labels" not in seg or "rois" not in seg:
                raise DatasetError(f"{seg_path}: PoseCNN result needs 'labels' and 'rois'")
            seg_labels = _array(seg, "labels", seg_path)
            if seg_labels.shape != label.shape:
                raise DatasetError(f"{seg_path}: labels {seg_labels.shape} != image {label.shape}")
            rois = _array(seg, "rois", seg_path)
            if rois.size and (rois.ndim != 2 or rois.shape[1] < 6):
                raise DatasetError(
                    f"{seg_path}: 'rois' has shape {rois.shape}, expected K x (>= 6) "
                    "(batch, class, x1, y1, x2, y2, ...)"
                )
            if rois.size and not np.all(np.isfinite(rois[:, 1])):
                raise DatasetError(f"{seg_path}: 'rois' has non-finite class ids")
            detected = {int(c) for c in rois[:, 1]} if rois.size else set()
        records: list[InstanceRecord] = []
        skipped: dict[str, int] = {}
        ratios: list[tuple[float, float] | None] = []
        H, W = label.shape
        for k, c in enumerate(int(c) for c in cls):
            if c - 1 not in self.class_names:
                raise DatasetError(f"{paths['meta']}: class {c} is not in {self.objects_file}")
            R, t = poses[:, :3, k], poses[:, 3, k]
            check_pose(R, t, f"{paths['meta']} (class {c})")
            if t[2] <= 0:
                raise DatasetError(
                    f"{paths['meta']} (class {c}): object behind the camera (pose z = {t[2]:.4g} m)"
                )
            gt_mask = label == c
            if gt_mask.any():
                where = f"{paths['depth']} (class {c})"
                ratios.append(
                    check_depth_units(depth_m, gt_mask, float(t[2]), where, pose_file=paths["meta"])
                )
            common = {"frame": frame, "obj_id": c - 1, "R": R.tolist(), "t": t.tolist(),
                      "K": K.tolist(), "extra": {"label_id": c, "factor_depth": factor}}  # fmt: skip
            if seg is None:
                if c not in in_label:
                    skipped["not_visible"] = skipped.get("not_visible", 0) + 1
                    continue
                n_valid = int(np.count_nonzero(gt_mask & (depth > 0)))
                if n_valid < max(1, self.min_valid_pixels):
                    skipped["too_few_valid_pixels"] = skipped.get("too_few_valid_pixels", 0) + 1
                    continue
                box = crop_box(mask_bbox(gt_mask), H, W)
                records.append(InstanceRecord(box=box, n_valid=n_valid, **common))
                continue
            mask = seg_labels == c
            n_valid = int(np.count_nonzero(mask & (depth > 0))) if c in detected else 0
            if n_valid == 0:  # lost detection: a failure, kept in the test set
                records.append(InstanceRecord(box=(0, 0, 0, 0), n_valid=0, valid=False, **common))
                continue
            box = crop_box(mask_bbox(mask), H, W)
            records.append(
                InstanceRecord(box=box, n_valid=n_valid, mask_source=str(seg_path), **common)
            )
        check_frame_depth_units(ratios, f"{paths['depth']} (poses in {paths['meta'].name})")
        # after the per-object checks (they say more), for frames where none applied
        check_raw_depth_units(depth, paths["depth"], f"1/{factor:g} m")
        return records, skipped

    def _frame_files(self, frame: str) -> list[Path]:
        return list(self._paths(frame).values())

    def _read_crop(self, rec: InstanceRecord) -> CropData:
        paths = self._paths(rec.frame)
        rgb = read_image(paths["color"], dtype=np.uint8, channels=3)
        depth = read_image(paths["depth"], dtype=np.uint16, channels=1)
        if rec.mask_source:
            mask_full = np.asarray(_loadmat(Path(rec.mask_source), "PoseCNN result")["labels"])
        else:
            mask_full = read_image(paths["label"], channels=1)
        if rgb.shape[:2] != depth.shape or mask_full.shape != depth.shape:
            raise DatasetError(
                f"{paths['color']}: colour {rgb.shape[:2]}, depth {depth.shape} and mask "
                f"{mask_full.shape} sizes differ"
            )
        assert rec.extra is not None  # _index_frame gives every record its extra
        factor = rec.extra["factor_depth"]
        r0, r1, c0, c1 = rec.box
        return CropData(
            rgb=np.ascontiguousarray(rgb[r0:r1, c0:c1]),
            depth_m=depth[r0:r1, c0:c1].astype(np.float32) / factor,
            mask=mask_full[r0:r1, c0:c1] == rec.extra["label_id"],
            box=rec.box,
        )
