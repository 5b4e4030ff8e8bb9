"""The BOP layout: where each file of a BOP dataset lives, and checked readers of its JSON files
and models.

Layout (``root`` is one dataset, e.g. ``.../bop/ycbv``; ids are zero-padded to 6 digits)::

    root/models/obj_OBJID.ply               object models, millimetres
    root/models/models_info.json            {obj_id: {diameter (mm), min_x.., size_x..,
                                             symmetries_discrete?, symmetries_continuous?}}
    root/models_eval/obj_OBJID.ply          optional: resampled models, what BOP scores with
    root/test_targets_bop19.json            optional: [{scene_id, im_id, obj_id, inst_count}]
    root/SPLIT/SCENEID/scene_camera.json    {im_id: {cam_K: 9 (row-major), depth_scale, ...}}
    root/SPLIT/SCENEID/scene_gt.json        {im_id: [{obj_id, cam_R_m2c: 9 (row-major),
                                                      cam_t_m2c: 3 (mm)}, ...]}
    root/SPLIT/SCENEID/scene_gt_info.json   optional: the same lists, {visib_fract,
                                             px_count_visib, bbox_visib, ...} per instance
    root/SPLIT/SCENEID/rgb/IMID.png|jpg     colour (or gray/IMID.tif|png|jpg)
    root/SPLIT/SCENEID/depth/IMID.png       uint16, millimetres = value * depth_scale
    root/SPLIT/SCENEID/mask_visib/IMID_GTIDX.png   visible mask of annotation GTIDX (its index
                                             in the image's scene_gt list), 0 / 255
    root/SPLIT/SCENEID/depth_clean/IMID.png  this project's extra (the synthetic generator's
                                             noise-free depth, same depth_scale); BOP tools
                                             ignore it

Units: BOP stores lengths in millimetres. The readers here convert once, as they read: every
translation, point and depth they return is in metres. Each of them raises
:class:`~dttd.data.checks.DatasetError` with the path of the offending file first (and the
image id and annotation index where there is one).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from dttd.data.checks import DatasetError
from dttd.symmetry import Symmetries, SymmetryError, axis_angle_matrix, symmetry_transforms

__all__ = [
    "CLEAN_DEPTH_DIR",
    "DEFAULT_TARGETS",
    "IMAGE_FILES",
    "MM_PER_M",
    "MODELS_INFO",
    "Camera",
    "GtInfo",
    "GtInstance",
    "clean_depth_path",
    "closed_symmetries",
    "depth_path",
    "find_image",
    "frame_id",
    "mask_path",
    "mask_visib_path",
    "model_path",
    "parse_frame",
    "read_json",
    "read_model_points",
    "read_scene_camera",
    "read_scene_gt",
    "read_scene_gt_info",
    "read_targets",
    "relative_to",
    "scene_dir_name",
]

MM_PER_M = 1000.0
MODELS_INFO = "models/models_info.json"
#: The BOP 2019-2023 target list; the DataModule uses it for the test split where it exists.
DEFAULT_TARGETS = "test_targets_bop19.json"
#: Where an image may be, in the order looked for: (folder, suffix).
IMAGE_FILES = (("rgb", ".png"), ("rgb", ".jpg"), ("gray", ".tif"), ("gray", ".png"),
               ("gray", ".jpg"))  # fmt: skip
CLEAN_DEPTH_DIR = "depth_clean"


# --------------------------------------------------------------------------------------------
# Paths


def scene_dir_name(scene_id: int) -> str:
    return f"{int(scene_id):06d}"


def frame_id(split: str, scene_id: int, im_id: int) -> str:
    """The frame id samples carry, ``"SPLIT/SCENEID/IMID"`` (e.g. ``"test/000048/000001"``)."""
    return f"{split}/{int(scene_id):06d}/{int(im_id):06d}"


def parse_frame(frame: str) -> tuple[str, int, int]:
    """``(split, scene_id, im_id)`` of a frame id made by :func:`frame_id` (what a BOP results
    file needs)."""
    split, scene, image = frame.rsplit("/", 2)
    return split, int(scene), int(image)


def model_path(root: Path, obj_id: int, models_dir: str = "models") -> Path:
    return Path(root) / models_dir / f"obj_{int(obj_id):06d}.ply"


def depth_path(scene_dir: Path, im_id: int) -> Path:
    return scene_dir / "depth" / f"{im_id:06d}.png"


def clean_depth_path(scene_dir: Path, im_id: int) -> Path:
    return scene_dir / CLEAN_DEPTH_DIR / f"{im_id:06d}.png"


def mask_visib_path(scene_dir: Path, im_id: int, gt_index: int) -> Path:
    return scene_dir / "mask_visib" / f"{im_id:06d}_{gt_index:06d}.png"


def mask_path(scene_dir: Path, im_id: int, gt_index: int) -> Path:
    """The full (amodal) silhouette of an annotation; this reader does not need it."""
    return scene_dir / "mask" / f"{im_id:06d}_{gt_index:06d}.png"


def find_image(scene_dir: Path, im_id: int) -> Path | None:
    """The colour (or gray) image of ``im_id``, the first of :data:`IMAGE_FILES` that exists."""
    for folder, suffix in IMAGE_FILES:
        path = scene_dir / folder / f"{im_id:06d}{suffix}"
        if path.is_file():
            return path
    return None


# --------------------------------------------------------------------------------------------
# JSON files


@dataclass(frozen=True)
class Camera:
    """One image's camera: ``K (3, 3)`` pixels; ``depth_scale``: millimetres per depth unit."""

    K: np.ndarray
    depth_scale: float


