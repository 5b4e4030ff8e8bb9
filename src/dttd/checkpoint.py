"""The one checkpoint reader: every entry point, report and tool loads trained weights here.

``read_checkpoint(path)`` reads a Lightning checkpoint of :class:`~dttd.lit.module.DTTDLitModule`
with ``weights_only=True`` (a file that needs unsafe unpickling is refused, with its path) and
checks that it is one; ``load_module(path)`` returns the trained module, built and in eval mode;
``load_run_config(path)`` the composed config of the run that wrote it; ``input_settings`` how
its network wants its inputs (points, crop size, class names), ``load_trained`` both at once.
"""

from __future__ import annotations

import pickle
from collections.abc import Mapping
from pathlib import Path
from typing import Any, cast

import torch
from omegaconf import DictConfig, OmegaConf

from dttd.lit.config import ConfigError

__all__ = [
    "CheckpointError",
    "checkpoint_num_classes",
    "checkpoint_run_dir",
    "input_settings",
    "load_module",
    "load_run_config",
    "load_trained",
    "read_checkpoint",
]


class CheckpointError(ConfigError):
    """A checkpoint file that cannot be used: unreadable, foreign, unsafe or of another config."""


def read_checkpoint(path: str | Path) -> dict[str, Any]:
    """Read a DTTDLitModule checkpoint with ``weights_only=True``; a clear error naming the file
    for a missing, truncated or corrupt file, a file that needs unsafe unpickling (arbitrary
    Python objects: refused), and a file that is not a Lightning / DTTDLitModule checkpoint."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"{path}: no such checkpoint file")
    size = path.stat().st_size
    try:
        checkpoint = torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as err:
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        if "unsupported global" in str(err).lower():
            detail = next((line for line in lines if "Unsupported global" in line), lines[0])
            raise CheckpointError(
                f"{path}: refused: loading it needs unsafe unpickling (it holds Python objects "
                f"beyond tensors and plain containers: {detail[:200]}). Checkpoints written by "
                "this platform load with weights_only=True; do not load files you do not trust."
            ) from None
        detail = next((line for line in lines if "Unsupported" in line), lines[-1] if lines else "")
        raise CheckpointError(
            f"{path}: not a readable checkpoint ({size} bytes; corrupt or not a torch file: "
            f"{detail[:200]})"
        ) from None
    except Exception as err:  # torch raises RuntimeError, EOFError, ValueError, ... for bad files
        message = str(err).strip().splitlines()
        raise CheckpointError(
            f"{path}: cannot read the checkpoint ({size} bytes; truncated or corrupt?): "
            f"{type(err).__name__}: {message[0] if message else ''}"
        ) from None
    if not isinstance(checkpoint, dict) or not {"state_dict", "pytorch-lightning_version"} <= set(
        checkpoint
    ):
        keys = sorted(map(str, checkpoint))[:8] if isinstance(checkpoint, dict) else None
        raise CheckpointError(
            f"{path}: not a Lightning checkpoint (a {type(checkpoint).__name__}"
            f"{f' with keys {keys}' if keys else ''}; expected state_dict, "
            "pytorch-lightning_version, ...)"
        )
    hparams = checkpoint.get("hyper_parameters")
    if not isinstance(hparams, dict) or not isinstance(hparams.get("net"), dict):
        raise CheckpointError(
            f"{path} holds no DTTDLitModule hyper_parameters (net, cdl, ...): not a "
            "DTTDLitModule checkpoint of this platform"
        )
    return checkpoint


def checkpoint_num_classes(checkpoint: dict[str, Any], path: str | Path = "") -> int:
    """The number of classes the checkpoint's heads were built for."""
    n = (checkpoint.get("dttd") or {}).get("num_classes") or checkpoint["hyper_parameters"].get(
        "num_classes"
    )
    if not n:
        raise CheckpointError(f"{path}: the checkpoint does not record its number of classes")
    return int(n)


def load_module(path: str | Path, checkpoint: dict[str, Any] | None = None):
    """The trained :class:`~dttd.lit.module.DTTDLitModule` of checkpoint ``path`` (CPU, eval
    mode). ``checkpoint``: the file's content when the caller has already read it."""
    from dttd.lit.module import DTTDLitModule

    checkpoint = read_checkpoint(path) if checkpoint is None else checkpoint
    hparams = {k: v for k, v in checkpoint["hyper_parameters"].items() if k != "num_classes"}
    module = DTTDLitModule(**hparams)
    module.build(checkpoint_num_classes(checkpoint, path))
    try:
        module.load_state_dict(checkpoint["state_dict"])
    except RuntimeError as err:
        lines = [line.strip() for line in str(err).splitlines() if line.strip()]
        raise CheckpointError(
            f"{path}: the weights do not fit the network they name: {' '.join(lines[1:3])[:300]}"
        ) from None
    return module.eval()


def checkpoint_run_dir(ckpt_path: str | Path) -> Path | None:
    """``<run>/checkpoints/last.ckpt`` -> ``<run>``, when ``<run>`` is a run's output directory."""
    ckpt = Path(ckpt_path).resolve()
    run_dir = ckpt.parent.parent
    if ckpt.parent.name == "checkpoints" and (run_dir / "config_resolved.yaml").is_file():
        return run_dir
    return None


def load_run_config(ckpt_path: str | Path) -> DictConfig | None:
    """The composed config saved by the training run that wrote ``ckpt_path``, if any.

    ``<run>/checkpoints/x.ckpt`` -> ``<run>/.hydra/config.yaml``.
    """
    run_dir = Path(ckpt_path).resolve().parent.parent
    path = run_dir / ".hydra" / "config.yaml"
    # the saved config is a mapping, so it loads as a DictConfig
    return cast(DictConfig, OmegaConf.load(path)) if path.is_file() else None


def load_trained(
    path: str | Path, checkpoint: dict[str, Any] | None = None
) -> tuple[Any, dict[str, Any]]:
    """A checkpoint's trained module (:func:`dttd.checkpoint.load_module`) and its
    :func:`input_settings`; ``checkpoint``: the file's content when the caller has read it."""
    checkpoint = read_checkpoint(path) if checkpoint is None else checkpoint
    return load_module(path, checkpoint), input_settings(checkpoint, path)


def input_settings(checkpoint: Mapping[str, Any], path: str | Path) -> dict[str, Any]:
    """How a checkpoint's network wants its inputs: ``num_points``, ``crop_size``,
    ``min_valid_pixels``, ``seed`` and ``class_names`` (0-based index -> name), from what the
    training run recorded in the checkpoint, else from the run's saved config beside it."""
    state = checkpoint.get("dttd") or {}
    num_classes = checkpoint_num_classes(dict(checkpoint), path)
    names = {int(k): str(v) for k, v in (state.get("class_names") or {}).items()}
    inputs = dict(state.get("inputs") or {})
    if not inputs:
        cfg = load_run_config(path)
        if cfg is None or "data" not in cfg:
            raise CheckpointError(
                f"{path}: the checkpoint does not record how its inputs were prepared (crop "
                "size, points; checkpoints written before the predictor) and no run config "
                "(.hydra/config.yaml) lies beside it"
            )
        data = cfg["data"]
        inputs = {k: int(data[k]) for k in ("num_points", "crop_size", "min_valid_pixels", "seed")}
    inputs["num_points"] = int(checkpoint["hyper_parameters"]["net"].get("num_points", 0)) or int(
        inputs["num_points"]
    )
    if set(names) != set(range(num_classes)):
        names = {k: names.get(k, f"class {k}") for k in range(num_classes)}
    return {**inputs, "class_names": names}
