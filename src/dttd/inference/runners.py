"""How a :class:`~dttd.inference.PosePredictor` runs its network: a :data:`Runner` of numpy
arrays, over torch (:func:`torch_runner`) or onnxruntime (:func:`onnx_runner`, on a file written
by ``python -m dttd.export``, whose metadata carries the predictor's settings)."""

from __future__ import annotations

import json
import os
from collections.abc import Callable, Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

__all__ = [
    "INPUT_NAMES",
    "OUTPUT_NAMES",
    "PredictorError",
    "Runner",
    "onnx_runner",
    "settings_from_json",
    "settings_json",
    "torch_runner",
]

#: The exported graph's inputs and outputs (:mod:`dttd.inference.export`).
INPUT_NAMES = ("rgb", "points", "choose", "obj_id")
OUTPUT_NAMES = ("R", "t", "conf")

#: ``runner(rgb (B,3,S,S) f32, points (B,N,3) f32, choose (B,N) i64, obj_id (B,) i64)`` ->
#: ``R (B,3,3), t (B,3) m, conf (B,)`` as numpy arrays.
Runner = Callable[[np.ndarray, np.ndarray, np.ndarray, np.ndarray], tuple[np.ndarray, ...]]


class PredictorError(ValueError):
    """Bad input to :class:`PosePredictor`; the message names the argument."""


def torch_runner(net: torch.nn.Module, device: torch.device) -> Runner:
    """A network (with the contract's ``select_pose``) as a :data:`Runner` on ``device``."""

    @torch.inference_mode()
    def run(rgb, points, choose, obj_id):
        out = net(*(torch.from_numpy(x).to(device) for x in (rgb, points, choose, obj_id)))
        R, t, conf = net.select_pose(out)  # the contract's pose selection
        return tuple(x.float().cpu().numpy() for x in (R, t, conf))

    return run


def settings_json(settings: Mapping[str, Any]) -> str:
    """The settings as the JSON an exported file carries in its metadata."""
    return json.dumps({**settings, "class_names": {str(k): v for k, v in
                                                   settings["class_names"].items()}})  # fmt: skip


def settings_from_json(text: str, where: str | Path) -> dict[str, Any]:
    try:
        raw = json.loads(text)
        raw["class_names"] = {int(k): str(v) for k, v in raw["class_names"].items()}
        for key in ("num_points", "crop_size", "min_valid_pixels", "seed"):
            raw[key] = int(raw[key])
    except (ValueError, KeyError, TypeError, AttributeError) as err:
        raise PredictorError(
            f"{where}: unreadable predictor settings in the metadata ({err!r})"
        ) from None
    return raw


def onnx_runner(
    path: str | os.PathLike, providers: list[str] | None = None
) -> tuple[Runner, dict[str, Any]]:
    """An onnxruntime session of an exported file as a :data:`~dttd.inference.predictor.Runner`,
    and the predictor settings from its metadata."""
    import onnxruntime as ort

    path = Path(path)
    if not path.is_file():
        raise PredictorError(f"{path}: no such ONNX file")
    try:
        session = ort.InferenceSession(str(path), providers=providers or ["CPUExecutionProvider"])
    except Exception as err:
        raise PredictorError(f"{path}: onnxruntime cannot load it: {err}") from None
    meta = session.get_modelmeta().custom_metadata_map
    if "dttd.settings" not in meta:
        raise PredictorError(
            f"{path}: no dttd.settings in its metadata: not written by python -m dttd.export"
        )
    settings = settings_from_json(meta["dttd.settings"], path)

    def run(rgb, points, choose, obj_id):
        feeds = dict(zip(INPUT_NAMES, (rgb, points, choose, obj_id), strict=True))
        R, t, conf = session.run(list(OUTPUT_NAMES), feeds)
        return R, t, conf

    return run, settings