@dataclass(frozen=True)
class GtInstance:
    """One annotation: ``obj_id`` as on disk (1-based); ``R (3, 3)``, ``t (3,)`` metres, the
    model-to-camera pose (not checked here: the dataset checks the poses it indexes)."""

    obj_id: int
    R: np.ndarray
    t: np.ndarray


@dataclass(frozen=True)
class GtInfo:
    """What ``scene_gt_info.json`` says of one annotation: the visible share of its silhouette
    and its visible pixel count."""

    visib_fract: float
    px_count_visib: int


def read_json(path: Path, what: str) -> Any:
    """The parsed JSON file ``path``; a missing or unreadable file names itself and ``what``."""
    try:
        return json.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise DatasetError(f"{path}: {what} is missing") from None
    except (OSError, ValueError) as e:  # UnicodeDecodeError is a ValueError
        raise DatasetError(f"{path}: unreadable or truncated {what} ({e})") from None


def _is_int(value: Any) -> bool:
    if isinstance(value, bool):
        return False
    if isinstance(value, int):
        return True
    return isinstance(value, float) and value.is_integer()


def _by_image(data: Any, path: Path, what: str) -> dict[int, Any]:
    """A JSON object keyed by image ids, with integer keys."""
    if not isinstance(data, dict):
        raise DatasetError(f"{path}: {what} must map image ids to entries, got a "
                           f"{type(data).__name__}")  # fmt: skip
    out = {}
    for key, value in data.items():
        if not str(key).strip().isdigit():
            raise DatasetError(f"{path}: key {key!r} is not an integer image id")
        out[int(key)] = value
    return out


def _numbers(value: Any, count: int, where: str, what: str) -> np.ndarray:
    """``count`` finite float64 numbers from a JSON list, or a :class:`DatasetError`."""
    try:
        arr = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        arr = np.zeros(0)
    if arr.size != count or not np.all(np.isfinite(arr)):
        raise DatasetError(f"{where}: '{what}' must be {count} finite numbers, got {value!r:.200}")
    return arr


def read_scene_camera(path: Path) -> dict[int, Camera]:
    """``{im_id: Camera}`` from a ``scene_camera.json``; ``depth_scale`` must be a finite number
    > 0 for every image (a 0 would turn every depth into 0 m), ``cam_K`` a valid camera."""
    out = {}
    for im_id, entry in _by_image(read_json(path, "scene_camera.json"), path, "it").items():
        where = f"{path}: image {im_id}"
        if not isinstance(entry, dict) or "cam_K" not in entry or "depth_scale" not in entry:
            raise DatasetError(f"{where}: needs 'cam_K' and 'depth_scale'")
        K = _numbers(entry["cam_K"], 9, where, "cam_K").reshape(3, 3)
        if K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0, 0, 1]):
            raise DatasetError(f"{where}: 'cam_K' is not a camera matrix: {K.tolist()}")
        scale = entry["depth_scale"]
        if not (_is_number(scale) and math.isfinite(scale) and scale > 0):
            raise DatasetError(
                f"{where}: 'depth_scale' must be a finite number > 0 (mm per depth unit), "
                f"got {scale!r}"
            )
        out[im_id] = Camera(K, float(scale))
    return out


