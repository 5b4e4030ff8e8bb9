"""Per-instance processing shared by every dataset format (docs/REFERENCE.md section 1 step 1).

One object instance of one frame becomes one :class:`~dttd.data.sample.Sample`:

1. bounding box of the mask, enlarged with the official crop rule (:func:`crop_box`);
2. the colour crop resized to a fixed ``S x S`` (:func:`resize_crop`) so that batches stack;
3. ``N`` pixels sampled from ``mask & depth > 0`` (with replacement when fewer exist), back-
   projected at FULL resolution into camera-frame points (:func:`sample_points`);
4. ``choose`` = flat indices of those pixels in the RESIZED crop (:func:`choose_in_resized`);
5. ImageNet normalisation; optional colour jitter and a shared random translation (training).

Everything here is a pure function of arrays; the dataset classes do the file reading.

Input validation (what a bad file gives). Every check runs when the instance index is built,
before any training step, and raises :class:`DatasetError` whose message starts with the path
of the offending file (and names the object where there is one):

- missing, empty or truncated files (PNG without ``IEND``, JPEG without its end-of-image marker,
  JSON / MAT that do not parse, text that is not UTF-8);
- images of the wrong dtype, channel count or size (colour, depth and label must agree; the
  colour size is read from its header, so indexing does not decode it);
- meta files with missing keys or values of the wrong type or shape;
- poses that are not rigid: a non-finite entry, ``R`` not orthonormal or ``det(R) != 1``
  (tolerance 1e-3), a 4x4 whose last row is not ``0 0 0 1``, an object behind the camera;
- wrong units (plausibility checks that no real frame of either format can trip):
  a depth image whose largest raw value is below 10 (at most 10 mm in DTTD-Mobile, 1 mm in
  YCB-Video: depth stored in metres), a median depth under an object's mask more than 10x off
  the pose's ``z`` (millimetres vs metres, a translation in mm), in a frame of two or more
  objects every object's depth more than 3x off its ``z`` on the side LiDAR noise cannot move
  (a factor of 10: a wrong ``factor_depth``, centimetres; see
  :func:`check_frame_depth_units`), and model points with a coordinate beyond 5 m
  (``points.xyz`` in millimetres);
- a split line naming a frame that does not exist; an index with no usable instance at all.

What is skipped instead, counted in ``dataset.skipped`` (reason -> count) and logged as a
warning: instances with fewer than ``min_valid_pixels`` pixels of ``mask & depth > 0`` (an object
with no valid pixels), and (DTTD-Mobile) objects present in the label but not listed in the meta
``objects``. Depth pixels that are 0 or non-finite are "no measurement" everywhere: they are never
sampled (no NaN point can come out) and never enter depth-ADD. A cached index is keyed by the
modification times of the files it was built from, so an edited frame is re-indexed.
"""

from __future__ import annotations

import abc
import hashlib
import json
import logging
import os
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import asdict, dataclass
from pathlib import Path

import cv2
import numpy as np
import torch
from tqdm.auto import tqdm

from dttd.geometry import backproject_np, is_rotation_np
from dttd.utils.io import atomic_write_text

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "CropData",
    "DatasetError",
    "InstanceDataset",
    "InstanceRecord",
    "build_sample",
    "check_depth_units",
    "check_frame_depth_units",
    "check_pose",
    "check_raw_depth_units",
    "choose_in_resized",
    "color_jitter",
    "crop_box",
    "depth_add",
    "file_looks_complete",
    "find_objects_file",
    "image_header",
    "label_ids",
    "load_points_xyz",
    "mask_bbox",
    "normalize_rgb",
    "placeholder_sample",
    "read_image",
    "resize_crop",
    "resolve_split",
    "resolve_symmetric",
    "sample_points",
    "subset_model_points",
]

log = logging.getLogger(__name__)

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
CROP_STEP = 40  # the official loaders round each side of the box up to a multiple of 40 px
MAX_MODEL_EXTENT_M = 5.0  # a model point farther from the object origin means wrong units


class DatasetError(ValueError):
    """A dataset file is missing, unreadable or inconsistent; the message names the file."""


# --------------------------------------------------------------------------------------------
# File helpers


def read_image(path: Path, *, dtype: type | None = None, channels: int | None = None) -> np.ndarray:
    """Decode an image file exactly as stored (colour comes back RGB).

    Raises :class:`DatasetError` naming ``path`` when it is missing, truncated or unreadable, or
    when its dtype / channel count differ from the expected ones.
    """
    try:
        buf = np.fromfile(path, dtype=np.uint8)
    except FileNotFoundError:
        raise DatasetError(f"{path}: file is missing") from None
    except OSError as e:
        raise DatasetError(f"{path}: cannot read file ({e})") from None
    if buf.size == 0:
        raise DatasetError(f"{path}: file is empty")
    kind = _image_kind(buf[:8].tobytes())
    if kind is not None and not _has_end_marker(buf[-1024:].tobytes(), kind):
        # libpng decodes a PNG cut after its last IDAT chunk without complaint
        raise DatasetError(f"{path}: truncated image (no end-of-image marker, {buf.size} bytes)")
    # imdecode (unlike imread) returns None for a truncated JPEG instead of a half-grey image.
    img = cv2.imdecode(buf, cv2.IMREAD_UNCHANGED)
    if img is None:
        raise DatasetError(f"{path}: truncated or not a readable image ({buf.size} bytes)")
    if channels == 3:
        if img.ndim != 3 or img.shape[2] < 3:
            raise DatasetError(f"{path}: expected a colour image, got shape {img.shape}")
        img = cv2.cvtColor(img[..., :3], cv2.COLOR_BGR2RGB)
    elif channels == 1 and img.ndim != 2:
        raise DatasetError(f"{path}: expected a single-channel image, got shape {img.shape}")
    if dtype is not None and img.dtype != dtype:
        raise DatasetError(f"{path}: expected {np.dtype(dtype).name} pixels, got {img.dtype}")
    return img


