"""Export a trained network with its pose selection, for inference outside this platform.

``python -m dttd.export ckpt_path=<run>/checkpoints/best.ckpt format=onnx`` writes
``<run>/export/<checkpoint>.onnx`` (or ``output=PATH``). The graph is the network followed by
the contract's pose selection (:func:`dttd.models.contract.select_pose`):

* inputs ``rgb (B, 3, S, S)`` float32 (ImageNet-normalised crop), ``points (B, N, 3)`` float32
  (camera frame, metres), ``choose (B, N)`` int64, ``obj_id (B,)`` int64 (0-based classes);
  ``B`` (objects) is dynamic, ``N`` and ``S`` are fixed at the training run's values;
* outputs ``R (B, 3, 3)``, ``t (B, 3)`` metres, ``conf (B,)``: one pose per object.

The file's metadata (``dttd.settings``) holds what :class:`~dttd.inference.PosePredictor` needs
to prepare a frame (``N``, ``S``, ``min_valid_pixels``, the sampling seed, the class names), so
``PosePredictor.from_onnx(path)`` runs it on RGB-D frames exactly as the checkpoint would.

GFF's FFT along the points is exported as ONNX's ``DFT`` operator (opset 20: a real forward
transform and the inverse of the filtered spectrum), as torch's exporter emits it. The point
median of ``center_points`` is a sort (``TopK``), ONNX having no median. Every export is checked
before it is written: onnxruntime runs the file on a random batch and its poses must match
torch eager within the parity tolerances (rotation 0.01 deg, translation 0.1 mm), else the
export fails with the measured difference.

``format=export`` writes a ``torch.export`` program (``.pt2``, ``torch.export.load``; the
route to ExecuTorch or AOTInductor) with the same inputs and outputs. Not built: int8
quantisation and a Core ML conversion.
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from dttd.checkpoint import load_trained
from dttd.inference.runners import (
    INPUT_NAMES,
    OUTPUT_NAMES,
    PredictorError,
    onnx_runner,
    settings_json,
)

__all__ = [
    "FORMATS",
    "ExportConfig",
    "PoseGraph",
    "example_inputs",
    "export_checkpoint",
    "export_onnx",
    "onnx_runner",
    "pose_parity",
]

FORMATS = ("onnx", "export")
#: What an export must reproduce of torch eager's poses.
ROTATION_TOLERANCE_DEG = 0.01
TRANSLATION_TOLERANCE_M = 1e-4


class PoseGraph(nn.Module):
    """A pose network and its pose selection: ``(rgb, points, choose, obj_id) -> (R, t, conf)``
    (shapes in the module docstring)."""

    def __init__(self, net: nn.Module):
        super().__init__()
        self.net = net

    def forward(self, rgb, points, choose, obj_id):
        out = self.net(rgb, points, choose, obj_id)
        return self.net.select_pose(out)  # the contract's


def example_inputs(
    batch: int, num_points: int, crop_size: int, num_classes: int, seed: int = 0
) -> tuple[torch.Tensor, ...]:
    """Random inputs of the graph's shapes: points of a 10-cm object 0.8 m in front of the
    camera, a random crop and pixel indices, classes ``0, 1, ...`` in turn."""
    g = torch.Generator().manual_seed(seed)
    points = torch.tensor([0.0, 0.0, 0.8]) + 0.05 * torch.randn(batch, num_points, 3, generator=g)
    return (
        torch.randn(batch, 3, crop_size, crop_size, generator=g),
        points,
        torch.randint(0, crop_size * crop_size, (batch, num_points), generator=g),
        torch.arange(batch) % num_classes,
    )


def pose_parity(R_a, t_a, R_b, t_b) -> tuple[float, float]:
    """Largest rotation angle (deg) and translation distance (m) between two pose sets
    ``R (B, 3, 3)``, ``t (B, 3)`` (numpy or torch)."""
    R_a, R_b, t_a, t_b = (
        np.asarray(x.detach().cpu() if isinstance(x, torch.Tensor) else x, dtype=np.float64)
        for x in (R_a, R_b, t_a, t_b)
    )
    if len(R_a) == 0:
        return 0.0, 0.0
    # ||R_a - R_b||_F = 2 sqrt(2) sin(angle / 2): well conditioned at small angles, where the
    # arccos of the trace turns float32 round-off of 1e-7 into hundredths of a degree
    chord = np.linalg.norm((R_a - R_b).reshape(len(R_a), -1), axis=-1) / (2.0 * np.sqrt(2.0))
    angle = np.degrees(2.0 * np.arcsin(np.clip(chord, 0.0, 1.0)))
    return float(angle.max()), float(np.linalg.norm(t_a - t_b, axis=-1).max())


def _load(ckpt_path: str | Path) -> tuple[nn.Module, dict[str, Any]]:
    from dttd.models.contract import model_label

    module, settings = load_trained(ckpt_path)
    settings["model"] = model_label(dict(module.hparams["net"]))
    return module.net.eval(), settings


def export_onnx(
    net: nn.Module,
    settings: Mapping[str, Any],
    path: str | os.PathLike,
    *,
    check_batch: int = 3,
) -> dict[str, Any]:
    """Write ``net`` with its pose selection as ONNX to ``path`` (one self-contained file) and
    check it with onnxruntime against torch eager. Returns the parity figures (``rotation_deg``,
    ``translation_m``, the check's ``batch``) and the file's ``path``."""
    import onnx

    path = Path(path)
    graph = PoseGraph(net.eval()).eval()
    n, s, classes = settings["num_points"], settings["crop_size"], len(settings["class_names"])
    args = example_inputs(2, n, s, classes)
    objects = torch.export.Dim("objects", min=1, max=1024)
    dynamic = {name: {0: objects} for name in INPUT_NAMES}
    path.parent.mkdir(parents=True, exist_ok=True)
    with torch.no_grad():
        program = torch.onnx.export(
            graph, args, dynamo=True, input_names=list(INPUT_NAMES),
            output_names=list(OUTPUT_NAMES), dynamic_shapes=dynamic, verbose=False,
        )  # fmt: skip
    if program is None:
        raise RuntimeError("torch.onnx.export returned no program")
    model = program.model_proto
    meta = {"dttd.settings": settings_json(settings), "dttd.model": str(settings.get("model", ""))}
    for key, value in meta.items():
        entry = model.metadata_props.add()
        entry.key, entry.value = key, value
    tmp = path.with_name(path.name + ".tmp")
    onnx.save_model(model, str(tmp))  # weights inside the file (well below protobuf's 2 GB)
    check = example_inputs(check_batch, n, s, classes, seed=1)
    runner, _ = onnx_runner(tmp)
    with torch.no_grad():
        R_ref, t_ref, _ = graph(*check)
    R, t, _ = runner(*(x.numpy() for x in check))
    rot, trans = pose_parity(R, t, R_ref, t_ref)
    if not (rot <= ROTATION_TOLERANCE_DEG and trans <= TRANSLATION_TOLERANCE_M):
        tmp.unlink()
        raise RuntimeError(
            f"the ONNX export of {settings.get('model', 'the network')} does not reproduce torch "
            f"eager: rotation {rot:.4g} deg (<= {ROTATION_TOLERANCE_DEG}), translation "
            f"{trans * 1000:.4g} mm (<= {TRANSLATION_TOLERANCE_M * 1000}); nothing written"
        )
    os.replace(tmp, path)
    return {"path": str(path), "rotation_deg": rot, "translation_m": trans, "batch": check_batch}


def export_program(net: nn.Module, settings: Mapping[str, Any], path: str | os.PathLike) -> dict:
    """``torch.export`` program of ``net`` with its pose selection, saved as ``.pt2``."""
    graph = PoseGraph(net.eval()).eval()
    n, s, classes = settings["num_points"], settings["crop_size"], len(settings["class_names"])
    objects = torch.export.Dim("objects", min=1, max=1024)
    with torch.no_grad():
        program = torch.export.export(
            graph, example_inputs(2, n, s, classes),
            dynamic_shapes={name: {0: objects} for name in INPUT_NAMES},
        )  # fmt: skip
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    torch.export.save(program, str(tmp), extra_files={"dttd.settings": settings_json(settings)})
    os.replace(tmp, path)
    return {"path": str(path)}


@dataclass
class ExportConfig:
    """``python -m dttd.export`` options.

    ckpt_path: the training checkpoint.
    format: ``onnx`` or ``export`` (a torch.export ``.pt2`` program).
    output: the file to write; default ``<run>/export/<checkpoint name>.<onnx|pt2>``.
    """

    ckpt_path: str = ""
    format: str = "onnx"
    output: str | None = None


def export_checkpoint(cfg: ExportConfig) -> dict[str, Any]:
    """Export ``cfg.ckpt_path`` in ``cfg.format``; returns what was written and checked."""
    if not cfg.ckpt_path:
        raise PredictorError("ckpt_path=...: give the checkpoint to export")
    if cfg.format not in FORMATS:
        raise PredictorError(f"format={cfg.format!r}: one of {', '.join(FORMATS)}")
    ckpt = Path(cfg.ckpt_path)
    suffix = ".onnx" if cfg.format == "onnx" else ".pt2"
    output = (
        Path(cfg.output)
        if cfg.output
        else ckpt.resolve().parent.parent / "export" / (ckpt.stem + suffix)
    )
    net, settings = _load(ckpt)
    if cfg.format == "onnx":
        result = export_onnx(net, settings, output)
    else:
        result = export_program(net, settings, output)
    result.update(model=settings["model"], num_points=settings["num_points"],
                  crop_size=settings["crop_size"])  # fmt: skip
    return result


def main(argv: list[str] | None = None) -> int:
    import sys

    from omegaconf import OmegaConf
    from omegaconf.errors import OmegaConfBaseException

    args = sys.argv[1:] if argv is None else argv
    if any(a in ("-h", "--help") for a in args):
        print(__doc__.split("\n\n")[0] + "\n\n" + (ExportConfig.__doc__ or ""))
        return 0
    try:
        cfg = OmegaConf.merge(OmegaConf.structured(ExportConfig), OmegaConf.from_dotlist(args))
    except OmegaConfBaseException as err:
        print(f"error: {err}".splitlines()[0], file=sys.stderr)
        return 2
    try:
        result = export_checkpoint(cast_config(cfg))
    except (ValueError, RuntimeError) as err:  # bad input, a refused checkpoint, a failed check
        print(f"error: {err}", file=sys.stderr)
        return 1
    print(f"wrote {result['path']} ({result['model']}, N = {result['num_points']} points, "
          f"{result['crop_size']}-px crops)")  # fmt: skip
    if "rotation_deg" in result:
        print(
            f"onnxruntime vs torch eager on {result['batch']} random objects: rotation "
            f"{result['rotation_deg']:.2e} deg, translation {result['translation_m'] * 1000:.2e} mm"
        )
    return 0


def cast_config(cfg: Any) -> ExportConfig:
    from omegaconf import OmegaConf

    obj = OmegaConf.to_object(cfg)
    assert isinstance(obj, ExportConfig)
    return obj
