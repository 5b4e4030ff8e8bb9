"""The generator's BOP copy: a generated dataset (DTTD-Mobile layout) written again in the BOP
layout, for BOP's tools and ``data=bop`` (docs/BOP.md)::

    python -m dttd.data.synthetic --root DIR --bop-root DIR_BOP [...]

What ``export_bop(root, bop_root)`` writes (through :mod:`dttd.data.bop_writer`)::

    bop_root/models/obj_OBJID.ply, models_info.json   the generator's meshes (mm, vertex
                                                      colours), the same symmetries and ids
    bop_root/{train,val,test}/SCENEID/                one scene per generated scene (the
                                                      synthetic splits have one: 000000), image
                                                      id = the frame's position in the split
    bop_root/test_targets_bop19.json                  the test split's annotations with
                                                      visib_fract >= 0.1
    bop_root/dttd_export.json                         the source, its config hash and the map
                                                      BOP frame -> generated frame

Every annotated object of a frame is an annotation, in id order (the order the DTTD-Mobile reader
takes them). The colour JPEGs are copied unchanged, depth is written as it is stored
(``depth_scale`` 1: millimetres), the clean depth goes to ``depth_clean/``; ``mask_visib/`` is
the frame's label, ``mask/`` the object's whole silhouette, ray-cast with nothing else in the
scene. An export of the same dataset that finished is not redone.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from dttd.data.bop_format import frame_id
from dttd.data.bop_writer import BOPInstance, BOPSceneWriter, write_bop_models, write_targets
from dttd.data.checks import DatasetError, read_image
from dttd.data.dttd_mobile import frame_paths, read_meta
from dttd.utils.io import atomic_write_text

from .generate import SPLITS, SyntheticConfig, config_hash
from .objects import build_object_mesh, object_info
from .render import Scene, first_hits

__all__ = ["EXPORT_RECORD", "export_bop"]

EXPORT_RECORD = "dttd_export.json"


def _silhouette(obj_id: int, T: np.ndarray, K: np.ndarray, shape: tuple[int, int],
                margin: int) -> np.ndarray:  # fmt: skip
    """``(H + 2 margin, W + 2 margin)`` bool: the pixels object ``obj_id`` at pose ``T (4, 4)``
    (metres) covers when nothing else is in the scene, on a canvas ``margin`` px larger on
    every side (the camera's principal point moved with it)."""
    H, W = shape[0] + 2 * margin, shape[1] + 2 * margin
    K_canvas = np.array(K, dtype=np.float64)
    K_canvas[:2, 2] += margin
    alone = Scene({obj_id: T}, [], np.zeros(3), np.zeros(3), 0.0)
    owner, _, _ = first_hits(alone, K_canvas, (W, H))
    return (owner == obj_id).reshape(H, W)


def _scenes(frames: list[str]) -> dict[str, list[str]]:
    """The frames of a split list grouped by their scene (``<scene>/data/<n>``), in order."""
    scenes: dict[str, list[str]] = {}
    for frame in frames:
        scenes.setdefault(frame.split("/", 1)[0], []).append(frame)
    return scenes


def _export_frame(root: Path, frame: str, writer: BOPSceneWriter, im_id: int) -> None:
    paths = frame_paths(root, frame)
    meta = read_meta(paths["meta"])
    label = read_image(paths["label"], channels=1)
    depth_m = read_image(paths["depth"], dtype=np.uint16, channels=1) / 1000.0
    clean_m = None
    if paths["depth_clean"].is_file():
        clean_m = read_image(paths["depth_clean"], dtype=np.uint16, channels=1) / 1000.0
    instances = []
    for obj in sorted(meta["objects"]):
        if str(obj) not in meta["object_poses"]:
            continue  # listed without a pose: the DTTD-Mobile reader has no instance either
        T = np.asarray(meta["object_poses"][str(obj)], dtype=np.float64)
        visible = label == obj
        margin = max(label.shape) // 2  # what is out of view counts as hidden, as in BOP
        whole = _silhouette(obj, T, meta["K"], label.shape, margin)
        # the label comes from the same rays, so the silhouette holds it; the OR guards ties
        whole[margin : margin + label.shape[0], margin : margin + label.shape[1]] |= visible
        instances.append(BOPInstance(obj, T[:3, :3], T[:3, 3], visible, whole, margin))
    writer.add_image(im_id, K=meta["K"], depth_m=depth_m, instances=instances,
                     rgb_file=paths["color"], depth_scale=1.0, clean_depth_m=clean_m)  # fmt: skip


def _generated_config(root: Path) -> SyntheticConfig:
    path = root / "generator_config.json"
    try:
        info = json.loads(path.read_text())
    except (OSError, ValueError) as e:
        raise DatasetError(f"{path}: not a generated dataset ({e})") from None
    if not info.get("complete"):
        raise DatasetError(f"{path}: the dataset is not completely generated yet")
    return SyntheticConfig.from_dict(info["config"])


def _already_exported(bop_root: Path, digest: str) -> bool:
    path = bop_root / EXPORT_RECORD
    if not path.is_file():
        return False
    record = json.loads(path.read_text())
    if record.get("config_hash") != digest:
        raise ValueError(f"{path}: this BOP root holds the export of dataset {record.get('config_hash')}, "
                         f"not {digest}; use another --bop-root or delete it")  # fmt: skip
    return bool(record.get("complete"))


def export_bop(
    root: str | os.PathLike,
    bop_root: str | os.PathLike,
    *,
    progress: bool = True,
) -> Path:
    """Write the generated dataset at ``root`` in the BOP layout under ``bop_root``; returns
    ``bop_root``. Raises :class:`~dttd.data.checks.DatasetError` when ``root`` is not a complete
    generated dataset, ``ValueError`` when ``bop_root`` holds another dataset's export."""
    from tqdm import tqdm

    root, bop_root = Path(root), Path(bop_root)
    cfg = _generated_config(root)
    digest = config_hash(cfg)
    if _already_exported(bop_root, digest):
        return bop_root
    bop_root.mkdir(parents=True, exist_ok=True)
    write_bop_models(bop_root, {i: build_object_mesh(i, cfg.texture_style) for i in cfg.object_ids},
                     {i: object_info(i, cfg.texture_style) for i in cfg.object_ids})  # fmt: skip
    splits = {s: _scenes((root / "config" / f"{s}_data_list.txt").read_text().split())
              for s in SPLITS}  # fmt: skip
    frame_map: dict[str, str] = {}
    targets: list[dict] = []
    total = sum(len(f) for scenes in splits.values() for f in scenes.values())
    with tqdm(total=total, desc="BOP export", unit="frame", disable=not progress) as bar:
        for split, scenes in splits.items():
            for scene_id, frames in enumerate(scenes.values()):
                with BOPSceneWriter(bop_root, split, scene_id) as writer:
                    for im_id, frame in enumerate(frames):
                        _export_frame(root, frame, writer, im_id)
                        frame_map[frame_id(split, scene_id, im_id)] = frame
                        bar.update(1)
                if split == "test":
                    targets += writer.visible_targets
    if targets:
        write_targets(bop_root, targets)
    record = {"source": str(root.resolve()), "config_hash": digest, "complete": True,
              "frames": frame_map}  # fmt: skip
    atomic_write_text(bop_root / EXPORT_RECORD, json.dumps(record, indent=1))
    return bop_root