_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
_JPEG_MAGIC = b"\xff\xd8"


def _image_kind(head: bytes) -> str | None:
    if head.startswith(_PNG_MAGIC):
        return "png"
    if head.startswith(_JPEG_MAGIC):
        return "jpeg"
    return None


def _has_end_marker(tail: bytes, kind: str) -> bool:
    return (b"IEND" in tail) if kind == "png" else (b"\xff\xd9" in tail)


_JPEG_SOF = {0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF}


def _jpeg_header(data: bytes, path: Path) -> tuple[int, int, int]:
    """(height, width, components) from the first frame header (SOF) of a JPEG's first bytes."""
    i, n = 2, len(data)
    while i + 4 <= n and data[i] == 0xFF:
        marker = data[i + 1]
        if marker == 0xFF:  # fill byte
            i += 1
            continue
        if marker == 0x01 or 0xD0 <= marker <= 0xD7:  # markers without a length
            i += 2
            continue
        length = int.from_bytes(data[i + 2 : i + 4], "big")
        if marker in _JPEG_SOF and i + 10 <= n:
            h = int.from_bytes(data[i + 5 : i + 7], "big")
            w = int.from_bytes(data[i + 7 : i + 9], "big")
            return h, w, data[i + 9]
        if marker == 0xDA or length < 2:  # start of scan before any frame header
            break
        i += 2 + length
    raise DatasetError(f"{path}: JPEG without a readable frame header (damaged file)")


def image_header(path: Path) -> tuple[int, int, int]:
    """``(height, width, channels)`` of a PNG or JPEG from its header, without decoding.

    Also checks that the file is complete (:func:`file_looks_complete`). Other formats are
    decoded (:func:`read_image`). Raises :class:`DatasetError` naming ``path``.
    """
    file_looks_complete(path)
    with open(path, "rb") as f:
        head = f.read(1 << 18)  # headers (EXIF thumbnails included) fit in the first 256 KiB
    kind = _image_kind(head[:8])
    if kind == "png":
        if len(head) < 26 or head[12:16] != b"IHDR":
            raise DatasetError(f"{path}: PNG without an IHDR header (damaged file)")
        w, h = int.from_bytes(head[16:20], "big"), int.from_bytes(head[20:24], "big")
        channels = {0: 1, 2: 3, 3: 3, 4: 2, 6: 4}.get(head[25], 0)
        return h, w, channels
    if kind == "jpeg":
        return _jpeg_header(head, path)
    img = read_image(path)
    return img.shape[0], img.shape[1], 1 if img.ndim == 2 else img.shape[2]


def check_raw_depth_units(depth: np.ndarray, path: Path, unit: str) -> None:
    """Depth stored in metres instead of the format's integer unit: every value is below 10
    (10 mm for DTTD-Mobile, 1 mm for YCB-Video: no real frame is like that). An all-zero depth
    passes (its instances are skipped for lack of valid pixels)."""
    top = int(depth.max()) if depth.size else 0
    if 0 < top < 10:
        raise DatasetError(
            f"{path}: depth units look wrong: the largest value is {top} ({unit}), "
            "as if the depth were stored in metres"
        )


def load_points_xyz(path: Path) -> np.ndarray:
    """``(M, 3)`` float32 points from an ASCII ``x y z`` file (trailing newline optional)."""
    if not path.is_file():
        raise DatasetError(f"{path}: model point file is missing")
    try:
        text = path.read_text()
        n_lines = sum(1 for ln in text.splitlines() if ln.strip())
        values = np.array(text.split(), dtype=np.float64)  # ~10x faster than np.loadtxt
        if values.size == 3 * n_lines:
            pts = values.reshape(n_lines, 3)
        else:  # extra columns (e.g. normals) or ragged lines: let loadtxt sort it out
            pts = np.loadtxt(path, dtype=np.float64, ndmin=2)
    except (ValueError, OSError) as e:
        raise DatasetError(f"{path}: not an 'x y z' point file ({e})") from None
    if pts.ndim != 2 or pts.shape[1] < 3 or pts.shape[0] == 0:
        raise DatasetError(f"{path}: expected (M, 3) points, got shape {pts.shape}")
    pts = pts[:, :3]
    if not np.all(np.isfinite(pts)):
        raise DatasetError(f"{path}: contains non-finite coordinates")
    extent = float(np.abs(pts).max())
    if extent > MAX_MODEL_EXTENT_M:
        raise DatasetError(
            f"{path}: model points reach {extent:.4g} from the origin; points must be in metres "
            f"in the object frame (objects are well under {MAX_MODEL_EXTENT_M:g} m): millimetres?"
        )
    return pts.astype(np.float32)