def _is_number(value: Any) -> bool:
    return isinstance(value, (int, float)) and not isinstance(value, bool)


def read_scene_gt(path: Path) -> dict[int, list[GtInstance]]:
    """``{im_id: [GtInstance, ...]}`` from a ``scene_gt.json``, in file order (the order the
    masks are numbered by); translations converted from mm to metres."""
    out = {}
    for im_id, entries in _by_image(read_json(path, "scene_gt.json"), path, "it").items():
        if not isinstance(entries, list):
            raise DatasetError(f"{path}: image {im_id}: expected a list of annotations")
        image = []
        for k, entry in enumerate(entries):
            where = f"{path}: image {im_id}, annotation {k}"
            if not isinstance(entry, dict) or not _is_int(entry.get("obj_id")):
                raise DatasetError(f"{where}: needs an integer 'obj_id'")
            if "cam_R_m2c" not in entry or "cam_t_m2c" not in entry:
                raise DatasetError(f"{where}: needs 'cam_R_m2c' and 'cam_t_m2c'")
            R = _numbers(entry["cam_R_m2c"], 9, where, "cam_R_m2c").reshape(3, 3)
            t_mm = _numbers(entry["cam_t_m2c"], 3, where, "cam_t_m2c")
            image.append(GtInstance(int(entry["obj_id"]), R, t_mm / MM_PER_M))
        out[im_id] = image
    return out


def read_scene_gt_info(path: Path, gt: dict[int, list[GtInstance]]) -> dict[int, list[GtInfo]]:
    """``{im_id: [GtInfo, ...]}`` from a ``scene_gt_info.json``; each image's list must match
    its ``scene_gt.json`` list (``gt``) entry for entry."""
    out = {}
    data = _by_image(read_json(path, "scene_gt_info.json"), path, "it")
    for im_id, instances in gt.items():
        entries = data.get(im_id)
        if not isinstance(entries, list) or len(entries) != len(instances):
            have = len(entries) if isinstance(entries, list) else "no"
            raise DatasetError(f"{path}: image {im_id} has {have} entries but scene_gt.json "
                               f"has {len(instances)} annotations")  # fmt: skip
        infos = []
        for k, entry in enumerate(entries):
            where = f"{path}: image {im_id}, annotation {k}"
            if not isinstance(entry, dict):
                raise DatasetError(f"{where}: expected an object")
            fract = entry.get("visib_fract", 1.0)
            count = entry.get("px_count_visib", 1)
            if not (_is_number(fract) and _is_number(count)):
                raise DatasetError(f"{where}: 'visib_fract' and 'px_count_visib' must be numbers")
            infos.append(GtInfo(float(fract), int(count)))
        out[im_id] = infos
    return out


def read_targets(path: Path) -> dict[tuple[int, int], dict[int, int] | None]:
    """``{(scene_id, im_id): {obj_id: inst_count}}`` from a BOP targets file; an entry without
    ``obj_id`` (the BOP 2024 image-level lists) targets every instance of its image (``None``)."""
    data = read_json(path, "targets file")
    if not isinstance(data, list) or not data:
        raise DatasetError(f"{path}: a targets file is a non-empty list of "
                           "{scene_id, im_id, obj_id, inst_count}")  # fmt: skip
    out: dict[tuple[int, int], dict[int, int] | None] = {}
    for i, entry in enumerate(data):
        where = f"{path}: entry {i}"
        if not isinstance(entry, dict) or not all(_is_int(entry.get(k)) for k in
                                                  ("scene_id", "im_id")):  # fmt: skip
            raise DatasetError(f"{where}: needs integer 'scene_id' and 'im_id'")
        key = (int(entry["scene_id"]), int(entry["im_id"]))
        if "obj_id" not in entry:
            out[key] = None
            continue
        count = entry.get("inst_count", 1)
        if not (_is_int(entry["obj_id"]) and _is_int(count) and count >= 1):
            raise DatasetError(f"{where}: 'obj_id' and 'inst_count' (>= 1) must be integers")
        wanted = out.setdefault(key, {})
        if wanted is None:
            raise DatasetError(f"{where}: image {key} is listed both whole and per object")
        obj = int(entry["obj_id"])
        if obj in wanted:
            raise DatasetError(f"{where}: object {obj} of scene {key[0]} image {key[1]} "
                               "is listed twice")  # fmt: skip
        wanted[obj] = int(count)
    return out


# --------------------------------------------------------------------------------------------
# Models


