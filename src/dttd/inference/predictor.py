"""A trained pose network as a function of arrays: RGB, depth, masks and intrinsics in, poses out.

``PosePredictor.from_checkpoint(path)`` rebuilds the network from the checkpoint's own config
(:func:`dttd.checkpoint.load_module`: ``weights_only``, foreign or mismatched files refused);
``PosePredictor.from_onnx(path)`` runs an exported file (:mod:`dttd.inference.export`) with
onnxruntime. Both prepare a frame with the training pipeline's own functions
(:func:`~dttd.data.transforms.instance_crop`, :func:`~dttd.data.transforms.network_inputs`,
:func:`~dttd.data.transforms.normalize_rgb`), so a frame is seen exactly as the test split sees
it, and send every object of the frame through one batched forward.

Object ids are the label values of the data the model was trained on (1-based: class index + 1
in DTTD-Mobile, YCB-Video and the synthetic data); a name from the checkpoint's class list works
too.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dttd.checkpoint import load_trained
from dttd.data.transforms import instance_crop, label_ids, network_inputs, normalize_rgb
from dttd.inference.runners import PredictorError, Runner, onnx_runner, torch_runner

__all__ = ["ObjectPose", "PosePredictor", "PredictorError"]

#: A depth whose median (under the masks) lies outside these bounds is in the wrong unit.
MAX_MEDIAN_DEPTH_M = 20.0
MIN_MEDIAN_DEPTH_M = 0.05


@dataclass(frozen=True)
class ObjectPose:
    """The prediction for one object of a frame.

    ``pose (4, 4)`` float64 object -> camera (metres), or None when there is no pose, with
    ``reason`` saying why; ``confidence`` the network's confidence of the selected point (None
    without a pose); ``num_valid_points`` the object's mask pixels with a depth measurement.
    """

    object_id: int
    name: str
    pose: np.ndarray | None
    confidence: float | None
    num_valid_points: int
    reason: str | None = None

    @property
    def ok(self) -> bool:
        return self.pose is not None

    @property
    def R(self) -> np.ndarray | None:
        """``(3, 3)`` rotation, object -> camera, or None."""
        return None if self.pose is None else self.pose[:3, :3]

    @property
    def t(self) -> np.ndarray | None:
        """``(3,)`` translation, metres, or None."""
        return None if self.pose is None else self.pose[:3, 3]

    def to_dict(self) -> dict[str, Any]:
        """JSON-able form (``poses.json`` of ``src/eval.py frames_dir=...``)."""
        out: dict[str, Any] = {"id": self.object_id, "name": self.name}
        out["num_valid_points"] = self.num_valid_points
        if self.pose is None:
            out["skipped"] = self.reason
            return out
        out.update(
            R=self.pose[:3, :3].tolist(),
            t=self.pose[:3, 3].tolist(),
            pose=self.pose.tolist(),
            confidence=self.confidence,
        )
        return out


class PosePredictor:
    """Poses of the masked objects of one RGB-D frame (module docstring).

    Args:
        runner: the network with its pose selection (see :data:`Runner`).
        class_names: 0-based class index -> name, the classes the network was trained on.
        num_points: N points sampled per object (the network's).
        crop_size: S, side of the resized colour crop (the training data's).
        min_valid_pixels: objects with fewer mask pixels that have depth get no pose.
        seed: seeds the point sampling: object ``i`` of any frame samples with
            ``numpy.random.default_rng([seed, i])``, so the same frame gives the same poses.
        backend: a label for messages (``"torch"``, ``"onnxruntime"``).
    """

    def __init__(
        self,
        runner: Runner,
        *,
        class_names: Mapping[int, str],
        num_points: int,
        crop_size: int,
        min_valid_pixels: int = 50,
        seed: int = 0,
        backend: str = "torch",
    ):
        self.runner = runner
        self.class_names = {int(k): str(v) for k, v in class_names.items()}
        self.num_points, self.crop_size = int(num_points), int(crop_size)
        self.min_valid_pixels, self.seed = max(1, int(min_valid_pixels)), int(seed)
        self.backend = backend
        self._ids_by_name = {name: k + 1 for k, name in self.class_names.items()}

    # ------------------------------------------------------------------ construction
    @classmethod
    def from_checkpoint(
        cls, path: str | Path, device: str | torch.device = "cpu", seed: int | None = None
    ) -> PosePredictor:
        """The network of a training checkpoint, in eval mode on ``device``."""
        module, settings = load_trained(path)
        return cls.from_module(module, settings, device, seed)

    @classmethod
    def from_module(
        cls,
        module: Any,
        settings: Mapping[str, Any],
        device: str | torch.device = "cpu",
        seed: int | None = None,
    ) -> PosePredictor:
        """A built :class:`~dttd.lit.module.DTTDLitModule` with loaded weights, and its
        :func:`dttd.checkpoint.input_settings`."""
        device = torch.device(device)
        net = module.net.to(device).eval()
        return cls(
            torch_runner(net, device),
            class_names=settings["class_names"],
            num_points=settings["num_points"],
            crop_size=settings["crop_size"],
            min_valid_pixels=settings["min_valid_pixels"],
            seed=settings["seed"] if seed is None else seed,
            backend=f"torch ({device})",
        )

    @classmethod
    def from_onnx(
        cls, path: str | os.PathLike, providers: list[str] | None = None, seed: int | None = None
    ) -> PosePredictor:
        """An ONNX file written by ``python -m dttd.export`` (its input settings and class names
        are in its metadata), run by onnxruntime."""
        runner, settings = onnx_runner(path, providers)
        return cls(
            runner,
            class_names=settings["class_names"],
            num_points=settings["num_points"],
            crop_size=settings["crop_size"],
            min_valid_pixels=settings["min_valid_pixels"],
            seed=settings["seed"] if seed is None else seed,
            backend="onnxruntime",
        )

    # ------------------------------------------------------------------ prediction
    def __call__(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        masks: Mapping[int, np.ndarray] | Mapping[str, np.ndarray] | np.ndarray,
        K: np.ndarray,
        *,
        depth_scale: float = 1000.0,
        rng: np.random.Generator | None = None,
    ) -> dict[int, ObjectPose]:
        """Predict the pose of every object of one frame.

        Args:
            rgb: ``(H, W, 3)`` uint8, RGB order.
            depth: ``(H, W)``: uint16 in units of ``1/depth_scale`` m (millimetres by default),
                or float metres; 0 (and NaN) = no measurement.
            masks: ``{object id or name: (H, W) bool}``, or an ``(H, W)`` integer label image
                (0 = background, every other value an object id).
            K: ``(3, 3)`` intrinsics of the full-resolution image.
            depth_scale: uint16 depth units per metre (1000: mm; YCB-Video's 10000).
            rng: sample every object's points from this generator, in mask order, instead of
                the per-object seeded ones (to reproduce a dataset's sampling exactly).
        Returns:
            ``{object id: ObjectPose}`` in mask order; objects with too few valid pixels come
            back with ``pose=None`` and the reason.
        """
        rgb, depth_m, K = self._check_frame(rgb, depth, K, depth_scale)
        mask_by_id = self._masks(masks, rgb.shape[:2])
        has_depth = (depth_m > 0) & np.isfinite(depth_m)  # (H, W): pixels with a measurement
        self._check_depth_unit(depth, depth_m, has_depth, mask_by_id)
        results: dict[int, ObjectPose] = {}
        inputs: list[tuple[int, int, tuple[np.ndarray, np.ndarray, np.ndarray]]] = []
        for obj, mask in mask_by_id.items():
            n_valid = int(np.count_nonzero(mask & has_depth))
            if n_valid < self.min_valid_pixels:
                results[obj] = ObjectPose(
                    obj, self.class_names[obj - 1], None, None, n_valid,
                    reason=f"{n_valid} mask pixels with depth, fewer than the "
                    f"{self.min_valid_pixels} the model needs (min_valid_pixels)",
                )  # fmt: skip
                continue
            sampler = rng if rng is not None else np.random.default_rng([self.seed, obj])
            crop = instance_crop(rgb, depth_m, mask)
            inputs.append(
                (obj, n_valid, network_inputs(crop, K, self.num_points, self.crop_size, sampler))
            )
        if inputs:
            batch = (
                np.stack([normalize_rgb(resized) for _, _, (_, _, resized) in inputs]),
                np.stack([pts for _, _, (pts, _, _) in inputs]),
                np.stack([choose for _, _, (_, choose, _) in inputs]),
                np.asarray([obj - 1 for obj, _, _ in inputs], dtype=np.int64),
            )
            R, t, conf = self.runner(*batch)
            for i, (obj, n_valid, _) in enumerate(inputs):
                pose = np.eye(4)
                pose[:3, :3], pose[:3, 3] = R[i], t[i]
                results[obj] = ObjectPose(
                    obj, self.class_names[obj - 1], pose, float(conf[i]), n_valid
                )
        return {obj: results[obj] for obj in mask_by_id}  # mask order

    # ------------------------------------------------------------------ checks
    def _check_frame(self, rgb, depth, K, depth_scale):
        rgb, depth = np.asarray(rgb), np.asarray(depth)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise PredictorError(f"rgb must be (H, W, 3) uint8, got {rgb.dtype} {rgb.shape}")
        if depth.ndim == 3 and depth.shape[2] == 1:
            depth = depth[..., 0]
        if depth.shape != rgb.shape[:2]:
            raise PredictorError(
                f"depth must be (H, W) = {rgb.shape[:2]} like rgb, got {depth.shape}"
            )
        if depth.dtype == np.uint16:
            if not depth_scale > 0:
                raise PredictorError(
                    f"depth_scale must be > 0 (units per metre), got {depth_scale}"
                )
            depth_m = depth.astype(np.float32) / float(depth_scale)
        elif np.issubdtype(depth.dtype, np.floating):
            depth_m = depth.astype(np.float32)
        else:
            raise PredictorError(
                f"depth must be uint16 (1/depth_scale m) or float (metres), got {depth.dtype}"
            )
        K = np.asarray(K, dtype=np.float64)
        if K.shape != (3, 3) or not np.isfinite(K).all() or not (K[0, 0] > 0 and K[1, 1] > 0):
            raise PredictorError(
                f"K must be a finite 3x3 intrinsic matrix with positive focal lengths "
                f"K[0, 0], K[1, 1], got {K.tolist() if K.size <= 16 else K.shape}"
            )
        return np.ascontiguousarray(rgb), depth_m, K

    def _masks(self, masks, shape: tuple[int, ...]) -> dict[int, np.ndarray]:
        if isinstance(masks, np.ndarray):
            if masks.shape != shape or not np.issubdtype(masks.dtype, np.integer):
                raise PredictorError(
                    f"masks as a label image must be an integer (H, W) = {shape} array, got "
                    f"{masks.dtype} {masks.shape}"
                )
            masks = {obj: masks == obj for obj in label_ids(masks)}
        elif not isinstance(masks, Mapping):
            raise PredictorError(
                "masks must be {object id: (H, W) bool mask} or an (H, W) integer label image, "
                f"got {type(masks).__name__}"
            )
        out: dict[int, np.ndarray] = {}
        for key, mask in masks.items():
            obj = self._object_id(key)
            mask = np.asarray(mask)
            if mask.shape != shape:
                raise PredictorError(f"masks[{key!r}] has shape {mask.shape}, the frame is {shape}")
            if mask.dtype != np.bool_:
                if not np.issubdtype(mask.dtype, np.integer) or not np.isin(mask, (0, 1)).all():
                    raise PredictorError(f"masks[{key!r}] must be bool (or 0/1), got {mask.dtype}")
                mask = mask.astype(bool)
            if obj in out:
                raise PredictorError(f"masks: object {obj} given twice ({key!r})")
            out[obj] = mask
        return out

    def _object_id(self, key: int | str) -> int:
        if isinstance(key, str):
            if key not in self._ids_by_name:
                raise PredictorError(
                    f"masks: unknown object name {key!r}; the model knows "
                    f"{sorted(self._ids_by_name)}"
                )
            return self._ids_by_name[key]
        obj = int(key)
        if obj - 1 not in self.class_names:
            raise PredictorError(
                f"masks: object id {obj} is not one the model was trained on (ids 1.."
                f"{len(self.class_names)}: class index + 1)"
            )
        return obj

    @staticmethod
    def _check_depth_unit(
        raw: np.ndarray, depth_m: np.ndarray, has_depth: np.ndarray, masks: Mapping
    ) -> None:
        if not masks:
            return
        under = np.logical_or.reduce(list(masks.values()))
        d = depth_m[under & has_depth]
        if d.size == 0:
            return
        median = float(np.median(d))
        if np.asarray(raw).dtype == np.uint16 and median < MIN_MEDIAN_DEPTH_M:
            raise PredictorError(
                f"depth: the median under the masks is {median:.4g} m as uint16 read with "
                f"depth_scale; uint16 depth is 1/depth_scale m (millimetres by default): was it "
                "metres or centimetres cast to uint16?"
            )
        if median > MAX_MEDIAN_DEPTH_M:
            raise PredictorError(
                f"depth: the median under the masks is {median:.4g} m; float depth must be in "
                "metres (millimetres given as float? divide by 1000, or pass uint16)"
            )