def subset_model_points(points: np.ndarray, m: int, seed: int) -> np.ndarray:
    """A fixed random subset of ``m`` rows of ``points (K, 3)`` (with replacement if ``K < m``).

    Seeded per class by the caller so that every epoch and worker sees the same subset.
    """
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(points), size=m, replace=len(points) < m)
    return points[np.sort(idx)]


def check_pose(R: np.ndarray, t: np.ndarray, where: str) -> None:
    """Raise :class:`DatasetError` unless ``R`` is a rotation and ``t`` finite (``where`` = file)."""
    R, t = np.asarray(R, dtype=np.float64), np.asarray(t, dtype=np.float64)
    if R.shape != (3, 3) or t.shape != (3,):
        raise DatasetError(f"{where}: pose has R {R.shape} and t {t.shape}, expected 3x3 and 3")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise DatasetError(f"{where}: pose has non-finite (NaN or inf) entries:\n{R}\nt = {t}")
    if not is_rotation_np(R, atol=1e-3):
        dev = float(np.abs(R @ R.T - np.eye(3)).max())
        raise DatasetError(
            f"{where}: pose is not a rotation (R R^T != I or det != 1; det = "
            f"{np.linalg.det(R):.4g}, max |R R^T - I| = {dev:.3g}):\n{R}"
        )


def check_depth_units(
    depth_m: np.ndarray,
    mask: np.ndarray,
    t_z: float,
    where: str,
    max_ratio: float = 10.0,
    pose_file: str | os.PathLike | None = None,
) -> tuple[float, float] | None:
    """Sanity-check that observed depth and the pose agree on the distance to the object.

    Depth stored in the wrong units is off by a factor of ~1000 (objects kilometres away or at
    a millimetre). The median observed depth under the mask must lie within ``max_ratio`` of the
    pose's ``z`` (a loose bound: LiDAR background bleeding over thin objects stays well inside
    it, up to ~5x on the strongest synthetic noise).

    Returns ``(p10 / z, p90 / z)``, the 10th and 90th percentiles of the valid depth under the
    mask over ``z`` (None without valid pixels), for :func:`check_frame_depth_units`.
    """
    if t_z <= 0:
        raise DatasetError(f"{where}: object behind the camera (pose z = {t_z:.4g} m)")
    d = depth_m[mask & (depth_m > 0)]
    if d.size == 0:
        return None
    near, median, far = (float(q) for q in np.quantile(d, [0.1, 0.5, 0.9]))
    ratio = median / t_z
    if not (1.0 / max_ratio <= ratio <= max_ratio):
        also = f" and the pose translation in {pose_file}" if pose_file else ""
        raise DatasetError(
            f"{where}: depth units look wrong: median depth under the mask is "
            f"{median:.4g} m but the pose puts the object at z = {t_z:.4g} m "
            f"(ratio {ratio:.3g}); check the depth scale (mm vs m, factor_depth){also}"
        )
    return near / t_z, far / t_z


def check_frame_depth_units(
    ratios: Sequence[tuple[float, float] | None], where: str, max_ratio: float = 3.0
) -> None:
    """The frame-level unit check that catches a factor of 10 (a wrong ``factor_depth``,
    centimetres): with two or more objects, the object whose depth agrees best with its pose
    must agree within ``max_ratio``. LiDAR errors are one-sided per pixel (background bleeding
    makes pixels farther, an occluder's edge nearer), so the nearest 10% of an object's pixels
    is compared for "too far" and the farthest 10% for "too near"; noise can push a thin object
    past the bound, but not every object of a frame (the best object of a frame stays below 1x
    even on the strongest synthetic noise), while a unit error moves them all.
    """
    r = [x for x in ratios if x is not None]
    if len(r) < 2:
        return
    nearest = min(x[0] for x in r)
    farthest = max(x[1] for x in r)
    if nearest > max_ratio or farthest < 1.0 / max_ratio:
        raise DatasetError(
            f"{where}: depth units look wrong: for every object of the frame the depth under its "
            f"mask is off its pose's z by the same factor (best agreement: nearest 10% at "
            f"{nearest:.3g}x z, farthest 10% at {farthest:.3g}x z); check the depth scale "
            "(factor_depth, mm vs cm)"
        )


# --------------------------------------------------------------------------------------------
# Crop geometry


def label_ids(label: np.ndarray) -> list[int]:
    """Sorted non-zero ids present in an integer ``(H, W)`` label image (bincount: several times
    faster than ``np.unique`` for uint8/uint16 labels)."""
    counts = np.bincount(label.ravel().astype(np.intp, copy=False))
    return [int(i) for i in np.flatnonzero(counts) if i != 0]


def mask_bbox(mask: np.ndarray) -> tuple[int, int, int, int]:
    """Tight box ``(rmin, rmax, cmin, cmax)`` of a non-empty ``(H, W)`` bool mask; max exclusive."""
    rows = np.flatnonzero(mask.any(axis=1))
    cols = np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        raise ValueError("mask_bbox: empty mask")
    return int(rows[0]), int(rows[-1]) + 1, int(cols[0]), int(cols[-1]) + 1