def read_model_points(path: Path, diameter_m: float) -> np.ndarray:
    """``(M, 3)`` float32 vertices of a PLY model in millimetres, returned in metres.

    ``diameter_m``, the object's ``models_info.json`` diameter, checks the units: the diameter
    of a point set lies between 1/sqrt(3) and 1 times its bounding-box diagonal, so a model in
    metres (or centimetres) against a diameter in millimetres is refused.
    """
    import trimesh  # only the BOP reader needs it

    if not path.is_file():
        raise DatasetError(f"{path}: model file is missing")
    try:
        loaded = trimesh.load(str(path), process=False)
        vertices = np.asarray(getattr(loaded, "vertices", np.zeros((0, 3))), dtype=np.float64)
    except Exception as e:  # trimesh raises many types for a damaged file
        raise DatasetError(f"{path}: unreadable PLY model ({type(e).__name__}: {e})") from None
    if vertices.ndim != 2 or vertices.shape[0] == 0 or not np.all(np.isfinite(vertices)):
        raise DatasetError(f"{path}: the model has no (finite) vertices")
    points = vertices[:, :3] / MM_PER_M
    diagonal = float(np.linalg.norm(points.max(axis=0) - points.min(axis=0)))
    if not 0.25 * diagonal <= diameter_m <= 2.0 * diagonal:
        raise DatasetError(
            f"{path}: the vertices span {diagonal * MM_PER_M:.4g} (bounding-box diagonal, read "
            f"as mm) but {MODELS_INFO} gives a diameter of {diameter_m * MM_PER_M:.4g} mm: BOP "
            "models must be in millimetres"
        )
    return points.astype(np.float32)


# --------------------------------------------------------------------------------------------
# Symmetries

#: A listed rotation whose angle is within this share of 2 pi / n is taken as of order n.
_ORDER_TOLERANCE = 0.01


def _exact_order(T: np.ndarray) -> np.ndarray:
    """``T (4, 4)`` (metres) made a transform of exact finite order, where it is one up to the
    rounding of the file: its angle snapped to the nearest ``2 pi / n`` about its own axis, its
    translation that of the same centre of rotation. BOP's files list matrices rounded to a few
    digits (LM's eggbox: a half turn 0.2 deg short, 0.08 mm along its axis), whose powers never
    return to the identity, so closing the set under composition would not end; snapping moves
    each by about that rounding. Returned as is when its angle is not near any ``2 pi / n``."""
    R, t = T[:3, :3], T[:3, 3]
    angle = math.acos(float(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)))
    if angle < 1e-9:
        return T
    n = round(2.0 * math.pi / angle)
    if n < 2 or abs(2.0 * math.pi / angle - n) > _ORDER_TOLERANCE * n:
        return T
    axis = np.linalg.svd(R - np.eye(3))[2][-1]  # the direction R leaves in place
    snapped = [axis_angle_matrix(sign * axis, 2.0 * math.pi / n) for sign in (1.0, -1.0)]
    R_exact = min(snapped, key=lambda M: float(np.abs(M - R).max()))
    centre = np.linalg.lstsq(np.eye(3) - R, t, rcond=None)[0]  # t = (I - R) centre
    out = np.eye(4)
    out[:3, :3], out[:3, 3] = R_exact, (np.eye(3) - R_exact) @ centre
    return out


def _closes(sym: Symmetries) -> SymmetryError | None:
    """None when the discrete transforms of ``sym`` close under composition, else the error."""
    try:
        symmetry_transforms(Symmetries.of(sym.discrete_matrices()), steps=1)
    except SymmetryError as err:
        return err
    return None


def closed_symmetries(sym: Symmetries, where: str) -> Symmetries:
    """``sym`` as listed when its discrete transforms close under composition (what every
    symmetry-aware figure and loss expands), else each made of exact order
    (:func:`_exact_order`); a :class:`DatasetError` naming ``where`` when even that does not
    close."""
    if _closes(sym) is None:
        return sym
    exact = Symmetries.of([_exact_order(T) for T in sym.discrete_matrices()], sym.continuous)
    err = _closes(exact)
    if err is not None:
        raise DatasetError(f"{where}: symmetries_discrete do not form a finite set even with "
                           f"each matrix snapped to an exact turn ({err})")  # fmt: skip
    return exact


def relative_to(root: Path, path: str | os.PathLike) -> Path:
    """``path`` as given if absolute, else under ``root``."""
    p = Path(path)
    return p if p.is_absolute() else root / p
