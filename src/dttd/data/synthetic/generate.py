"""Synthetic dataset generation in the DTTD-Mobile layout: config, hashing, parallel frames.

``generate_dataset(root, cfg)`` writes (through ``dttd.data.dttd_mobile``'s writer)::

    root/data/synthetic_{train,val,test}/data/<00000>_{color.jpg,depth.png,label.png,meta.json,
                                                       depth_clean.png,confidence.png}
    root/objects/<name>/points.xyz, textured.ply
    root/config/{train,val,test}_data_list.txt, objectids.csv
    root/generator_config.json     the full config, its hash, the generator version

Every frame is seeded from ``(seed, split, index)`` alone, so the bytes written do not depend on
the worker count or on the other splits' sizes. Re-running skips frames whose meta file exists
(the writer renames it into place last), so an interrupted run resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import multiprocessing as mp
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dttd.data.dttd_mobile import (
    frame_is_complete,
    frame_paths,
    write_frame,
    write_models_info_file,
    write_object_points,
    write_objectids,
    write_split,
)
from dttd.utils.io import atomic_path, atomic_write_text, remove_temporaries

from .lidar_noise import LidarNoiseConfig, apply_lidar_noise
from .objects import OBJECTS, TEXTURE_STYLES, build_object_mesh, object_info, sample_cad_points
from .render import (
    IPHONE_FOCAL_RATIO,
    RESTING_POSES,
    TableLayout,
    camera_intrinsics,
    check_range,
    render_scene,
    sample_scene,
)

__all__ = [
    "GENERATOR_VERSION",
    "SPLITS",
    "SyntheticConfig",
    "config_hash",
    "dataset_is_complete",
    "frame_id",
    "frame_ids",
    "frame_noise",
    "generate_dataset",
    "generate_frame",
]

# 1.1: objects/models_info.json (symmetries, diameters, families); the optional camera roll.
GENERATOR_VERSION = "1.1"
SPLITS = ("train", "val", "test")


@dataclass
class SyntheticConfig:
    """Everything that determines a synthetic dataset (sizes in pixels, lengths in metres)."""

    num_train_frames: int = 1500
    num_val_frames: int = 150
    num_test_frames: int = 120
    width: int = 320
    height: int = 240
    objects_per_frame: tuple[int, int] = (3, 6)  # (min, max) distinct objects per frame
    object_ids: tuple[int, ...] = tuple(sorted(OBJECTS))
    seed: int = 0
    num_cad_points: int = 2600  # points.xyz size (the releases have ~2,600 per object)
    table_probability: float = 0.6  # otherwise objects float in front of the room's walls
    resting_pose: str = "any_face"  # on tables: "any_face" down or "upright" (RESTING_POSES)
    texture_style: str = "repeating"  # object prints: "repeating" or "distinct" (TEXTURE_STYLES)
    camera_roll_deg: float = 0.0  # tabletop frames: camera rolled by up to this (uniform +-)
    # Tabletop frames: the camera's elevation above the table (deg) and distance (m), each a
    # (min, max) range; table_back_margin_m: the table ends this far behind the farthest object
    # (null: a large table centred under them). render.TableLayout.
    camera_elevation_deg: tuple[float, float] = (25.0, 65.0)
    camera_distance_m: tuple[float, float] = (0.45, 0.95)
    table_back_margin_m: tuple[float, float] | None = None
    marker_standing_probability: float = 0.0  # tabletop markers stand on their end, else lie
    focal_ratio: float = IPHONE_FOCAL_RATIO  # fx = fy = focal_ratio * width
    image_noise_std: float = 3.0  # RGB sensor noise, 0..255 scale
    blur_probability: float = 0.3
    jpeg_quality: int = 95
    # Objects covering less of the image are left out of the meta and their label pixels set to
    # 0, so label and meta always agree; 0 lists every object with at least one pixel.
    min_visible_fraction: float = 0.0
    lidar: LidarNoiseConfig = field(default_factory=LidarNoiseConfig)
    # Training frames draw their noise strength uniformly from this (min, max) range, one per
    # frame (null: every frame at lidar.strength); validation and test keep lidar.strength, so
    # a model trained on a mix of noise levels is scored at one known level.
    train_strength_range: tuple[float, float] | None = None

    def __post_init__(self) -> None:
        per_frame = tuple(int(x) for x in self.objects_per_frame)
        self.object_ids = tuple(int(x) for x in self.object_ids)
        if isinstance(self.lidar, dict):
            self.lidar = _from_dict(LidarNoiseConfig, self.lidar, "lidar")
        lo, hi = per_frame if len(per_frame) == 2 else (0, -1)
        if not 1 <= lo <= hi:
            raise ValueError(f"objects_per_frame must be (min, max) with 1 <= min <= max, got "
                             f"{per_frame}")  # fmt: skip
        self.objects_per_frame = (lo, hi)
        for name in ("camera_elevation_deg", "camera_distance_m", "table_back_margin_m"):
            if getattr(self, name) is not None:  # only the margin may be null
                setattr(self, name, check_range(getattr(self, name), f"SyntheticConfig.{name}"))
        if self.train_strength_range is not None:
            self.train_strength_range = check_range(
                self.train_strength_range, "SyntheticConfig.train_strength_range"
            )
        self.table_layout()  # the remaining checks (elevation <= 90 deg, the probability)
        unknown = sorted(set(self.object_ids) - set(OBJECTS))
        if unknown or not self.object_ids:
            raise ValueError(f"object_ids: unknown ids {unknown}; known {sorted(OBJECTS)}")
        if self.texture_style not in TEXTURE_STYLES:
            raise ValueError(f"texture_style must be one of {list(TEXTURE_STYLES)}, got "
                             f"{self.texture_style!r}")  # fmt: skip
        if self.resting_pose not in RESTING_POSES:
            raise ValueError(f"resting_pose must be one of {list(RESTING_POSES)}, got "
                             f"{self.resting_pose!r}")  # fmt: skip
        if not 0.0 <= self.camera_roll_deg <= 180.0:
            raise ValueError(f"camera_roll_deg must be in [0, 180], got {self.camera_roll_deg}")
        if not 0.0 <= self.table_probability <= 1.0:
            raise ValueError(f"table_probability must be in [0, 1], got {self.table_probability}")
        if min(self.width, self.height) < 8:
            raise ValueError(f"image size {self.width}x{self.height} is too small")
        if min(self.num_train_frames, self.num_val_frames, self.num_test_frames) < 0:
            raise ValueError("frame counts must be >= 0")

    def table_layout(self) -> TableLayout:
        """Where the camera of a tabletop frame is (``render.TableLayout``)."""
        return TableLayout(self.camera_elevation_deg, self.camera_distance_m,
                           self.table_back_margin_m, self.marker_standing_probability)  # fmt: skip

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> SyntheticConfig:
        """Build from a plain (e.g. Hydra/OmegaConf-converted) dict; unknown keys raise."""
        return _from_dict(cls, dict(d), "SyntheticConfig")

    def to_dict(self) -> dict[str, Any]:
        """Plain JSON-able dict (tuples as lists) that ``from_dict`` reads back."""
        return json.loads(json.dumps(dataclasses.asdict(self)))

    def num_frames(self, split: str) -> int:
        return {"train": self.num_train_frames, "val": self.num_val_frames,
                "test": self.num_test_frames}[split]  # fmt: skip


def _from_dict(cls, d: dict, where: str):
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(d) - names)
    if unknown:
        raise ValueError(f"{where}: unknown keys {unknown}; valid keys are {sorted(names)}")
    return cls(**d)


#: Fields added after generator version 1.1. Their defaults leave a frame's bytes as 1.1 wrote
#: them, so at the default they stay out of the hash and existing datasets keep their names.
_LATER_FIELDS = (
    "camera_elevation_deg",
    "camera_distance_m",
    "table_back_margin_m",
    "marker_standing_probability",
    "train_strength_range",
)
_LATER_LIDAR_FIELDS = ("hole_specular_prob",)


def config_hash(cfg: SyntheticConfig) -> str:
    """Stable 16-hex-digit digest of the config and the generator version."""
    d, defaults = cfg.to_dict(), SyntheticConfig().to_dict()
    for here, default, names in ((d, defaults, _LATER_FIELDS),
                                 (d["lidar"], defaults["lidar"], _LATER_LIDAR_FIELDS)):  # fmt: skip
        for name in names:
            if here[name] == default[name]:
                del here[name]
    blob = json.dumps({"config": d, "version": GENERATOR_VERSION}, sort_keys=True)
    return hashlib.sha256(blob.encode()).hexdigest()[:16]


def frame_id(split: str, index: int) -> str:
    """Frame id of frame ``index`` of ``split``, e.g. ``synthetic_test/data/00000``."""
    return f"synthetic_{split}/data/{index:05d}"


def frame_ids(cfg: SyntheticConfig, split: str) -> list[str]:
    """Frame ids of ``split`` in order."""
    return [frame_id(split, i) for i in range(cfg.num_frames(split))]


def frame_noise(cfg: SyntheticConfig, split: str, index: int) -> LidarNoiseConfig:
    """The noise settings of one frame: ``cfg.lidar``, with a strength of its own for a training
    frame when ``cfg.train_strength_range`` is set (drawn from a generator of its own, so the
    scene is the one a fixed strength would render)."""
    if split != "train" or cfg.train_strength_range is None:
        return cfg.lidar
    lo, hi = cfg.train_strength_range
    strength = float(
        np.random.default_rng([cfg.seed, SPLITS.index(split), index, 1]).uniform(lo, hi)
    )
    return dataclasses.replace(cfg.lidar, strength=strength)


def generate_frame(root: str | os.PathLike, cfg: SyntheticConfig, split: str, index: int) -> int:
    """Render, degrade and write one frame; returns the number of objects listed in its meta."""
    rng = np.random.default_rng([cfg.seed, SPLITS.index(split), index])
    size = (cfg.width, cfg.height)
    K = camera_intrinsics(cfg.width, cfg.height, cfg.focal_ratio)
    scene = sample_scene(rng, K, size, list(cfg.object_ids), cfg.objects_per_frame,
                         cfg.table_probability, cfg.resting_pose, cfg.camera_roll_deg,
                         cfg.table_layout())  # fmt: skip
    r = render_scene(scene, K, size, rng, cfg.image_noise_std, cfg.blur_probability,
                     cfg.texture_style)  # fmt: skip
    noisy = apply_lidar_noise(r.depth, frame_noise(cfg, split, index), rng, albedo=r.albedo,
                              cos_incidence=r.cos_incidence, gloss=r.gloss)  # fmt: skip
    min_pixels = cfg.min_visible_fraction * cfg.width * cfg.height
    ids, counts = np.unique(r.label[r.label > 0], return_counts=True)
    visible = {int(i) for i, c in zip(ids, counts) if c >= max(min_pixels, 1)}
    poses = {i: T for i, T in scene.poses.items() if i in visible}
    label = np.where(np.isin(r.label, sorted(visible)), r.label, 0).astype(np.uint16)
    write_frame(
        root, frame_id(split, index),
        rgb=r.rgb, depth_m=noisy.depth, label=label, poses=poses, intrinsic=K,
        depth_clean_m=r.depth, confidence=noisy.confidence, jpeg_quality=cfg.jpeg_quality,
    )  # fmt: skip
    return len(poses)


def _write_objects(root: Path, cfg: SyntheticConfig) -> None:
    points = {}
    for obj_id in cfg.object_ids:
        name = OBJECTS[obj_id].name
        points[obj_id] = sample_cad_points(obj_id, cfg.num_cad_points)
        write_object_points(root, name, points[obj_id])
        mesh_path = root / "objects" / name / "textured.ply"
        with atomic_path(mesh_path) as tmp:
            build_object_mesh(obj_id, cfg.texture_style).export(tmp)
    infos = {i: object_info(i, cfg.texture_style) for i in cfg.object_ids}
    write_models_info_file(root, infos, points)
    write_objectids(root, {i: OBJECTS[i].name for i in cfg.object_ids})


def _remove_partial_files(root: Path, frames: list[str]) -> None:
    """Delete leftovers of interrupted writes (temporary files) of incomplete frames."""
    for frame in frames:
        if frame_is_complete(root, frame):
            continue
        for path in frame_paths(root, frame).values():
            remove_temporaries(path)


def dataset_is_complete(root: str | os.PathLike, cfg: SyntheticConfig) -> bool:
    """True when ``root`` holds the finished dataset of ``cfg`` (same config hash, every frame,
    object and split file present): ``generate_dataset`` then returns without writing."""
    root = Path(root)
    info_path = root / "generator_config.json"
    if not info_path.is_file():
        return False
    info = json.loads(info_path.read_text())
    if not info.get("complete") or info.get("config_hash") != config_hash(cfg):
        return False
    objects_ok = all((root / "objects" / OBJECTS[i].name / "points.xyz").is_file()
                     for i in cfg.object_ids)  # fmt: skip
    splits_ok = all((root / "config" / f"{s}_data_list.txt").is_file() for s in SPLITS)
    return (
        objects_ok
        and splits_ok
        and all(frame_is_complete(root, f) for s in SPLITS for f in frame_ids(cfg, s))
    )


def _check_root(root: Path, digest: str) -> None:
    path = root / "generator_config.json"
    if path.is_file():
        old = json.loads(path.read_text()).get("config_hash")
        if old != digest:
            raise ValueError(
                f"{path}: this root holds a synthetic dataset with config hash {old}, not "
                f"{digest}; use another root or delete it to regenerate"
            )


def _write_generator_config(root: Path, cfg: SyntheticConfig, complete: bool) -> None:
    info = {"generator_version": GENERATOR_VERSION, "config_hash": config_hash(cfg),
            "complete": complete, "config": cfg.to_dict()}  # fmt: skip
    atomic_write_text(root / "generator_config.json", json.dumps(info, indent=1, sort_keys=True))


def _worker(args: tuple) -> int:
    root, cfg, split, index = args
    return generate_frame(root, cfg, split, index)


def generate_dataset(
    root: str | os.PathLike, cfg: SyntheticConfig, *, workers: int = 2, progress: bool = True
) -> Path:
    """Generate (or finish generating) the dataset ``cfg`` under ``root``; returns ``root``.

    Raises ``ValueError`` when ``root`` already holds a dataset of another config.
    """
    root = Path(root)
    root.mkdir(parents=True, exist_ok=True)
    digest = config_hash(cfg)
    _check_root(root, digest)
    if dataset_is_complete(root, cfg):
        return root
    _write_generator_config(root, cfg, complete=False)
    _write_objects(root, cfg)
    todo = []
    for split in SPLITS:
        frames = frame_ids(cfg, split)
        _remove_partial_files(root, frames)
        todo += [(str(root), cfg, split, i) for i, f in enumerate(frames)
                 if not frame_is_complete(root, f)]  # fmt: skip
    bar = _progress(len(todo), progress)
    if workers <= 1 or len(todo) <= 1:
        for job in todo:
            _worker(job)
            bar.update(1)
    else:
        # fork: workers inherit the imported modules (fast start); every frame seeds itself.
        method = "fork" if "fork" in mp.get_all_start_methods() else "spawn"
        with mp.get_context(method).Pool(workers) as pool:
            for _ in pool.imap_unordered(_worker, todo, chunksize=4):
                bar.update(1)
    bar.close()
    for split in SPLITS:
        write_split(root, split, frame_ids(cfg, split))
    _write_generator_config(root, cfg, complete=True)
    return root


def _progress(total: int, enabled: bool):
    from tqdm import tqdm

    return tqdm(total=total, desc="synthetic frames", unit="frame", disable=not enabled)
