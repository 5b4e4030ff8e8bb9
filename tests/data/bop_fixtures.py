"""A tiny BOP tree written the way BOP's own tools lay it out, with plain numpy / cv2 / json /
trimesh: none of the project's writers, so that the reader is checked against the format, not
against itself.

Objects are ellipsoids (ids 1, 2 and 5: a gap, so ``num_classes`` is 5) ray-cast exactly; each
annotation is rendered alone for its whole silhouette, and the nearest surface per pixel decides
the visible masks and the depth.

Splits::

    train/000000/  images 0, 1, 2   rgb .jpg, depth_scale 1.0, objects 1, 2, 5
    test/000001/   image 3          objects 1, 2 and 5 out of view (visib_fract 0)
                   image 7          two instances of object 1 (the first partly out of view:
                                    the less visible one) and object 2
    test/000002/   image 0          object 2 partly hiding object 5, another camera
    (test: rgb .png, depth_scale 0.1 as YCB-V's)
    test_targets_bop19.json         every visible annotation but the second object 1 of image 7
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

SHAPE = (96, 128)
K_MAIN = np.array([[150.0, 0.0, 63.5], [0.0, 150.0, 47.5], [0.0, 0.0, 1.0]])
K_OTHER = np.array([[160.0, 0.0, 60.0], [0.0, 158.0, 50.0], [0.0, 0.0, 1.0]])
OBJECT_IDS = (1, 2, 5)
BACKGROUND_M = 1.2


def axes_m(obj_id: int) -> np.ndarray:
    """Semi-axes (metres) of ellipsoid ``obj_id``: distinct per object and per axis."""
    return np.array([0.03 + 0.004 * obj_id, 0.022 + 0.002 * obj_id, 0.015 + 0.001 * obj_id])


def on_surface_residual(points_obj: np.ndarray, obj_id: int) -> np.ndarray:
    """Approximate distance (metres) of object-frame points to ellipsoid ``obj_id``."""
    a = axes_m(obj_id)
    return np.abs(np.linalg.norm(points_obj / a, axis=1) - 1.0) * a.min()


def raycast(obj_id: int, R: np.ndarray, t: np.ndarray, K: np.ndarray, margin: int = 0):
    """``(H + 2 margin, W + 2 margin)`` z (metres) of the ellipsoid's first hit per pixel
    centre, ``inf`` = miss; ``margin`` px beyond every side of the image."""
    H, W = SHAPE
    v, u = np.mgrid[-margin : H + margin, -margin : W + margin].astype(np.float64)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    a = axes_m(obj_id)
    o, dd = (-R.T @ t) / a, (d @ R) / a  # the ray in the unit sphere's frame
    A, B, C = (dd * dd).sum(-1), dd @ o, o @ o - 1.0
    disc = B * B - A * C
    s = np.where(disc > 0, (-B - np.sqrt(np.maximum(disc, 0))) / A, np.inf)
    return np.where(s > 0, s, np.inf)  # z = s, as the ray's z component is 1


MARGIN = 64  # BOP counts px_count_all on a canvas beyond the image: out of view = hidden


@dataclass
class Annotation:
    obj_id: int
    R: np.ndarray
    t_m: np.ndarray
    mask: np.ndarray = field(repr=False)  # whole silhouette within the image
    mask_visib: np.ndarray = field(repr=False)
    px_count_all: int  # whole silhouette, out of view included


@dataclass
class Image:
    split: str
    scene_id: int
    im_id: int
    K: np.ndarray
    depth_scale: float
    depth_m: np.ndarray = field(repr=False)
    annotations: list[Annotation]


def _render(specs, K):
    """Annotations and the depth (metres) of ``specs`` [(obj_id, R, t)]."""
    alone = [raycast(obj, R, t, K) for obj, R, t in specs]
    nearest = np.min(np.stack(alone), axis=0)
    anns = [Annotation(obj, R, t, np.isfinite(z), np.isfinite(z) & (z == nearest),
                       int(np.isfinite(raycast(obj, R, t, K, MARGIN)).sum()))
            for (obj, R, t), z in zip(specs, alone)]  # fmt: skip
    return anns, np.where(np.isfinite(nearest), nearest, BACKGROUND_M)


def _pose(rng, x, y, z):
    return Rotation.random(random_state=rng.integers(1 << 31)).as_matrix(), np.array([x, y, z])


def _images(seed: int) -> list[Image]:
    rng = np.random.default_rng(seed)
    out = []
    for im_id in range(3):
        specs = [(1, *_pose(rng, -0.06, 0.0, 0.5)), (2, *_pose(rng, 0.06, 0.02, 0.55)),
                 (5, *_pose(rng, 0.0, -0.06, 0.45))]  # fmt: skip
        anns, depth = _render(specs, K_MAIN)
        out.append(Image("train", 0, im_id, K_MAIN, 1.0, depth, anns))
    scenes = [
        (1, 3, K_MAIN, [(1, *_pose(rng, -0.05, 0.0, 0.5)), (2, *_pose(rng, 0.06, 0.01, 0.6)),
                        (5, *_pose(rng, 1.0, 0.0, 0.5))]),
        (1, 7, K_MAIN, [(1, *_pose(rng, 0.2, -0.13, 0.5)), (1, *_pose(rng, 0.0, 0.0, 0.45)),
                        (2, *_pose(rng, -0.08, 0.04, 0.6))]),
        (2, 0, K_OTHER, [(2, *_pose(rng, -0.03, 0.0, 0.5)), (5, *_pose(rng, 0.02, 0.01, 0.6))]),
    ]  # fmt: skip
    for scene_id, im_id, K, specs in scenes:
        anns, depth = _render(specs, K)
        out.append(Image("test", scene_id, im_id, K, 0.1, depth, anns))
    return out


def _bbox(mask: np.ndarray) -> list[int]:
    ys, xs = np.nonzero(mask)
    if ys.size == 0:
        return [-1, -1, -1, -1]
    return [
        int(xs.min()),
        int(ys.min()),
        int(xs.max() - xs.min() + 1),
        int(ys.max() - ys.min() + 1),
    ]


def _colour(image: Image, seed: int) -> np.ndarray:
    """``(H, W, 3)`` BGR: a smooth random background, a flat colour per annotation."""
    rng = np.random.default_rng(seed)
    H, W = SHAPE
    bgr = cv2.resize(rng.integers(0, 255, (6, 8, 3), dtype=np.uint8), (W, H))
    for ann in image.annotations:
        bgr[ann.mask_visib] = rng.integers(40, 255, 3)
    return bgr


def _write_json(path: Path, data) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(data, indent=2))


def _write_models(root: Path) -> None:
    info = {}
    for obj in OBJECT_IDS:
        a_mm = axes_m(obj) * 1000.0
        mesh = trimesh.creation.icosphere(subdivisions=3)
        mesh.apply_scale(a_mm)  # per-axis scale: an ellipsoid in millimetres
        (root / "models").mkdir(parents=True, exist_ok=True)
        mesh.export(root / "models" / f"obj_{obj:06d}.ply")
        lo, hi = mesh.vertices.min(axis=0), mesh.vertices.max(axis=0)
        info[str(obj)] = {"diameter": float(2 * a_mm.max()),
                          **{f"min_{c}": float(lo[i]) for i, c in enumerate("xyz")},
                          **{f"size_{c}": float(hi[i] - lo[i]) for i, c in enumerate("xyz")}}  # fmt: skip
    # a half turn about an axis 5 mm off the origin (BOP's translations are in mm)
    half_turn_z_mm = [-1, 0, 0, 10.0, 0, -1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1]
    info["2"]["symmetries_discrete"] = [half_turn_z_mm]
    info["5"]["symmetries_continuous"] = [{"axis": [0, 0, 1], "offset": [0, 0, 5.0]}]
    _write_json(root / "models" / "models_info.json", info)


def _write_scene(root: Path, images: list[Image], seed: int) -> None:
    first = images[0]
    scene = root / first.split / f"{first.scene_id:06d}"
    camera, gt, gt_info = {}, {}, {}
    ext = ".jpg" if first.split == "train" else ".png"
    for image in images:
        name = f"{image.im_id:06d}"
        (scene / "rgb").mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(scene / "rgb" / f"{name}{ext}"), _colour(image, seed + image.im_id))
        depth_units = np.round(image.depth_m * 1000.0 / image.depth_scale).astype(np.uint16)
        (scene / "depth").mkdir(exist_ok=True)
        cv2.imwrite(str(scene / "depth" / f"{name}.png"), depth_units)
        camera[str(image.im_id)] = {"cam_K": image.K.reshape(-1).tolist(),
                                    "depth_scale": image.depth_scale}  # fmt: skip
        gt[str(image.im_id)], gt_info[str(image.im_id)] = [], []
        for k, ann in enumerate(image.annotations):
            for folder, mask in (("mask", ann.mask), ("mask_visib", ann.mask_visib)):
                (scene / folder).mkdir(exist_ok=True)
                cv2.imwrite(
                    str(scene / folder / f"{name}_{k:06d}.png"), mask.astype(np.uint8) * 255
                )
            gt[str(image.im_id)].append({"cam_R_m2c": ann.R.reshape(-1).tolist(),
                                         "cam_t_m2c": (ann.t_m * 1000.0).tolist(),
                                         "obj_id": ann.obj_id})  # fmt: skip
            n_all, n_visib = ann.px_count_all, int(ann.mask_visib.sum())
            gt_info[str(image.im_id)].append({
                "bbox_obj": _bbox(ann.mask), "bbox_visib": _bbox(ann.mask_visib),
                "px_count_all": n_all, "px_count_valid": int((ann.mask & (depth_units > 0)).sum()),
                "px_count_visib": n_visib, "visib_fract": n_visib / n_all if n_all else 0.0,
            })  # fmt: skip
    _write_json(scene / "scene_camera.json", camera)
    _write_json(scene / "scene_gt.json", gt)
    _write_json(scene / "scene_gt_info.json", gt_info)


def _targets(images: list[Image]) -> list[dict]:
    out = []
    for image in images:
        if image.split != "test":
            continue
        counts: dict[int, int] = {}
        for ann in image.annotations:
            if ann.mask_visib.mean() > 0:
                counts[ann.obj_id] = counts.get(ann.obj_id, 0) + 1
        if image.im_id == 7:
            counts[1] -= 1  # one of the two: the reader must pick the more visible, second one
        out += [{"im_id": image.im_id, "inst_count": n, "obj_id": obj,
                 "scene_id": image.scene_id} for obj, n in sorted(counts.items())]  # fmt: skip
    return out


def write_bop_tree(root: Path, seed: int = 0) -> list[Image]:
    """Write the tree (module docstring) under ``root``; returns what was written."""
    images = _images(seed)
    _write_models(root)
    by_scene: dict[tuple[str, int], list[Image]] = {}
    for image in images:
        by_scene.setdefault((image.split, image.scene_id), []).append(image)
    for scene_images in by_scene.values():
        _write_scene(root, scene_images, seed)
    _write_json(root / "test_targets_bop19.json", _targets(images))
    return images
