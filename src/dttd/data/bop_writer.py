"""Writing the BOP layout (:mod:`dttd.data.bop_format` describes it): object models, one scene at
a time, and a targets file, so that BOP's own tools (and :class:`~dttd.data.bop.BOPDataset`)
read what this project generates.

Units: the arguments are in metres (poses, model vertices, depth) like everywhere else in the
project; the files get BOP's millimetres. Depth is written as uint16 with ``depth_scale`` mm per
unit (1.0: the value is millimetres, as the DTTD-Mobile layout stores it).

A scene's JSON files are written when it is closed, each atomically, ``scene_gt.json`` last.
"""

from __future__ import annotations

import json
import os
import shutil
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import trimesh
from trimesh.visual import ColorVisuals

from dttd.data.bop_format import (
    CLEAN_DEPTH_DIR,
    DEFAULT_TARGETS,
    MM_PER_M,
    MODELS_INFO,
    depth_path,
    mask_path,
    mask_visib_path,
    model_path,
    scene_dir_name,
)
from dttd.symmetry import ObjectInfo, write_models_info
from dttd.utils.io import atomic_write_text, temporary_path

__all__ = ["BOPInstance", "BOPSceneWriter", "write_bop_models", "write_targets"]

#: BOP 2019's visibility threshold: an annotation is a target when at least this share of its
#: silhouette is visible.
TARGET_MIN_VISIB_FRACT = 0.1


@dataclass(frozen=True)
class BOPInstance:
    """One annotation of an image.

    ``obj_id`` as in BOP (1-based); ``R (3, 3)``, ``t (3,)`` metres, model to camera;
    ``mask_visib (H, W)`` bool, the visible pixels; ``mask (H + 2 margin, W + 2 margin)`` bool,
    the whole silhouette as if nothing occluded it, on a canvas reaching ``margin`` px beyond
    every side of the image: BOP's ``visib_fract`` counts the part out of view as hidden.
    """

    obj_id: int
    R: np.ndarray
    t: np.ndarray
    mask_visib: np.ndarray
    mask: np.ndarray
    margin: int = 0

    def mask_in_image(self) -> np.ndarray:
        """``(H, W)`` bool: the whole silhouette within the image (BOP's ``mask/``)."""
        m = self.margin
        return self.mask[m : self.mask.shape[0] - m, m : self.mask.shape[1] - m]


