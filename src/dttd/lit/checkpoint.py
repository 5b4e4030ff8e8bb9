"""The one checkpoint reader: every entry point, report and tool loads trained weights here.

``read_checkpoint(path)`` reads a Lightning checkpoint of :class:`~dttd.lit.module.DTTDLitModule`
with ``weights_only=True`` (a file that needs unsafe unpickling is refused, with its path) and
checks that it is one; ``load_module(path)`` returns the trained module, built and in eval mode.
"""

from __future__ import annotations

import pickle
from pathlib import Path
from typing import Any

import torch

from dttd.lit.config import ConfigError

__all__ = ["CheckpointError", "checkpoint_num_classes", "load_module", "read_checkpoint"]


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
