"""Per-instance processing shared by every dataset format (docs/REFERENCE.md section 1 step 1).

One object instance of one frame becomes one :class:`~dttd.data.sample.Sample`:

1. bounding box of the mask, enlarged with the official crop rule (:func:`crop_box`);
2. the colour crop resized to a fixed ``S x S`` (:func:`resize_crop`) so that batches stack;
3. ``N`` pixels sampled from ``mask & depth > 0`` (with replacement when fewer exist), back-
   projected at FULL resolution into camera-frame points (:func:`sample_points`);
4. ``choose`` = flat indices of those pixels in the RESIZED crop (:func:`choose_in_resized`);
5. ImageNet normalisation; optional colour jitter and a shared random translation (training).

Everything here is a pure function of arrays; the dataset classes do the file reading. Depth
pixels that are 0 or non-finite are "no measurement" everywhere: they are never sampled (no NaN
point can come out) and never enter depth-ADD.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import torch

from dttd.data.sample import Sample
from dttd.geometry import backproject_np

__all__ = [
    "IMAGENET_MEAN",
    "IMAGENET_STD",
    "CropData",
    "build_sample",
    "choose_in_resized",
    "color_jitter",
    "crop_box",
    "depth_add",
    "instance_crop",
    "label_ids",
    "mask_bbox",
    "network_inputs",
    "normalize_rgb",
    "placeholder_sample",
    "resize_crop",
    "sample_points",
    "subset_model_points",
]

IMAGENET_MEAN = np.array([0.485, 0.456, 0.406], dtype=np.float32)
IMAGENET_STD = np.array([0.229, 0.224, 0.225], dtype=np.float32)
CROP_STEP = 40  # the official loaders round each side of the box up to a multiple of 40 px


def subset_model_points(points: np.ndarray, m: int, seed: int) -> np.ndarray:
    """A fixed random subset of ``m`` rows of ``points (K, 3)`` (with replacement if ``K < m``).

    Seeded per class by the caller so that every epoch and worker sees the same subset.
    """
    rng = np.random.default_rng(seed)
    idx = rng.choice(len(points), size=m, replace=len(points) < m)
    return points[np.sort(idx)]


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


def instance_crop(rgb: np.ndarray, depth_m: np.ndarray, mask: np.ndarray) -> CropData:
    """The crop of one instance of a full frame, by the official crop rule (:func:`crop_box` of
    the mask's box): ``rgb (H, W, 3)`` uint8, ``depth_m (H, W)`` float32 metres, ``mask (H, W)``
    bool (non-empty)."""
    r0, r1, c0, c1 = box = crop_box(mask_bbox(mask), *mask.shape)
    return CropData(
        rgb=np.ascontiguousarray(rgb[r0:r1, c0:c1]),
        depth_m=depth_m[r0:r1, c0:c1],
        mask=mask[r0:r1, c0:c1],
        box=box,
    )


def network_inputs(
    crop: CropData, K: np.ndarray, num_points: int, crop_size: int, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Steps 2-4 of the module docstring for one instance: ``points (N, 3)`` float32 camera
    frame (m), ``choose (N,)`` int64 flat indices into the resized crop, and the resized crop
    ``(S, S, 3)`` uint8 (normalise it with :func:`normalize_rgb`). What training, evaluation and
    :class:`~dttd.inference.PosePredictor` all call."""
    pts, rows, cols = sample_points(crop, K, num_points, rng)
    h, w = crop.mask.shape
    choose = choose_in_resized(rows, cols, (h, w), crop_size)
    return pts, choose, resize_crop(crop.rgb, crop_size)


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
) -> Sample:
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
    pts, choose, rgb = network_inputs(crop, K, num_points, crop_size, rng)
    R = np.asarray(R, dtype=np.float32)
    t = np.asarray(t, dtype=np.float32).copy()
    target = model_points @ R.T + t
    if augment:
        rgb = color_jitter(rgb, rng, *jitter)
        shift = rng.uniform(-translation_noise, translation_noise, size=3).astype(np.float32)
        pts = pts + shift
        target = target + shift
        t = t + shift
    return Sample(
        rgb=torch.from_numpy(normalize_rgb(rgb)),
        points=torch.from_numpy(np.ascontiguousarray(pts, dtype=np.float32)),
        choose=torch.from_numpy(choose),
        model_points=torch.from_numpy(np.ascontiguousarray(model_points, dtype=np.float32)),
        target=torch.from_numpy(np.ascontiguousarray(target, dtype=np.float32)),
        R=torch.from_numpy(R),
        t=torch.from_numpy(t),
        obj_id=torch.tensor(obj_id, dtype=torch.int64),
        depth_add=torch.tensor(depth_add_m, dtype=torch.float32),
        frame=frame,
        valid=torch.tensor(True),
    )


def placeholder_sample(
    *,
    R: np.ndarray,
    t: np.ndarray,
    obj_id: int,
    model_points: np.ndarray,
    frame: str,
    num_points: int,
    crop_size: int,
) -> Sample:
    """A ``valid=False`` sample for a lost detection: zero inputs of the right shapes, the real
    ground truth (so the metrics can count the instance as a failure of its class)."""
    R = np.asarray(R, dtype=np.float32)
    t = np.asarray(t, dtype=np.float32)
    target = model_points @ R.T + t
    return Sample(
        rgb=torch.zeros(3, crop_size, crop_size),
        points=torch.zeros(num_points, 3),
        choose=torch.zeros(num_points, dtype=torch.int64),
        model_points=torch.from_numpy(np.ascontiguousarray(model_points, dtype=np.float32)),
        target=torch.from_numpy(np.ascontiguousarray(target, dtype=np.float32)),
        R=torch.from_numpy(R.copy()),
        t=torch.from_numpy(t.copy()),
        obj_id=torch.tensor(obj_id, dtype=torch.int64),
        depth_add=torch.tensor(float("nan")),
        frame=frame,
        valid=torch.tensor(False),
    )