def _side(lo: int, hi: int, size: int, step: int) -> tuple[int, int]:
    """One side of :func:`crop_box`: round the extent up to ``step``, centre, keep in image."""
    extent = min(max(step, -(-(hi - lo) // step) * step), size)
    start = (lo + hi) // 2 - extent // 2
    start = min(max(start, 0), size - extent)  # shift (not shrink) back inside the image
    return start, start + extent


def crop_box(
    bbox: tuple[int, int, int, int], height: int, width: int, step: int = CROP_STEP
) -> tuple[int, int, int, int]:
    """The official crop rule: each side of ``bbox`` rounded up to a multiple of ``step`` px,
    centred on the box, shifted back inside the ``height x width`` image (as the official
    loaders do, so the crop keeps its size) and clipped only when larger than the image.

    Returns ``(rmin, rmax, cmin, cmax)``, max exclusive, always containing ``bbox``.
    """
    rmin, rmax, cmin, cmax = bbox
    r0, r1 = _side(rmin, rmax, height, step)
    c0, c1 = _side(cmin, cmax, width, step)
    return r0, r1, c0, c1


def resize_crop(rgb_crop: np.ndarray, size: int) -> np.ndarray:
    """``(h, w, 3)`` uint8 crop -> ``(size, size, 3)`` uint8 with bilinear interpolation."""
    return cv2.resize(rgb_crop, (size, size), interpolation=cv2.INTER_LINEAR)


def choose_in_resized(
    rows: np.ndarray, cols: np.ndarray, crop_hw: tuple[int, int], size: int
) -> np.ndarray:
    """Flat indices into the ``size x size`` resized crop of crop pixels ``(rows, cols)``.

    A crop pixel maps to the resized pixel whose footprint contains its centre
    (``floor((r + 0.5) * size / h)``), the same sampling grid ``cv2.resize`` uses.
    """
    h, w = crop_hw
    rr = np.minimum(((rows + 0.5) * (size / h)).astype(np.int64), size - 1)
    cc = np.minimum(((cols + 0.5) * (size / w)).astype(np.int64), size - 1)
    return rr * size + cc


# --------------------------------------------------------------------------------------------
# Point sampling


@dataclass
class CropData:
    """The decoded inputs of one instance, restricted to its crop box (what a cache keeps).

    ``rgb (h, w, 3) uint8``, ``depth_m (h, w) float32`` metres (0 = no measurement),
    ``mask (h, w) bool`` the instance mask, ``box = (rmin, rmax, cmin, cmax)`` in the full image.
    """

    rgb: np.ndarray
    depth_m: np.ndarray
    mask: np.ndarray
    box: tuple[int, int, int, int]

    @property
    def nbytes(self) -> int:
        return self.rgb.nbytes + self.depth_m.nbytes + self.mask.nbytes


def sample_points(
    crop: CropData, K: np.ndarray, num_points: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Sample ``num_points`` pixels of ``mask & depth > 0`` in the crop and back-project them.

    Without replacement when enough pixels exist, with replacement otherwise (the official
    loaders pad by wrapping; uniform resampling has the same expectation and no ordering bias).

    Returns:
        ``points (N, 3)`` float32 camera-frame metres (full-resolution back-projection with
        ``K``), and the sampled pixels' crop rows and columns ``(N,)`` int64.
    Raises:
        ValueError: when the crop has no valid pixel (callers skip such instances at index time).
    """
    d = crop.depth_m
    valid = np.flatnonzero((crop.mask & (d > 0) & (d < np.inf)).ravel())  # NaN, inf: missing
    if valid.size == 0:
        raise ValueError("sample_points: no pixel with mask & depth > 0")
    pick = rng.choice(valid, size=num_points, replace=valid.size < num_points)
    w = crop.mask.shape[1]
    rows, cols = pick // w, pick % w
    z = crop.depth_m.ravel()[pick].astype(np.float64)
    r0, _, c0, _ = crop.box
    pts = backproject_np(z, np.asarray(K, dtype=np.float64), rows + r0, cols + c0)
    return pts.astype(np.float32), rows.astype(np.int64), cols.astype(np.int64)


def depth_add(depth_m: np.ndarray, reference_m: np.ndarray, mask: np.ndarray) -> float:
    """Per-instance depth-ADD (docs/REFERENCE.md section 2): mean ``|measured - reference|`` in metres
    over mask pixels where both depths are > 0; NaN when there is no such pixel."""
    both = (
        mask & (depth_m > 0) & (reference_m > 0) & np.isfinite(depth_m) & np.isfinite(reference_m)
    )
    if not both.any():
        return float("nan")
    return float(np.abs(depth_m[both].astype(np.float64) - reference_m[both]).mean())


# --------------------------------------------------------------------------------------------
# Colour


def normalize_rgb(rgb: np.ndarray) -> np.ndarray:
    """``(S, S, 3)`` uint8 or 0-255 float -> ``(3, S, S)`` float32 ImageNet-normalised (0-1 scale)."""
    x = rgb.astype(np.float32) * (1.0 / 255.0)
    x = (x - IMAGENET_MEAN) / IMAGENET_STD
    return np.ascontiguousarray(x.transpose(2, 0, 1))


def _gray(x: np.ndarray) -> np.ndarray:
    """ITU-R 601 luma of an ``(H, W, 3)`` float RGB image, ``(H, W, 1)``."""
    return (x @ np.array([0.299, 0.587, 0.114], dtype=np.float32))[..., None]


def color_jitter(
    rgb: np.ndarray,
    rng: np.random.Generator,
    brightness: float = 0.2,
    contrast: float = 0.2,
    saturation: float = 0.2,
    hue: float = 0.05,
) -> np.ndarray:
    """Random colour jitter with torchvision's ``ColorJitter`` semantics, in numpy/cv2.

    Factors are drawn uniformly from ``[1 - b, 1 + b]`` (brightness, contrast, saturation) and
    the hue shift from ``[-hue, hue]`` (fraction of the colour circle); the four operations are
    applied in a random order. ``rgb (H, W, 3)`` uint8 in, uint8 out.
    """
    x = rgb.astype(np.float32) * (1.0 / 255.0)
    ops = rng.permutation(4)
    for op in ops:
        if op == 0 and brightness > 0:
            x = x * rng.uniform(1 - brightness, 1 + brightness)
        elif op == 1 and contrast > 0:
            f = rng.uniform(1 - contrast, 1 + contrast)
            x = f * x + (1 - f) * float(_gray(x).mean())
        elif op == 2 and saturation > 0:
            f = rng.uniform(1 - saturation, 1 + saturation)
            x = f * x + (1 - f) * _gray(x)
        elif op == 3 and hue > 0:
            hsv = cv2.cvtColor(np.clip(x, 0, 1), cv2.COLOR_RGB2HSV)  # float: H in [0, 360)
            hsv[..., 0] = (hsv[..., 0] + 360.0 * rng.uniform(-hue, hue)) % 360.0
            x = cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)
        x = np.clip(x, 0.0, 1.0)
    return np.round(x * 255.0).astype(np.uint8)


# --------------------------------------------------------------------------------------------
# The sample


def build_sample(
    crop: CropData,
    *,
    K: np.ndarray,
    R: np.ndarray,
    t: np.ndarray,
    obj_id: int,
    model_points: np.ndarray,
    frame: str,
    num_points: int,
    crop_size: int,
    rng: np.random.Generator,
    augment: bool = False,
    translation_noise: float = 0.02,
    jitter: Sequence[float] = (0.2, 0.2, 0.2, 0.05),
    depth_add_m: float = float("nan"),
) -> dict:
    """Turn one instance's crop into a :class:`~dttd.data.sample.Sample`.

    Args:
        crop: the instance's crop (see :class:`CropData`), at least one valid pixel.
        K: ``(3, 3)`` intrinsics of the full-resolution image.
        R, t: ground-truth pose ``(3, 3)``, ``(3,)`` metres, object -> camera.
        obj_id: 0-based class index.
        model_points: ``(M, 3)`` object-frame points (metres).
        augment: colour jitter on the crop and one random translation, uniform in
            ``[-translation_noise, translation_noise]^3`` metres, added to ``points``, ``target``
            and ``t`` alike (so the pose stays consistent with the observation).
    """
    pts, rows, cols = sample_points(crop, K, num_points, rng)
    h, w = crop.mask.shape
    choose = choose_in_resized(rows, cols, (h, w), crop_size)
    rgb = resize_crop(crop.rgb, crop_size)
    R = np.asarray(R, dtype=np.float32)
    t = np.asarray(t, dtype=np.float32).copy()
    target = model_points @ R.T + t
    if augment:
        rgb = color_jitter(rgb, rng, *jitter)
        shift = rng.uniform(-translation_noise, translation_noise, size=3).astype(np.float32)
        pts = pts + shift
        target = target + shift
        t = t + shift
    return {
        "rgb": torch.from_numpy(normalize_rgb(rgb)),
        "points": torch.from_numpy(np.ascontiguousarray(pts, dtype=np.float32)),
        "choose": torch.from_numpy(choose),
        "model_points": torch.from_numpy(np.ascontiguousarray(model_points, dtype=np.float32)),
        "target": torch.from_numpy(np.ascontiguousarray(target, dtype=np.float32)),
        "R": torch.from_numpy(R),
        "t": torch.from_numpy(t),
        "obj_id": torch.tensor(obj_id, dtype=torch.int64),
        "depth_add": torch.tensor(depth_add_m, dtype=torch.float32),
        "frame": frame,
        "valid": torch.tensor(True),
    }


def placeholder_sample(
    *,
    R: np.ndarray,
    t: np.ndarray,
    obj_id: int,
    model_points: np.ndarray,
    frame: str,
    num_points: int,
    crop_size: int,
) -> dict:
    """A ``valid=False`` sample for a lost detection: zero inputs of the right shapes, the real
    ground truth (so the metrics can count the instance as a failure of its class)."""
    R = np.asarray(R, dtype=np.float32)
    t = np.asarray(t, dtype=np.float32)
    target = model_points @ R.T + t
    return {
        "rgb": torch.zeros(3, crop_size, crop_size),
        "points": torch.zeros(num_points, 3),
        "choose": torch.zeros(num_points, dtype=torch.int64),
        "model_points": torch.from_numpy(np.ascontiguousarray(model_points, dtype=np.float32)),
        "target": torch.from_numpy(np.ascontiguousarray(target, dtype=np.float32)),
        "R": torch.from_numpy(R.copy()),
        "t": torch.from_numpy(t.copy()),
        "obj_id": torch.tensor(obj_id, dtype=torch.int64),
        "depth_add": torch.tensor(float("nan")),
        "frame": frame,
        "valid": torch.tensor(False),
    }


# --------------------------------------------------------------------------------------------
# The instance index and the dataset base class


def file_looks_complete(path: Path) -> None:
    """Cheap truncation check without decoding: JPEG must end with EOI, PNG with IEND.

    Raises :class:`DatasetError` naming ``path`` when it is missing, empty or truncated.
    """
    try:
        size = path.stat().st_size
    except FileNotFoundError:
        raise DatasetError(f"{path}: file is missing") from None
    if size == 0:
        raise DatasetError(f"{path}: file is empty")
    with open(path, "rb") as f:
        kind = _image_kind(f.read(8))
        if kind is None:
            if path.suffix.lower() in (".jpg", ".jpeg", ".png"):
                raise DatasetError(f"{path}: not a PNG or JPEG file (damaged or truncated)")
            return
        f.seek(max(0, size - 1024))  # some encoders pad after the marker
        tail = f.read()
    if not _has_end_marker(tail, kind):
        raise DatasetError(f"{path}: truncated image (no end-of-image marker)")


@dataclass
class InstanceRecord:
    """One object instance of the index: everything ``__getitem__`` needs besides pixels.

    ``box`` is the crop box ``(rmin, rmax, cmin, cmax)`` (max exclusive) in the full image,
    ``R (3,3)``, ``t (3,)`` metres and ``K (3,3)`` are nested lists (JSON-serialisable, for the
    on-disk index cache), ``obj_id`` is 0-based, ``valid=False`` marks a lost detection.
    ``mask_source`` names the file the mask comes from when it is not the ground-truth label.
    """

    frame: str
    obj_id: int
    R: list
    t: list
    K: list
    box: tuple[int, int, int, int]
    n_valid: int
    depth_add: float = float("nan")
    valid: bool = True
    mask_source: str = ""
    extra: dict | None = None


class InstanceDataset(torch.utils.data.Dataset, abc.ABC):
    """Map-style dataset over object instances; the formats subclass it.

    Subclasses set ``root``, ``frames``, ``class_names``, ``num_classes``,
    ``symmetric_classes``, ``eval_model_points`` and ``object_info_source`` (what
    :attr:`object_info` reads: diameters, symmetries, families) before calling :meth:`_build`,
    and
    implement :meth:`_index_frame` (read a frame's labels, return its instances and skip
    reasons) and :meth:`_read_crop` (decode one instance's crop).
    """

    INDEX_VERSION = 1

    root: Path
    frames: list[str]
    class_names: dict[int, str]
    num_classes: int
    symmetric_classes: list[int]
    eval_model_points: dict[int, torch.Tensor]
    #: ``(models_info.json path, classes the release lists as symmetric)``: where
    #: :attr:`object_info` comes from (read, or estimated, on first use: indexing never waits
    #: for it).
    object_info_source: tuple[Path, list[int]]

    def _init_options(
        self,
        *,
        num_points: int,
        crop_size: int,
        num_model_points: int,
        augment: bool,
        min_valid_pixels: int,
        seed: int,
        cache_crops: bool | str,
        index_cache: bool,
        index_workers: int,
        progress: bool,
        translation_noise: float,
        color_jitter: Sequence[float],
    ) -> None:
        if num_points < 1 or crop_size < 1 or num_model_points < 1:
            raise ValueError("num_points, crop_size and num_model_points must be >= 1")
        mode = {True: "lazy", False: "none"}.get(cache_crops, cache_crops)
        if mode not in ("none", "lazy", "preload"):
            raise ValueError(
                f"cache_crops must be none|lazy|preload (or a bool), got {cache_crops!r}"
            )
        self.num_points = int(num_points)
        self.crop_size = int(crop_size)
        self.num_model_points = int(num_model_points)
        self.augment = bool(augment)
        self.min_valid_pixels = int(min_valid_pixels)
        self.seed = int(seed)
        self.cache_crops = mode
        self.index_cache = bool(index_cache)
        self.index_workers = max(1, int(index_workers))
        self.progress = bool(progress)
        self.translation_noise = float(translation_noise)
        self.color_jitter = tuple(float(x) for x in color_jitter)
        self._crop_cache: dict[int, CropData] = {}

    # -- to implement -----------------------------------------------------------------------

    @abc.abstractmethod
    def _index_frame(self, position: int, frame: str) -> tuple[list[InstanceRecord], dict]:
        """Instances of ``frame`` (line ``position`` of the split) and ``{reason: count}``."""

    @abc.abstractmethod
    def _read_crop(self, rec: InstanceRecord) -> CropData:
        """Decode the crop of one instance (colour, depth in metres, mask)."""

    def _index_key_parts(self) -> dict:
        """Everything besides the split content that changes the index (for the cache key)."""
        return {"min_valid_pixels": self.min_valid_pixels}

    def _frame_files(self, frame: str) -> Sequence[Path]:
        """The files the index reads for ``frame`` (their times key the index cache)."""
        return ()

    def _frame_location(self, frame: str) -> Path:
        """Where ``frame``'s files live, for error messages."""
        return self.root / frame

    def _files_signature(self) -> str:
        """A hash of (mtime, size) of every file the index reads: an edited frame invalidates
        the cached index (one ``stat`` per file, far cheaper than re-indexing)."""
        h = hashlib.sha1()
        for frame in self.frames:
            for path in self._frame_files(frame):
                try:
                    st = os.stat(path)
                    h.update(f"{path.name}:{st.st_mtime_ns}:{st.st_size};".encode())
                except (OSError, ValueError):
                    h.update(f"{path.name}:missing;".encode())
        return h.hexdigest()

    # -- index --------------------------------------------------------------------------------

    def _build(self, split_path: Path, extra_key_files: Sequence[Path] = ()) -> None:
        """Build (or load from the cache) the instance index, the model point subsets, and
        preload the crop cache when asked."""
        self.split_file = split_path
        key_src = {
            "version": self.INDEX_VERSION,
            "class": type(self).__name__,
            "root": str(self.root.resolve()),
            "split": str(split_path.resolve()),
            "frames": self.frames,
            "files": [(str(p), p.stat().st_mtime_ns) for p in (split_path, *extra_key_files)],
            **self._index_key_parts(),
        }
        if self.index_cache:
            key_src["frame_files"] = self._files_signature()
        key = hashlib.sha1(json.dumps(key_src, sort_keys=True).encode()).hexdigest()[:16]
        cache_path = self.root / ".dttd_cache" / f"index-{split_path.stem}-{key}.json"
        loaded = self._load_index(cache_path) if self.index_cache else None
        if loaded is None:
            records, skipped = self._scan_frames()
            if self.index_cache:
                self._save_index(cache_path, records, skipped)
        else:
            records, skipped = loaded
        if not records:
            raise DatasetError(
                f"{split_path}: no usable object instance in its {len(self.frames)} frames "
                f"(skipped: {skipped or 'none'}; min_valid_pixels = {self.min_valid_pixels})"
            )
        self.records: list[InstanceRecord] = records
        self.skipped: dict[str, int] = skipped
        self.lost_detections = sum(not r.valid for r in records)
        missing = sorted({r.obj_id for r in records} - set(self.eval_model_points))
        if missing:
            names = [self.class_names.get(c, str(c)) for c in missing]
            listed = getattr(self, "objects_file", None)
            raise DatasetError(
                f"{self.root}: no model points (points.xyz) for classes {names}"
                + (f" listed in {listed}" if listed else "")
            )
        self.model_points = {
            c: subset_model_points(p.numpy(), self.num_model_points, self.seed * 1000 + c)
            for c, p in self.eval_model_points.items()
        }
        log.log(
            logging.WARNING if skipped else logging.INFO,
            "%s %s: %d instances from %d frames; skipped %s; lost detections %d",
            type(self).__name__,
            split_path,
            len(records),
            len(self.frames),
            skipped or "none",
            self.lost_detections,
        )
        if self.cache_crops == "preload":
            self.preload()

    def _scan_frames(self) -> tuple[list[InstanceRecord], dict[str, int]]:
        jobs = list(enumerate(self.frames))
        show = self.progress and len(jobs) >= 200
        # cv2 decoding and numpy release the GIL, so threads overlap the per-frame work.
        with ThreadPoolExecutor(self.index_workers) as pool:
            results = pool.map(lambda job: self._index_frame_checked(*job), jobs)
            results = tqdm(
                results, total=len(jobs), disable=not show, desc=f"index {type(self).__name__}"
            )
            records: list[InstanceRecord] = []
            skipped: dict[str, int] = {}
            for recs, skips in results:
                records += recs
                for reason, n in skips.items():
                    skipped[reason] = skipped.get(reason, 0) + n
        return records, skipped

    def _index_frame_checked(self, position: int, frame: str):
        """:meth:`_index_frame`; an unexpected exception becomes a :class:`DatasetError` that
        names the split line and the frame's files (the formats raise named errors themselves
        for every fault they know of; this is the safety net)."""
        try:
            return self._index_frame(position, frame)
        except DatasetError:
            raise
        except Exception as e:
            raise DatasetError(
                f"{self.split_file}: line {position + 1}, frame {frame!r} "
                f"({self._frame_location(frame)}*): {type(e).__name__}: {e}"
            ) from e

    @staticmethod
    def _load_index(path: Path) -> tuple[list[InstanceRecord], dict[str, int]] | None:
        if not path.is_file():
            return None
        try:
            data = json.loads(path.read_text())
            records = [InstanceRecord(**{**r, "box": tuple(r["box"])}) for r in data["records"]]
            return records, dict(data["skipped"])
        except (ValueError, KeyError, TypeError) as e:
            log.warning("ignoring unreadable index cache %s (%s)", path, e)
            return None

    @staticmethod
    def _save_index(path: Path, records: list[InstanceRecord], skipped: dict[str, int]) -> None:
        try:
            atomic_write_text(
                path, json.dumps({"records": [asdict(r) for r in records], "skipped": skipped})
            )
        except OSError as e:  # a read-only dataset: keep the index in memory only
            log.info("index cache not written (%s)", e)

    # -- crops --------------------------------------------------------------------------------

    def crop(self, index: int) -> CropData:
        """The decoded crop of instance ``index`` (from the cache when enabled)."""
        hit = self._crop_cache.get(index)
        if hit is not None:
            return hit
        crop = self._read_crop(self.records[index])
        if self.cache_crops != "none":
            self._crop_cache[index] = crop
        return crop

    def preload(self) -> None:
        """Decode every instance's crop into the in-RAM cache (a progress bar for many).

        Done in the main process before DataLoader workers fork, the cache is shared copy-on-
        write; a lazily filled cache is per worker instead.
        """
        if self.cache_crops == "none":
            self.cache_crops = "lazy"
        todo = [i for i, r in enumerate(self.records) if r.valid and i not in self._crop_cache]
        with ThreadPoolExecutor(self.index_workers) as pool:
            crops = pool.map(lambda i: self._read_crop(self.records[i]), todo)
            show = self.progress and len(todo) >= 200
            for i, c in zip(
                todo, tqdm(crops, total=len(todo), disable=not show, desc="cache crops")
            ):
                self._crop_cache[i] = c

    @property
    def cache_nbytes(self) -> int:
        """Bytes held by the crop cache."""
        return sum(c.nbytes for c in self._crop_cache.values())

    # -- samples ------------------------------------------------------------------------------

    def __len__(self) -> int:
        return len(self.records)

    def _rng(self, index: int) -> np.random.Generator:
        if self.augment:
            # Drawn from torch's RNG so torch.manual_seed and per-worker seeding apply.
            return np.random.default_rng(int(torch.randint(0, 2**62, ()).item()))
        return np.random.default_rng([self.seed, index])  # evaluation: reproducible samples

    def __getitem__(self, index: int) -> dict:
        if not 0 <= index < len(self.records):
            raise IndexError(f"index {index} out of range for {len(self.records)} instances")
        rec = self.records[index]
        common = {
            "R": np.asarray(rec.R),
            "t": np.asarray(rec.t),
            "obj_id": rec.obj_id,
            "model_points": self.model_points[rec.obj_id],
            "frame": rec.frame,
            "num_points": self.num_points,
            "crop_size": self.crop_size,
        }
        if not rec.valid:
            return placeholder_sample(**common)
        return build_sample(
            self.crop(index),
            K=np.asarray(rec.K),
            rng=self._rng(index),
            augment=self.augment,
            translation_noise=self.translation_noise,
            jitter=self.color_jitter,
            depth_add_m=rec.depth_add,
            **common,
        )

    @property
    def object_info(self) -> dict:
        """``{class index: ObjectInfo}`` (:mod:`dttd.data.object_info`), loaded on first use."""
        cached = self.__dict__.get("_object_info")
        if cached is None:
            from dttd.data.object_info import load_object_info

            path, listed = self.object_info_source
            cached = load_object_info(
                self.root, path, self.class_names, self.eval_model_points, listed
            )
            self.__dict__["_object_info"] = cached
        return cached

    def instance_frames(self) -> list[str]:
        """Frame id of every instance, in index order."""
        return [r.frame for r in self.records]


def resolve_symmetric(
    override: Sequence[int | str] | None, default_names: Sequence[str], class_names: dict[int, str]
) -> list[int]:
    """0-based symmetric class indices: ``override`` (indices or names) or the defaults present."""
    by_name = {n: i for i, n in class_names.items()}
    if override is None:
        return sorted(by_name[n] for n in default_names if n in by_name)
    out = []
    for c in override:
        if isinstance(c, str) and not c.lstrip("-").isdigit():
            if c not in by_name:
                raise ValueError(f"symmetric class {c!r} is not a class name ({sorted(by_name)})")
            out.append(by_name[c])
        else:
            if int(c) not in class_names:
                raise ValueError(f"symmetric class index {c} is not a class (0-based)")
            out.append(int(c))
    return sorted(set(out))


def resolve_split(root: Path, split_file: str | Path) -> tuple[Path, list[str]]:
    """Absolute split path (``split_file`` absolute or relative to ``root``) and its frame ids.

    Blank lines and surrounding whitespace are ignored; an empty list is an error.
    """
    path = Path(split_file)
    if not path.is_absolute():
        path = root / path
    if not path.is_file():
        raise DatasetError(f"{path}: split list is missing")
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as e:
        raise DatasetError(f"{path}: unreadable split list ({e})") from None
    frames = [ln.strip() for ln in text.splitlines() if ln.strip()]
    if not frames:
        raise DatasetError(f"{path}: split list is empty")
    bad = next((i for i, f in enumerate(frames) if "\x00" in f or f.startswith("/")), None)
    if bad is not None:
        raise DatasetError(
            f"{path}: line {bad + 1} ({frames[bad]!r}) is not a frame id relative to the root"
        )
    return path, frames


def find_objects_file(
    root: Path, split_path: Path, name: str, default_rel: str, given: str | Path | None
) -> Path:
    """The objects list: ``given`` (absolute or relative to ``root``), else next to the split
    file, else ``root/default_rel``."""
    if given is not None:
        p = Path(given)
        p = p if p.is_absolute() else root / p
        if not p.is_file():
            raise DatasetError(f"{p}: objects list is missing")
        return p
    for p in (split_path.parent / name, root / default_rel):
        if p.is_file():
            return p
    raise DatasetError(
        f"{root}: objects list {name} not found next to {split_path} nor at {root / default_rel}"
    )
