"""BOP reader: ``BOPDataset`` over the object instances of one split of any BOP-format dataset.

The layout and its readers are in :mod:`dttd.data.bop_format`; docs/BOP.md says how to use it.
A split is a directory of scenes (``root/test/000048/...``); frame ids are
``"SPLIT/SCENEID/IMID"`` (:func:`~dttd.data.bop_format.parse_frame` splits one). Class index =
BOP ``obj_id - 1``; ``num_classes`` = the largest id in ``models/models_info.json``; class names
are ``obj_OBJID``.

Units: millimetres (poses, depth after ``depth_scale``, models, symmetries) become metres where
the files are read, once.

What is left out, counted in ``dataset.skipped`` (reason -> count, logged when the index is
built), as BOP's own tools do: annotations without a visible pixel (``not_visible``: BOP keeps
fully occluded or out-of-view objects in ``scene_gt.json`` with ``visib_fract`` 0), with fewer
than ``min_valid_pixels`` pixels of ``mask & depth > 0`` (``too_few_valid_pixels``) and, with a
targets file, the annotations it does not ask for (``not_a_target``). A *target* that is not
visible enough is not left out: it stays as a ``valid=False`` sample that the metrics count as a
failure, as BOP counts a target without an estimate (``lost_detections`` counts them). Every
other fault (a missing ``scene_camera.json``, an image without its depth, a mask of another
size, an object id without a model, a ``depth_scale`` of 0, ...) raises
:class:`~dttd.data.checks.DatasetError` naming the file.
"""

from __future__ import annotations

import dataclasses
import functools
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch

from dttd.data.bop_format import (
    DEFAULT_TARGETS,
    MODELS_INFO,
    Camera,
    GtInfo,
    GtInstance,
    clean_depth_path,
    closed_symmetries,
    depth_path,
    find_image,
    frame_id,
    mask_visib_path,
    model_path,
    parse_frame,
    read_model_points,
    read_scene_camera,
    read_scene_gt,
    read_scene_gt_info,
    read_targets,
    relative_to,
    scene_dir_name,
)
from dttd.data.checks import (
    DatasetError,
    check_depth_units,
    check_frame_depth_units,
    check_pose,
    check_raw_depth_units,
    image_header,
    read_image,
)
from dttd.data.instances import DatasetOptions, InstanceDataset, InstanceRecord, resolve_symmetric
from dttd.data.object_info import listed_symmetric
from dttd.data.transforms import CropData, crop_box, depth_add, mask_bbox
from dttd.symmetry import ObjectInfo, SymmetryError, read_models_info

__all__ = ["BOPDataset", "parse_frame"]


@dataclass(frozen=True)
class _Scene:
    """One scene directory's annotations, read once when the dataset is built."""

    dir: Path
    camera_file: Path
    gt_file: Path
    camera: dict[int, Camera]
    gt: dict[int, list[GtInstance]]
    info: dict[int, list[GtInfo]] | None  # None: the scene has no scene_gt_info.json


@functools.lru_cache(maxsize=64)
def _cached_points(path: str, mtime_ns: int, diameter_m: float) -> np.ndarray:
    """Model vertices (metres), read once per process per file version: the train, val and test
    datasets of a run read each PLY once (callers copy)."""
    return read_model_points(Path(path), diameter_m)


