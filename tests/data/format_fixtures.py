"""Tiny dataset trees in the DTTD-Mobile and YCB-Video layouts, for the loader tests.

Objects are ellipsoids (distinct axes, so a wrong rotation shows) ray-cast exactly: the depth of
every labelled pixel is the z of a point on the posed ellipsoid, so back-projected points lie on
the model surface up to the depth quantisation (1 mm for DTTD-Mobile, 0.1 mm for YCB-Video).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import scipy.io

from dttd.data.dttd_mobile import write_frame, write_object_points, write_objectids, write_split
from dttd.geometry import random_rotation_np

DTTD_K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
YCB_CAM1 = np.array([[1066.778, 0, 312.9869], [0, 1067.487, 241.3109], [0, 0, 1]])
YCB_CAM2 = np.array([[1077.836, 0, 323.7872], [0, 1078.189, 279.6921], [0, 0, 1]])
YCB_FACTOR = 10000.0


def ellipsoid_axes(obj_id: int) -> np.ndarray:
    """Semi-axes (metres) of fixture object ``obj_id`` (1-based): distinct per class."""
    return np.array([0.03 + 0.004 * obj_id, 0.022 + 0.002 * obj_id, 0.015 + 0.001 * obj_id])


def ellipsoid_points(obj_id: int, n: int = 2000, seed: int = 0) -> np.ndarray:
    """``(n, 3)`` points on the surface of fixture object ``obj_id`` (object frame, metres)."""
    v = np.random.default_rng(seed + obj_id).normal(size=(n, 3))
    return v / np.linalg.norm(v, axis=1, keepdims=True) * ellipsoid_axes(obj_id)


def ellipsoid_residual(points_obj: np.ndarray, obj_id: int) -> np.ndarray:
    """Approximate distance (metres) of object-frame points to the ellipsoid surface."""
    a = ellipsoid_axes(obj_id)
    return np.abs(np.linalg.norm(points_obj / a, axis=1) - 1.0) * a.min()


def render(
    shape: tuple[int, int], K: np.ndarray, objects: list[tuple[int, np.ndarray, np.ndarray]]
):
    """Ray-cast ellipsoids. ``objects``: (id, R, t). Returns depth (H,W) metres, label (H,W)."""
    H, W = shape
    v, u = np.mgrid[0:H, 0:W].astype(np.float64)
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], -1)
    depth = np.full((H, W), np.inf)
    label = np.zeros((H, W), np.int64)
    for obj, R, t in objects:
        a = ellipsoid_axes(obj)
        o = (-R.T @ t) / a
        dd = (d @ R) / a  # rows: R^T d
        A = (dd * dd).sum(-1)
        B = dd @ o
        C = o @ o - 1.0
        disc = B * B - A * C
        hit = disc > 0
        s = np.where(hit, (-B - np.sqrt(np.where(hit, disc, 0))) / A, np.inf)
        closer = hit & (s > 0) & (s < depth)
        depth[closer] = s[closer]
        label[closer] = obj
    background = 1.2
    depth = np.where(np.isfinite(depth), depth, background)
    return depth, label


def texture(shape: tuple[int, int], label: np.ndarray, seed: int = 0) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB: a colour per object over a smooth random background."""
    rng = np.random.default_rng(seed)
    H, W = shape
    bg = cv2.resize(rng.integers(0, 255, (8, 8, 3), dtype=np.uint8), (W, H))
    colours = rng.integers(40, 255, (256, 3))
    return np.where(label[..., None] > 0, colours[label % 256], bg).astype(np.uint8)


def random_pose(rng: np.random.Generator, x: float, y: float, z: float):
    return random_rotation_np(rng), np.array([x, y, z])


# --------------------------------------------------------------------------------------------
# DTTD-Mobile


DTTD_NAMES = {1: "mac_cheese_modified", 2: "tomato_can_modified", 3: "tuna_can_modified"}


