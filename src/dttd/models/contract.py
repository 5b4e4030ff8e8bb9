"""The pose-network contract: what a model needs to train, evaluate, sweep and report here.

A pose network is an ``nn.Module`` class under ``dttd.models`` with

* a constructor ``Net(num_classes, num_points, **widths)``: ``num_classes`` comes from the data
  module at set-up, everything else from the model's config file (``conf/model/<name>.yaml``),
  whose keys are checked against this signature (an unknown key fails before any work);
* ``forward(rgb, points, choose, obj_id)`` on the :class:`~dttd.data.sample.Sample` batch fields
  ``rgb (B, 3, S, S)`` (ImageNet-normalised crop), ``points (B, N, 3)`` (camera frame, metres),
  ``choose (B, N)`` (flat pixel indices into the crop) and ``obj_id (B,)`` (0-based classes),
  returning a dict with at least :data:`REQUIRED_OUTPUTS`:

  - ``quat (B, N, 4)``: one unit quaternion (w, x, y, z) per point, object to camera;
  - ``trans (B, N, 3)``: one translation per point, metres (absolute, not an offset);
  - ``conf (B, N)``: each point's confidence in its pose (the ADD loss weighs by it);

  and optionally ``rot (B, N, 3, 3)`` (used instead of ``quat`` where present), ``recon
  (B, P, 3)`` (a reconstruction for the Chamfer loss; a network that has one sets
  ``reconstructs = True`` when built with it), or a symmetry head's ``sym_logits (B, K)``, ``rot_raw``, ``trans_raw``
  (with a ``symmetry_head`` attribute and ``set_symmetries(table, counts)``), ``copy_fit (B, K)``
  (an appearance copy classifier's colour fit, ``loss.appearance_weight``; or
  ``appearance_fit (B,)``, the fit under the ground-truth pose, from a network with
  ``wants_fit_pose = True``, whose forward then takes ``fit_pose=(R, t)`` from the batch during
  training and validation), or a refiner's
  ``refine_rot (B, K, 3, 3)`` / ``refine_trans (B, K, 3)`` (every iteration's pose; the loss is
  then the refiner's alone). A network that predicts one pose per instance returns ``N = 1``.
* ``select_pose(out) -> (R (B, 3, 3), t (B, 3), conf (B,))``: the pose of each instance that the
  metrics score (the default, :func:`select_pose`, takes the most confident point's).
* optionally a classmethod ``config_label(model_cfg) -> str`` naming a configured variant in
  messages and tables (e.g. ``m2p1+GFF``); the class name otherwise.

:func:`check_pose_output` checks an output against this; ``tests/models/test_contract.py`` runs
every config under ``conf/model/`` through it, the loss and a training step.
"""

from __future__ import annotations

import inspect
from collections.abc import Mapping
from typing import Any

import torch
from hydra.utils import get_class

from dttd.geometry import quaternion_to_matrix

__all__ = [
    "REQUIRED_OUTPUTS",
    "check_pose_output",
    "full_model_config",
    "model_class",
    "model_label",
    "select_pose",
]

#: Output keys every pose network returns, with their shapes given ``B`` instances of ``N`` points.
REQUIRED_OUTPUTS = {"quat": ("B", "N", 4), "trans": ("B", "N", 3), "conf": ("B", "N")}


def model_class(model_cfg: Mapping[str, Any]) -> type:
    """The network class named by a model config's ``_target_``."""
    target = model_cfg.get("_target_")
    if not target:
        raise ValueError(
            f"a model config needs a _target_ (a network class), got {dict(model_cfg)}"
        )
    return get_class(str(target))


def without_retired_args(model_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """``model_cfg`` (e.g. what an earlier version's checkpoint recorded) as this version's
    network takes it: a network class with a ``drop_retired_args`` static method drops the
    arguments it no longer has (when they were off) or refuses the config (when they were on)."""
    drop = getattr(model_class(model_cfg), "drop_retired_args", None)
    return drop(dict(model_cfg)) if drop is not None else dict(model_cfg)


def full_model_config(model_cfg: Mapping[str, Any]) -> dict[str, Any]:
    """``model_cfg`` with every constructor argument it leaves out filled with its default.

    Two configs that build the same network compare (and hash) equal whether a default is
    written out or not; what a checkpoint records as its network is this form. Tuples become
    lists (the form a config holds); ``num_classes`` stays out (it comes from the data).
    """
    cls = model_class(model_cfg)
    full: dict[str, Any] = {"_target_": model_cfg["_target_"]}
    for name, param in inspect.signature(cls).parameters.items():
        if name == "num_classes" or param.kind in (param.VAR_POSITIONAL, param.VAR_KEYWORD):
            continue
        if name in model_cfg:
            full[name] = model_cfg[name]
        elif param.default is not inspect.Parameter.empty:
            full[name] = _plain(param.default)
    full.update({k: v for k, v in model_cfg.items() if k not in full})
    return full


def _plain(value: Any) -> Any:
    return [_plain(v) for v in value] if isinstance(value, tuple | list) else value


def model_label(model_cfg: Mapping[str, Any]) -> str:
    """A configured network's short name: its class's ``config_label`` or the class name."""
    try:
        cls = model_class(model_cfg)
    except Exception:  # an unimportable target: name it as written
        return str(model_cfg.get("_target_", "?")).rpartition(".")[2]
    label = getattr(cls, "config_label", None)
    return str(label(model_cfg)) if callable(label) else cls.__name__


def check_pose_output(out: Mapping[str, Any], batch_size: int, num_points: int) -> None:
    """Raise ``ValueError`` naming the key if ``out`` breaks the contract (module docstring)."""
    sizes = {"B": batch_size, "N": num_points}
    for key, spec in REQUIRED_OUTPUTS.items():
        if key not in out:
            raise ValueError(
                f"the pose network's output has no {key!r} (it has {sorted(out)}); the contract "
                "(dttd.models.contract) asks for quat (B, N, 4), trans (B, N, 3), conf (B, N)"
            )
        want = tuple(sizes.get(str(d), d) for d in spec)
        got = tuple(out[key].shape)
        if got != want and not (got[:1] == want[:1] and got[1:2] == (1,) and got[2:] == want[2:]):
            raise ValueError(f"the pose network's {key!r} has shape {got}, expected {want}")
    if "rot" in out and tuple(out["rot"].shape[-2:]) != (3, 3):
        raise ValueError(f"the pose network's 'rot' has shape {tuple(out['rot'].shape)}")


def select_pose(out: Mapping[str, torch.Tensor]) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The prediction of each instance's most confident point (its ``rot`` matrix where the
    output has one, else its quaternion).

    Returns ``R (B, 3, 3)``, ``t (B, 3)`` metres, ``conf (B,)``.
    """
    conf, best = out["conf"].max(dim=1)
    t = out["trans"].gather(1, best[:, None, None].expand(-1, 1, 3)).squeeze(1)
    if "rot" in out:
        R = out["rot"].gather(1, best[:, None, None, None].expand(-1, 1, 3, 3)).squeeze(1)
        return R, t, conf
    quat = out["quat"].gather(1, best[:, None, None].expand(-1, 1, 4)).squeeze(1)
    return quaternion_to_matrix(quat), t, conf