class BOPDataset(InstanceDataset):
    """Object instances of one split of a BOP dataset, as samples.

    Args:
        root: the dataset root (``models/`` and the split directories below it).
        split: the split directory, relative to ``root`` (``"test"``, ``"train_pbr"``, ...).
        targets_file: a BOP targets file (``test_targets_bop19.json`` style), absolute or
            relative to ``root``: only the instances it lists are used (for each image and
            object the ``inst_count`` most visible annotations); ``"auto"``:
            ``root/test_targets_bop19.json`` where it exists; ``None`` or ``"none"``: every
            annotation.
        options, keyword arguments: the options every format shares
            (:class:`~dttd.data.instances.DatasetOptions`). The default ``symmetric_classes``
            are the objects with symmetries in ``models_info.json``.

    ``eval_model_points`` are the vertices of ``models_eval/obj_OBJID.ply`` where the dataset
    has it (BOP's resampled models, what its scores use), else of ``models/``;
    ``model_files`` maps each class to its ``models/`` mesh. ``depth_add`` is measured against
    ``depth_clean/`` where a scene has it (this project's synthetic data), NaN otherwise.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        split: str | os.PathLike,
        *,
        targets_file: str | os.PathLike | None = None,
        options: DatasetOptions | None = None,
        **option_overrides: Any,
    ) -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise DatasetError(f"{self.root}: BOP root is not a directory")
        self._set_options(DatasetOptions.of(options, **option_overrides))
        self.split_dir = relative_to(self.root, split)
        if not self.split_dir.is_dir():
            raise DatasetError(f"{self.split_dir}: BOP split directory is missing")
        self.split_name = self._split_name(split)
        self.objects_file = self.root / MODELS_INFO
        infos = self._read_objects()
        self.class_names = {i - 1: f"obj_{i:06d}" for i in infos}
        self.num_classes = max(infos)
        self.model_files = {i - 1: model_path(self.root, i) for i in infos}
        self.eval_model_points = {i - 1: torch.from_numpy(self._points(i, infos[i].diameter))
                                  for i in infos}  # fmt: skip
        self.object_info_source = (self.objects_file, [])
        self._object_info = {i - 1: self._closed(i, info) for i, info in infos.items()}
        default = listed_symmetric(self.objects_file, self.class_names)
        self.symmetric_classes = resolve_symmetric(
            self.options.symmetric_classes,
            [self.class_names[c] for c in default],
            self.class_names,
        )
        self.targets_path = self._targets_path(targets_file)
        self.targets = None if self.targets_path is None else read_targets(self.targets_path)
        self._scenes = self._load_scenes()
        self.frames = self._list_frames()
        # their times key the index cache, so an edited annotation is re-indexed
        scene_files = [p for s in self._scenes.values()
                       for p in (s.camera_file, s.gt_file, s.dir / "scene_gt_info.json")
                       if p.is_file()]  # fmt: skip
        extra = [self.objects_file, *scene_files]
        self._build(self.split_dir, extra + ([self.targets_path] if self.targets_path else []))

    # -- objects ------------------------------------------------------------------------------

    def _split_name(self, split: str | os.PathLike) -> str:
        try:
            return self.split_dir.resolve().relative_to(self.root.resolve()).as_posix()
        except ValueError:
            raise DatasetError(f"{self.split_dir}: the split {split!s} is not inside the BOP "
                               f"root {self.root}") from None  # fmt: skip

    def _targets_path(self, targets_file: str | os.PathLike | None) -> Path | None:
        if targets_file is None or str(targets_file) == "none":
            return None
        if str(targets_file) == "auto":
            path = self.root / DEFAULT_TARGETS
            return path if path.is_file() else None
        return relative_to(self.root, targets_file)

    def _read_objects(self) -> dict[int, ObjectInfo]:
        """``models_info.json`` (it defines the objects), each with its ``models/`` PLY."""
        if not self.objects_file.is_file():
            raise DatasetError(f"{self.objects_file}: models_info.json is missing (BOP's "
                               "bop_toolkit scripts/calc_model_info.py writes it)")  # fmt: skip
        try:
            infos = read_models_info(self.objects_file)
        except SymmetryError as err:
            raise DatasetError(str(err)) from None
        bad = sorted(i for i in infos if i < 1)
        if not infos or bad:
            raise DatasetError(f"{self.objects_file}: needs objects with ids >= 1, got "
                               f"{sorted(infos)}")  # fmt: skip
        for i in infos:
            if not model_path(self.root, i).is_file():
                raise DatasetError(f"{model_path(self.root, i)}: model of object {i} (listed in "
                                   f"{self.objects_file}) is missing")  # fmt: skip
        return dict(sorted(infos.items()))

    def _closed(self, obj_id: int, info: ObjectInfo) -> ObjectInfo:
        where = f"{self.objects_file} (object {obj_id})"
        return dataclasses.replace(info, appearance=closed_symmetries(info.appearance, where),
                                   shape=closed_symmetries(info.shape, where))  # fmt: skip

    @property
    def object_info(self) -> dict[int, ObjectInfo]:
        """``{class index: ObjectInfo}`` from ``models_info.json`` (read when the dataset is
        built, each discrete symmetry of exact order: :func:`~dttd.data.bop_format.
        closed_symmetries`)."""
        return self._object_info

    def _points(self, obj_id: int, diameter_m: float) -> np.ndarray:
        path = model_path(self.root, obj_id, "models_eval")
        if not path.is_file():
            path = model_path(self.root, obj_id)
        return _cached_points(str(path), path.stat().st_mtime_ns, diameter_m).copy()

    # -- scenes and frames --------------------------------------------------------------------

    def _scene_dirs(self) -> dict[int, Path]:
        dirs = {int(p.name): p for p in self.split_dir.iterdir()
                if p.is_dir() and p.name.isdigit()}  # fmt: skip
        if not dirs:
            raise DatasetError(f"{self.split_dir}: no scene directories (000000, 000001, ...) "
                               "in this BOP split")  # fmt: skip
        return dict(sorted(dirs.items()))

    def _load_scenes(self) -> dict[int, _Scene]:
        dirs = self._scene_dirs()
        wanted = sorted(dirs) if self.targets is None else sorted({s for s, _ in self.targets})
        scenes = {}
        for scene_id in wanted:
            if scene_id not in dirs:
                raise DatasetError(
                    f"{self.targets_path}: lists scene {scene_id}, but "
                    f"{self.split_dir / scene_dir_name(scene_id)} is not a scene of split "
                    f"{self.split_name!r} (is the targets file another split's?)"
                )
            scenes[scene_id] = self._load_scene(dirs[scene_id])
        return scenes

    @staticmethod
    def _load_scene(scene_dir: Path) -> _Scene:
        camera_file, gt_file = scene_dir / "scene_camera.json", scene_dir / "scene_gt.json"
        if not camera_file.is_file():
            raise DatasetError(f"{camera_file}: scene_camera.json is missing (the camera and "
                               "depth_scale of every image)")  # fmt: skip
        if not gt_file.is_file():
            raise DatasetError(f"{gt_file}: scene_gt.json is missing (the poses, needed for "
                               "training and evaluation)")  # fmt: skip
        gt = read_scene_gt(gt_file)
        info_file = scene_dir / "scene_gt_info.json"
        info = read_scene_gt_info(info_file, gt) if info_file.is_file() else None
        return _Scene(scene_dir, camera_file, gt_file, read_scene_camera(camera_file), gt, info)

    def _list_frames(self) -> list[str]:
        """Every annotated image of the split (or the targets' images), in (scene, image) order;
        each must have its camera."""
        if self.targets is None:
            keys = [(s, i) for s, scene in self._scenes.items() for i in sorted(scene.gt)]
        else:
            keys = sorted(self.targets)
        frames = []
        for scene_id, im_id in keys:
            scene = self._scenes[scene_id]
            if im_id not in scene.gt:
                raise DatasetError(f"{self.targets_path}: lists image {im_id} of scene "
                                   f"{scene_id}, which {scene.gt_file} does not annotate")  # fmt: skip
            if im_id not in scene.camera:
                raise DatasetError(f"{scene.camera_file}: no camera for image {im_id} "
                                   f"(annotated in {scene.gt_file.name})")  # fmt: skip
            frames.append(frame_id(self.split_name, scene_id, im_id))
        return frames

    def _index_key_parts(self) -> dict:
        return {"min_valid_pixels": self.min_valid_pixels, "targets": str(self.targets_path)}

    def _frame_location(self, frame: str) -> Path:
        _, scene_id, _ = parse_frame(frame)
        return self._scenes[scene_id].dir

    def _frame_files(self, frame: str) -> list[Path]:
        _, scene_id, im_id = parse_frame(frame)
        scene = self._scenes[scene_id]
        image = find_image(scene.dir, im_id)
        masks = [mask_visib_path(scene.dir, im_id, k) for k in range(len(scene.gt[im_id]))]
        files = [depth_path(scene.dir, im_id), clean_depth_path(scene.dir, im_id), *masks]
        return files + ([image] if image is not None else [])

    # -- index --------------------------------------------------------------------------------

    def _image_and_depth(self, scene: _Scene, im_id: int) -> tuple[Path, Path, np.ndarray]:
        """The image path, the depth path and the raw depth ``(H, W)`` uint16."""
        image = find_image(scene.dir, im_id)
        if image is None:
            raise DatasetError(f"{scene.dir / 'rgb' / f'{im_id:06d}.png'}: image {im_id} is "
                               "missing (nor .jpg, nor in gray/)")  # fmt: skip
        depth_file = depth_path(scene.dir, im_id)
        if not depth_file.is_file():
            raise DatasetError(f"{depth_file}: depth image is missing (the image {image} has "
                               "no depth; this reader needs RGB-D)")  # fmt: skip
        depth = read_image(depth_file, dtype=np.uint16, channels=1)
        h, w, channels = image_header(image)
        if (h, w) != depth.shape:
            raise DatasetError(f"{image}: image is {h}x{w} but its depth {depth_file} is "
                               f"{depth.shape[0]}x{depth.shape[1]}")  # fmt: skip
        if image.parent.name == "rgb" and channels not in (3, 4):
            raise DatasetError(f"{image}: expected an RGB image, got {channels} channel(s)")
        return image, depth_file, depth

    def _read_mask(self, scene: _Scene, im_id: int, k: int, shape: tuple[int, ...]) -> np.ndarray:
        path = mask_visib_path(scene.dir, im_id, k)
        mask = read_image(path, channels=1)
        if mask.shape != shape:
            raise DatasetError(f"{path}: mask is {mask.shape[0]}x{mask.shape[1]} but the depth "
                               f"{depth_path(scene.dir, im_id)} is {shape[0]}x{shape[1]}")  # fmt: skip
        return mask > 0

    def _targeted(self, scene_id: int, im_id: int, visibility: list[float]) -> set[int]:
        """Indices of the annotations the targets ask for: for each object its ``inst_count``
        most visible ones (BOP matches estimates to the most visible instances)."""
        instances = self._scenes[scene_id].gt[im_id]
        wanted = None if self.targets is None else self.targets[(scene_id, im_id)]
        if wanted is None:
            return set(range(len(instances)))
        chosen: set[int] = set()
        for obj, count in wanted.items():
            of_obj = [k for k, g in enumerate(instances) if g.obj_id == obj]
            if len(of_obj) < count:
                raise DatasetError(
                    f"{self.targets_path}: asks for {count} instance(s) of object {obj} in scene "
                    f"{scene_id} image {im_id}, {self._scenes[scene_id].gt_file} has "
                    f"{len(of_obj)}"
                )
            chosen |= set(sorted(of_obj, key=lambda k: -visibility[k])[:count])
        return chosen

    def _clean_depth(self, scene: _Scene, im_id: int, shape: tuple[int, ...]) -> np.ndarray | None:
        """The noise-free depth (metres) of ``depth_clean/``, where the scene has one."""
        path = clean_depth_path(scene.dir, im_id)
        if not path.is_file():
            return None
        clean = read_image(path, dtype=np.uint16, channels=1)
        if clean.shape != shape:
            raise DatasetError(f"{path}: size {clean.shape} differs from the depth's {shape}")
        return _metres(clean, scene.camera[im_id].depth_scale)

    def _index_frame(self, position: int, frame: str) -> tuple[list[InstanceRecord], dict]:
        _, scene_id, im_id = parse_frame(frame)
        scene = self._scenes[scene_id]
        camera, instances = scene.camera[im_id], scene.gt[im_id]
        image, depth_file, depth = self._image_and_depth(scene, im_id)
        depth_m = _metres(depth, camera.depth_scale)
        clean_m = self._clean_depth(scene, im_id, depth.shape)
        for k, g in enumerate(instances):
            self._check_annotation(scene, im_id, k, g)
        masks: dict[int, np.ndarray] = {}  # each read once, when first needed

        def mask_of(k: int) -> np.ndarray:
            if k not in masks:
                masks[k] = self._read_mask(scene, im_id, k, depth.shape)
            return masks[k]

        if scene.info is not None:
            visibility = [info.visib_fract for info in scene.info[im_id]]
        else:
            visibility = [float(mask_of(k).sum()) for k in range(len(instances))]
        targeted = self._targeted(scene_id, im_id, visibility)
        records: list[InstanceRecord] = []
        skipped: dict[str, int] = {}
        ratios: list[tuple[float, float] | None] = []

        def unusable(reason: str, common: dict, n_valid: int = 0) -> None:
            if self.targets is None:
                skipped[reason] = skipped.get(reason, 0) + 1
            else:  # a target stays, as a failure: BOP scores a target without an estimate
                records.append(InstanceRecord(box=(0, 0, 0, 0), n_valid=n_valid, valid=False,
                                              **common))  # fmt: skip

        for k, g in enumerate(instances):
            if k not in targeted:
                skipped["not_a_target"] = skipped.get("not_a_target", 0) + 1
                continue
            common = {"frame": frame, "obj_id": g.obj_id - 1, "R": g.R.tolist(),
                      "t": g.t.tolist(), "K": camera.K.tolist(),
                      "extra": {"gt_index": k, "image": image.relative_to(self.root).as_posix(),
                                "depth_scale": camera.depth_scale}}  # fmt: skip
            hidden = scene.info is not None and scene.info[im_id][k].px_count_visib <= 0
            if hidden or not mask_of(k).any():
                unusable("not_visible", common)
                continue
            tight = mask_bbox(mask_of(k))
            win = np.s_[tight[0] : tight[1], tight[2] : tight[3]]
            m, d_m = mask_of(k)[win], depth_m[win]
            n_valid = int(np.count_nonzero(m & (d_m > 0)))
            if n_valid < max(1, self.min_valid_pixels):
                unusable("too_few_valid_pixels", common, n_valid)
                continue
            where = f"{depth_file} (annotation {k}, object {g.obj_id})"
            ratios.append(check_depth_units(d_m, m, float(g.t[2]), where, pose_file=scene.gt_file))
            da = float("nan") if clean_m is None else depth_add(d_m, clean_m[win], m)
            records.append(InstanceRecord(box=crop_box(tight, *depth.shape), n_valid=n_valid,
                                          depth_add=da, **common))  # fmt: skip
        check_frame_depth_units(ratios, f"{depth_file} (poses in {scene.gt_file})")
        # after the per-object checks (they say more), for frames where none applied
        check_raw_depth_units(depth_m * 1000.0, depth_file, "mm after depth_scale")
        return records, skipped

    def _check_annotation(self, scene: _Scene, im_id: int, k: int, g: GtInstance) -> None:
        where = f"{scene.gt_file}: image {im_id}, annotation {k}"
        if g.obj_id - 1 not in self.class_names:
            raise DatasetError(f"{where}: object id {g.obj_id} has no model: "
                               f"{self.objects_file} does not list it (nor is there a "
                               f"{model_path(self.root, g.obj_id).name} to go with it)")  # fmt: skip
        check_pose(g.R, g.t, where)
        if g.t[2] <= 0:
            raise DatasetError(f"{where}: object behind the camera (cam_t_m2c z = "
                               f"{g.t[2] * 1000.0:.4g} mm)")  # fmt: skip

    # -- crops --------------------------------------------------------------------------------

    def frame_depth(self, frame: str) -> np.ndarray:
        """``(H, W)`` float32 depth of the whole image ``frame``, metres (0 = no measurement)."""
        _, scene_id, im_id = parse_frame(frame)
        scene = self._scenes[scene_id]
        depth = read_image(depth_path(scene.dir, im_id), dtype=np.uint16, channels=1)
        return _metres(depth, scene.camera[im_id].depth_scale)

    def _read_crop(self, rec: InstanceRecord) -> CropData:
        assert rec.extra is not None  # _index_frame gives every record its extra
        _, scene_id, im_id = parse_frame(rec.frame)
        scene_dir = self._scenes[scene_id].dir
        image = self.root / rec.extra["image"]
        rgb = _read_rgb(image)
        depth_file = depth_path(scene_dir, im_id)
        depth = read_image(depth_file, dtype=np.uint16, channels=1)
        mask_file = mask_visib_path(scene_dir, im_id, rec.extra["gt_index"])
        mask = read_image(mask_file, channels=1)
        if rgb.shape[:2] != depth.shape or mask.shape != depth.shape:
            raise DatasetError(f"{image}: image {rgb.shape[:2]}, depth {depth.shape} "
                               f"({depth_file.name}) and mask {mask.shape} ({mask_file.name}) "
                               "sizes differ")  # fmt: skip
        r0, r1, c0, c1 = rec.box
        return CropData(
            rgb=np.ascontiguousarray(rgb[r0:r1, c0:c1]),
            depth_m=_metres(depth[r0:r1, c0:c1], rec.extra["depth_scale"]),
            mask=mask[r0:r1, c0:c1] > 0,
            box=rec.box,
        )


def _metres(depth: np.ndarray, depth_scale: float) -> np.ndarray:
    """Raw BOP depth ``(H, W)`` uint16 -> float32 metres (value * depth_scale mm). One expression
    for the index and the crops; with ``depth_scale`` 1 it is bit for bit the DTTD-Mobile
    reader's ``value / 1000``."""
    return depth.astype(np.float32) * np.float32(depth_scale) / np.float32(1000.0)


def _read_rgb(path: Path) -> np.ndarray:
    """``(H, W, 3)`` uint8 RGB; a gray image (``gray/``) is repeated over the three channels."""
    if path.parent.name != "gray":
        return read_image(path, dtype=np.uint8, channels=3)
    img = read_image(path, dtype=np.uint8)
    if img.ndim == 2:
        return np.repeat(img[:, :, None], 3, axis=2)
    return cv2.cvtColor(img[:, :, :3], cv2.COLOR_BGR2RGB)
