"""File and format checks of every dataset reader: what a bad file gives.

Every check runs when the instance index is built, before any training step, and raises
:class:`DatasetError` whose message starts with the path of the offending file (and names the
object where there is one):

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
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path

import cv2
import numpy as np

from dttd.geometry import is_rotation_np

__all__ = [
    "DatasetError",
    "check_depth_units",
    "check_frame_depth_units",
    "check_pose",
    "check_raw_depth_units",
    "file_looks_complete",
    "find_objects_file",
    "image_header",
    "load_points_xyz",
    "read_image",
    "resolve_split",
]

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


def resolve_split(root: Path, split_file: str | os.PathLike[str]) -> tuple[Path, list[str]]:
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
    root: Path,
    split_path: Path,
    name: str,
    default_rel: str,
    given: str | os.PathLike[str] | None,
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