def _write_image(path: Path, image: np.ndarray) -> None:
    """An atomic ``cv2.imwrite`` (a reader never sees half a PNG)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    if not cv2.imwrite(str(tmp), image):
        raise OSError(f"could not write image {tmp}")
    os.replace(tmp, path)


def _to_units(depth_m: np.ndarray, depth_scale: float) -> np.ndarray:
    """``(H, W)`` metres (0 or non-finite = no measurement) -> uint16 units of ``depth_scale`` mm."""
    d = np.where(np.isfinite(depth_m) & (depth_m > 0), depth_m, 0.0)
    return np.clip(np.round(d * MM_PER_M / depth_scale), 0, 65535).astype(np.uint16)


def _bbox(mask: np.ndarray, offset: int = 0) -> list[int]:
    """BOP's ``[x, y, width, height]`` of a mask's pixels, the mask's origin at ``(-offset,
    -offset)`` of the image; ``[-1, -1, -1, -1]`` when empty."""
    rows, cols = np.flatnonzero(mask.any(axis=1)), np.flatnonzero(mask.any(axis=0))
    if rows.size == 0:
        return [-1, -1, -1, -1]
    return [int(cols[0]) - offset, int(rows[0]) - offset, int(cols[-1] - cols[0] + 1),
            int(rows[-1] - rows[0] + 1)]  # fmt: skip


def _gt_info(inst: BOPInstance, depth_valid: np.ndarray) -> dict:
    """The ``scene_gt_info.json`` entry of one annotation (``px_count_all`` and ``bbox_obj``
    over the whole silhouette, out of view included, as BOP counts them)."""
    count_all = int(inst.mask.sum())
    count_visib = int(inst.mask_visib.sum())
    return {
        "bbox_obj": _bbox(inst.mask, inst.margin),
        "bbox_visib": _bbox(inst.mask_visib),
        "px_count_all": count_all,
        "px_count_valid": int((inst.mask_in_image() & depth_valid).sum()),
        "px_count_visib": count_visib,
        "visib_fract": count_visib / count_all if count_all else 0.0,
    }


class BOPSceneWriter:
    """Writes one scene, ``bop_root/<split>/<scene_id:06d>/``, image by image.

    Use as a context manager (or call :meth:`close`): the scene's JSON files are written on
    close. ``visible_targets`` collects, for :func:`write_targets`, the annotations that BOP
    2019 would test (``visib_fract >= 0.1``).
    """

    def __init__(self, bop_root: str | os.PathLike, split: str, scene_id: int) -> None:
        self.scene_id = int(scene_id)
        self.dir = Path(bop_root) / split / scene_dir_name(scene_id)
        self.dir.mkdir(parents=True, exist_ok=True)
        self.camera: dict[str, dict] = {}
        self.gt: dict[str, list[dict]] = {}
        self.gt_info: dict[str, list[dict]] = {}
        self.visible_targets: list[dict] = []

    def __enter__(self) -> BOPSceneWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is None:
            self.close()

    def add_image(
        self,
        im_id: int,
        *,
        K: np.ndarray,
        depth_m: np.ndarray,
        instances: Sequence[BOPInstance],
        rgb: np.ndarray | None = None,
        rgb_file: str | os.PathLike | None = None,
        depth_scale: float = 1.0,
        clean_depth_m: np.ndarray | None = None,
    ) -> None:
        """Write image ``im_id``'s files and keep its annotations for :meth:`close`.

        Args:
            K: ``(3, 3)`` camera matrix (pixels).
            depth_m: ``(H, W)`` metres, 0 = no measurement; stored in units of ``depth_scale``
                mm (values beyond 65535 units are clipped).
            instances: the annotations, in the order their masks are numbered.
            rgb: ``(H, W, 3)`` uint8 RGB, written as ``rgb/IMID.png``; or ``rgb_file``: an
                existing PNG or JPEG copied byte for byte (no re-encoding).
            clean_depth_m: optional noise-free depth (metres), ``depth_clean/IMID.png``.
        """
        if (rgb is None) == (rgb_file is None):
            raise ValueError("add_image: give exactly one of rgb and rgb_file")
        H, W = depth_m.shape
        for inst in instances:
            if inst.mask_visib.shape != (H, W) or inst.mask_in_image().shape != (H, W):
                raise ValueError(f"image {im_id}: masks of object {inst.obj_id} do not fit the "
                                 f"{H}x{W} image (margin {inst.margin})")  # fmt: skip
        self._write_colour(im_id, rgb, rgb_file)
        depth = _to_units(depth_m, depth_scale)
        _write_image(depth_path(self.dir, im_id), depth)
        if clean_depth_m is not None:
            clean = _to_units(clean_depth_m, depth_scale)
            _write_image(self.dir / CLEAN_DEPTH_DIR / f"{im_id:06d}.png", clean)
        gt, info = [], []
        for k, inst in enumerate(instances):
            _write_image(
                mask_visib_path(self.dir, im_id, k), inst.mask_visib.astype(np.uint8) * 255
            )
            _write_image(mask_path(self.dir, im_id, k), inst.mask_in_image().astype(np.uint8) * 255)
            gt.append({
                "cam_R_m2c": [float(x) for x in np.asarray(inst.R, np.float64).reshape(-1)],
                "cam_t_m2c": [float(x) * MM_PER_M for x in np.asarray(inst.t, np.float64)],
                "obj_id": int(inst.obj_id),
            })  # fmt: skip
            info.append(_gt_info(inst, depth > 0))
        key = str(int(im_id))
        self.camera[key] = {"cam_K": [float(x) for x in np.asarray(K, np.float64).reshape(-1)],
                            "depth_scale": float(depth_scale)}  # fmt: skip
        self.gt[key], self.gt_info[key] = gt, info
        self._collect_targets(int(im_id), gt, info)

    def _write_colour(self, im_id: int, rgb: np.ndarray | None, rgb_file) -> None:
        if rgb is not None:
            _write_image(
                self.dir / "rgb" / f"{im_id:06d}.png", cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR)
            )
            return
        source = Path(rgb_file)
        suffix = ".jpg" if source.suffix.lower() in (".jpg", ".jpeg") else ".png"
        target = self.dir / "rgb" / f"{im_id:06d}{suffix}"
        target.parent.mkdir(parents=True, exist_ok=True)
        tmp = temporary_path(target)
        shutil.copyfile(source, tmp)
        os.replace(tmp, target)

    def _collect_targets(self, im_id: int, gt: list[dict], info: list[dict]) -> None:
        counts: dict[int, int] = {}
        for g, i in zip(gt, info):
            if i["visib_fract"] >= TARGET_MIN_VISIB_FRACT:
                counts[g["obj_id"]] = counts.get(g["obj_id"], 0) + 1
        self.visible_targets += [
            {"im_id": im_id, "inst_count": n, "obj_id": obj, "scene_id": self.scene_id}
            for obj, n in sorted(counts.items())
        ]

    def close(self) -> None:
        """Write ``scene_camera.json``, ``scene_gt_info.json`` and, last, ``scene_gt.json``."""
        for name, data in (("scene_camera", self.camera), ("scene_gt_info", self.gt_info),
                           ("scene_gt", self.gt)):  # fmt: skip
            ordered = {k: data[k] for k in sorted(data, key=int)}
            atomic_write_text(self.dir / f"{name}.json", json.dumps(ordered, indent=1))


def write_bop_models(
    bop_root: str | os.PathLike,
    meshes: Mapping[int, trimesh.Trimesh],
    infos: Mapping[int, ObjectInfo],
) -> Path:
    """Write ``models/obj_OBJID.ply`` (millimetres) and ``models/models_info.json``.

    ``meshes``: BOP object id -> ``trimesh.Trimesh`` in metres (its colours are kept, as vertex
    colours: what BOP's renderers read); ``infos``: their diameters and symmetries
    (:class:`~dttd.symmetry.ObjectInfo`; the shape symmetries and family go under this
    project's own keys, which BOP tools ignore). Returns the ``models_info.json`` path.
    """
    root = Path(bop_root)
    vertices = {}
    for obj_id, mesh in meshes.items():
        if not isinstance(mesh.visual, ColorVisuals):
            raise ValueError(f"object {obj_id}: a mesh with vertex or face colours is needed, "
                             f"got {type(mesh.visual).__name__}")  # fmt: skip
        mm = mesh.copy()
        colours = np.asarray(mesh.visual.vertex_colors)  # face colours, averaged per vertex
        mm.visual = ColorVisuals(mm, vertex_colors=colours)
        mm.apply_scale(MM_PER_M)
        path = model_path(root, obj_id)
        path.parent.mkdir(parents=True, exist_ok=True)
        tmp = temporary_path(path)
        mm.export(tmp, file_type="ply")
        os.replace(tmp, path)
        vertices[obj_id] = np.asarray(mesh.vertices, dtype=np.float64)
    return write_models_info(root / MODELS_INFO, {i: infos[i] for i in meshes}, vertices)


def write_targets(
    bop_root: str | os.PathLike, targets: Sequence[dict], name: str = DEFAULT_TARGETS
) -> Path:
    """Write a targets file (a list of ``{im_id, inst_count, obj_id, scene_id}``, sorted)."""
    ordered = sorted(targets, key=lambda t: (t["scene_id"], t["im_id"], t["obj_id"]))
    return atomic_write_text(Path(bop_root) / name, json.dumps(ordered, indent=1))