def write_dttd_tree(
    root: Path,
    *,
    n_frames: int = 3,
    noise: float = 0.0,
    shape: tuple[int, int] = (240, 320),
    seed: int = 0,
) -> Path:
    """A DTTD-Mobile tree: scene ``scene1`` with ``n_frames`` frames of objects 1, 2 and 3
    (3 partly occluding 1 in frame 0), clean depth beside a depth with Gaussian ``noise`` (m).

    Frames 0.. are in the train list, the last frame in the test list.
    """
    rng = np.random.default_rng(seed)
    write_objectids(root, DTTD_NAMES)
    for obj, name in DTTD_NAMES.items():
        write_object_points(root, name, ellipsoid_points(obj))
    frames = []
    for i in range(n_frames):
        objs = [
            (1, *random_pose(rng, -0.05, 0.0, 0.55)),
            (2, *random_pose(rng, 0.07, 0.02, 0.6)),
            (3, *random_pose(rng, -0.03 if i == 0 else 0.0, 0.0 if i == 0 else -0.08, 0.45)),
        ]
        depth, label = render(shape, DTTD_K, objs)
        measured = depth + rng.normal(0, noise, depth.shape) if noise else depth
        frame = f"scene1/data/{i:05d}"
        write_frame(
            root,
            frame,
            rgb=texture(shape, label, seed + i),
            depth_m=measured,
            label=label,
            poses={o: np.vstack([np.hstack([R, t[:, None]]), [0, 0, 0, 1]]) for o, R, t in objs},
            intrinsic=DTTD_K,
            depth_clean_m=depth,
        )
        frames.append(frame)
    write_split(root, "train", frames[:-1] or frames)
    write_split(root, "test", frames[-1:])
    return root


# --------------------------------------------------------------------------------------------
# YCB-Video

YCB_NAMES = ["002_master_chef_can", "003_cracker_box", "024_bowl", "061_foam_brick"]


def _ycb_frame(root: Path, rel: str, K: np.ndarray, objs, seed: int, with_k: bool = True):
    depth, label = render((480, 640), K, objs)
    base = root / rel
    base.parent.mkdir(parents=True, exist_ok=True)
    cv2.imwrite(
        f"{base}-color.png", cv2.cvtColor(texture((480, 640), label, seed), cv2.COLOR_RGB2BGR)
    )
    cv2.imwrite(f"{base}-depth.png", np.round(depth * YCB_FACTOR).astype(np.uint16))
    cv2.imwrite(f"{base}-label.png", label.astype(np.uint8))
    meta = {
        "poses": np.stack([np.hstack([R, t[:, None]]) for _, R, t in objs], axis=2),
        "cls_indexes": np.array([[o] for o, _, _ in objs], dtype=np.float64),
        "factor_depth": np.array([[YCB_FACTOR]]),
    }
    if with_k:
        meta["intrinsic_matrix"] = K
    scipy.io.savemat(f"{base}-meta.mat", meta)
    return label


def write_ycb_tree(root: Path, seed: int = 0) -> Path:
    """A YCB-Video tree: video 0048 (camera 1) frames 1-2, video 0060 (camera 2, no intrinsics
    in meta) frame 1, one ``data_syn`` frame; classes.txt without trailing newline; the keyframe
    list without the ``data/`` prefix, a DenseFusion-style train list with it (plus data_syn);
    PoseCNN results for the keyframes, losing object 3 (024_bowl) in the first keyframe."""
    rng = np.random.default_rng(seed)
    (root / "image_sets").mkdir(parents=True, exist_ok=True)
    (root / "image_sets" / "classes.txt").write_text("\n".join(YCB_NAMES))  # no final newline
    for i, name in enumerate(YCB_NAMES, start=1):
        p = root / "models" / name / "points.xyz"
        p.parent.mkdir(parents=True, exist_ok=True)
        np.savetxt(p, ellipsoid_points(i, 2600), fmt="%.6f")
        p.write_text(p.read_text().rstrip("\n"))  # no final newline either
    labels = {}
    specs = [
        ("data/0048/000001", YCB_CAM1, True),
        ("data/0048/000002", YCB_CAM1, True),
        ("data/0060/000001", YCB_CAM2, False),
        ("data_syn/000001", YCB_CAM1, True),
    ]
    for k, (rel, K, with_k) in enumerate(specs):
        objs = [
            (1, *random_pose(rng, -0.06, 0.0, 0.7)),
            (3, *random_pose(rng, 0.06, 0.03, 0.8)),
            (4, *random_pose(rng, 0.0, -0.07, 0.75)),
        ]
        labels[rel] = _ycb_frame(root, rel, K, objs, seed + k, with_k)
    keyframes = ["0048/000001", "0060/000001"]
    (root / "image_sets" / "keyframe.txt").write_text("\n".join(keyframes) + "\n")
    (root / "train_list.txt").write_text("data/0048/000002\ndata_syn/000001\n")
    out = root / "results_PoseCNN_RSS2018"
    out.mkdir(exist_ok=True)
    for i, kf in enumerate(keyframes):
        lab = labels[f"data/{kf}"].astype(np.float64)
        classes = [1, 4] if i == 0 else [1, 3, 4]
        if i == 0:
            lab[lab == 3] = 0  # the bowl is lost
        rois = []
        for c in classes:
            rr, cc = np.nonzero(lab == c)
            rois.append([0, c, cc.min(), rr.min(), cc.max(), rr.max(), 0.9])
        scipy.io.savemat(out / f"{i:06d}.mat", {"labels": lab, "rois": np.array(rois, float)})
    return root
