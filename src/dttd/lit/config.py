"""Typed configuration: structured-config schemas, resolvers and fail-fast validation.

The YAML files under ``conf/`` are the configuration; the dataclasses here are their *schemas*.
Each is registered in Hydra's ConfigStore and named first in the matching defaults list
(``train.yaml`` -> ``train_schema``, ``cdl/*.yaml`` -> ``cdl_schema``, ...), so Hydra rejects an
unknown key or a wrong type while composing, with the offending key in the message.
:func:`validate_config` runs before any work starts and also catches what Hydra lets through:
keys appended with ``+`` and keys that the instantiated class does not accept. Every
``_target_`` node (the model, the data module, the trainer, loggers, callbacks) is checked
against its target's signature. A model's schema is derived from its network's constructor
(:func:`model_schema`, ``model/<Class>_schema``), so no network's defaults are written twice and
any network class is validated the same way (``model.modality_layer=3`` -> "did you mean
'modality_layers'").

``gff`` is deliberately *not* declared anywhere (docs/REFERENCE.md section 4): it is absent unless the user
appends it (``+gff=true``, ``++gff=true``, ``+gff=false``) and ``model.gff`` reads it with
``${oc.select:gff,false}``.

Over 500 lines, one job: the schemas and the start-up checks of every config value (the value
ranges are one table, :data:`VALUE_RANGES`, read by :func:`validate_config`).
"""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import inspect
import os
import types
import typing
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING, DictConfig, ListConfig, OmegaConf, open_dict

__all__ = [
    "CDLConfig",
    "ConfigError",
    "EvalConfig",
    "LossConfig",
    "NonfiniteLossConfig",
    "OptimConfig",
    "PathsConfig",
    "TrainConfig",
    "model_schema",
    "project_root",
    "register_configs",
    "validate_config",
]

#: Keys that the user may append at the top level although no schema declares them.
APPENDABLE_TOP_LEVEL_KEYS = ("gff",)


class ConfigError(ValueError):
    """A configuration that cannot run, raised before any data or model is built."""


def project_root() -> Path:
    """The repository root (this file lives in ``<root>/src/dttd/lit/``)."""
    return Path(__file__).resolve().parents[3]


# --------------------------------------------------------------------------------------------
# Schemas
# --------------------------------------------------------------------------------------------
@dataclass
class CDLConfig:
    """Chamfer-distance loss: which reference set supervises the decoder, and its weight."""

    reference: str = "cad"  # cad | cad_posed | depth | none
    weight: float = 0.3


def _loss_default(name: str) -> Any:
    """A :class:`~dttd.models.losses.PoseLoss` argument's default: the loss's signature is the
    one place they are written."""
    from dttd.models.losses import PoseLoss

    return inspect.signature(PoseLoss).parameters[name].default


@dataclass
class LossConfig:
    """ADD-with-confidence loss: the confidence regulariser's initial weight ``w``, and the
    symmetry-aware warm-up (off in the paper): for the first ``symmetry_warmup_epochs`` every
    point's ADD is measured to the nearest copy of the ground truth under the object's *shape*
    symmetries (what geometry alone cannot tell apart), continuous ones sampled at
    ``symmetry_steps`` angles per turn; after it, the paper's ADD / ADD-S. The keys PoseLoss
    takes default to its own defaults."""

    w: float = _loss_default("w")
    symmetry_warmup_epochs: float = 0.0
    symmetry_steps: int = 36
    symmetry_weight: float = _loss_default("symmetry_weight")  # the symmetry head's cross-entropy
    symmetry_target: str = _loss_default("symmetry_target")  # nearest | canonical
    appearance_weight: float = _loss_default("appearance_weight")  # copy_classifier=appearance


@dataclass
class OptimConfig:
    """AdamW + linear warm-up + cosine, and the DenseFusion-style decay (docs/REFERENCE.md section 1)."""

    lr: float = 1.0e-5
    min_lr: float = 1.0e-6
    weight_decay: float = 0.05
    betas: list[float] = field(default_factory=lambda: [0.9, 0.999])
    warmup_epochs: float = 1.0
    decay_margin: float = 0.033  # metres: decay once mean validation ADD(S) falls below it
    decay_factor: float = 0.3  # multiplies lr, min lr and w
    decay_margin_factor: float = 0.8  # shrinks the margin after each decay
    refine_margin: float = 0.013  # metres: a refiner (model.refine_iterations) starts below it
    # The cosine's clock: "steps" (the paper's), or "budget": whichever of the step budget and
    # trainer.max_time ends first (a time-limited run then ends annealed).
    cosine_over: str = "steps"
    # {submodule path or class name: factor}: its parameters follow the curve times the factor.
    lr_scale: dict[str, float] = field(default_factory=dict)
    # AdamW's fused kernel (one pass over all parameters) instead of its per-tensor loop.
    fused: bool = False


@dataclass
class NonfiniteLossConfig:
    """What a NaN / inf training loss does (``DTTDLitModule``'s ``nonfinite``)."""

    action: str = "stop"  # stop: error naming step, epoch, batch, frames | skip: skip the step
    max_consecutive: int = 10  # skip: stop after more than this many skipped batches in a row
    max_fraction: float = 0.1  # skip: stop when more than this fraction of an epoch is skipped


@dataclass
class PathsConfig:
    root_dir: str = MISSING
    data_dir: str = MISSING
    log_dir: str = MISSING
    output_dir: str = MISSING
    work_dir: str = MISSING


@dataclass
class ExtrasConfig:
    print_config: bool = True
    ignore_warnings: bool = True


@dataclass
class _RunConfig:
    task_name: str = MISSING
    preset: str = MISSING  # the scale preset in use: cpu | paper | tiny (set by experiment/*)
    preset_description: str = ""
    tags: list[str] = field(default_factory=list)
    seed: int | None = 42
    ckpt_path: str | None = None
    model: Any = MISSING  # checked against its _target_'s signature (validate_config)
    data: Any = MISSING
    trainer: Any = MISSING
    logger: Any = None
    callbacks: Any = None
    paths: PathsConfig = field(default_factory=PathsConfig)
    extras: ExtrasConfig = field(default_factory=ExtrasConfig)


@dataclass
class TrainConfig(_RunConfig):
    train: bool = True
    test: bool = True
    test_ckpt: str = "best"  # weights tested after training: best | last
    resume_in_place: bool = True  # a resumed run writes into the checkpoint's own run dir
    baseline: bool = True  # also evaluate the centroid + identity baseline on the test split
    cdl: CDLConfig = MISSING
    loss: LossConfig = field(default_factory=LossConfig)
    optim: OptimConfig = field(default_factory=OptimConfig)
    nonfinite_loss: NonfiniteLossConfig = field(default_factory=NonfiniteLossConfig)


@dataclass
class EvalConfig(_RunConfig):
    baseline: bool = True
    frames_dir: str | None = None  # unlabeled frames in the DTTD-Mobile layout -> poses + overlays
    frames_list: str | None = None  # optional list of frame ids under frames_dir
    overlays: bool = True
    cdl: Any = None
    loss: Any = None
    optim: Any = None
    nonfinite_loss: Any = None
    train: Any = None
    test: Any = None
    test_ckpt: Any = None
    resume_in_place: Any = None


@dataclass
class RobustnessConfig(EvalConfig):
    # LiDAR noise strengths of the test scenes (data.synthetic.lidar.strength), one evaluation each
    strengths: list[float] = field(default_factory=lambda: [0.0, 0.25, 0.5, 1.0, 1.5, 2.0])


def _schema_type(annotation: Any) -> Any:
    """A constructor annotation as a type a structured config can hold."""
    origin = typing.get_origin(annotation)
    args = typing.get_args(annotation)
    if annotation in (int, float, bool, str):
        return annotation
    if origin in (typing.Union, types.UnionType) and type(None) in args:
        rest = [a for a in args if a is not type(None)]
        inner = _schema_type(rest[0]) if len(rest) == 1 else Any
        return Any if inner is Any else typing.Optional[inner]  # noqa: UP045  (dataclass field type)
    if origin is typing.Literal:
        kinds = {type(a) for a in args}
        return kinds.pop() if len(kinds) == 1 else Any
    if origin in (list, tuple, Sequence) and args:
        inner = _schema_type(args[0])
        return list[inner] if inner in (int, float, bool, str) else Any  # type: ignore[valid-type]
    return Any


def _list_of(values: Sequence[Any]) -> Callable[[], list[Any]]:
    return lambda: list(values)


def model_schema(cls: type) -> type:
    """A structured-config schema derived from a network's constructor (its defaults stay in the
    constructor): every argument but ``num_classes`` becomes a typed key of ``model`` with its
    default, so ``model.dropout=0.2`` works on any key and a wrong type fails while composing."""
    hints = typing.get_type_hints(cls.__init__)  # type: ignore[misc]
    fields: list[tuple[str, Any, Any]] = [
        ("_target_", str, field(default=f"{cls.__module__}.{cls.__qualname__}"))
    ]
    for name, param in inspect.signature(cls).parameters.items():
        if name == "num_classes" or param.kind in (param.VAR_POSITIONAL, param.VAR_KEYWORD):
            continue
        kind = _schema_type(hints.get(name, Any))
        default = param.default
        if default is inspect.Parameter.empty:
            fields.append((name, kind, field(default=MISSING)))
        elif isinstance(default, tuple | list):
            fields.append((name, kind, field(default_factory=_list_of(default))))
        else:
            fields.append((name, kind, field(default=default)))
    return dataclasses.make_dataclass(f"{cls.__name__}Schema", fields)


def _model_targets() -> list[str]:
    """The ``_target_`` of every file under ``conf/model/`` (read, not composed)."""
    targets = []
    for path in sorted((project_root() / "conf" / "model").glob("*.yaml")):
        node = OmegaConf.load(path)
        target = node.get("_target_") if isinstance(node, DictConfig) else None
        if isinstance(target, str) and target not in targets:
            targets.append(target)
    return targets


def register_model_schemas() -> None:
    """``model/<ClassName>_schema`` for the network of every ``conf/model/*.yaml``: a model file
    that names it first in its defaults list gets every constructor argument as a typed key."""
    from hydra.utils import get_class

    cs = ConfigStore.instance()
    for target in _model_targets():
        try:
            cls = get_class(target)
        except Exception:  # a broken target is reported by validate_config, naming the file
            continue
        cs.store(group="model", name=f"{cls.__name__}_schema", node=model_schema(cls))


def register_configs() -> None:
    """Register the schemas (idempotent) and the ``project_root`` resolver."""
    cs = ConfigStore.instance()
    register_model_schemas()
    cs.store(name="train_schema", node=TrainConfig)
    cs.store(name="eval_schema", node=EvalConfig)
    cs.store(name="robustness_schema", node=RobustnessConfig)
    cs.store(group="cdl", name="cdl_schema", node=CDLConfig)
    cs.store(group="paths", name="paths_schema", node=PathsConfig)
    if not OmegaConf.has_resolver("project_root"):
        OmegaConf.register_new_resolver("project_root", lambda: str(project_root()))
    if not OmegaConf.has_resolver("chamfer_on"):
        # A model's reconstruction decoder is built only when a Chamfer loss trains it.
        OmegaConf.register_new_resolver("chamfer_on", lambda reference: str(reference) != "none")
    if not OmegaConf.has_resolver("wandb_offline"):
        # Offline unless the user asked W&B for online mode through its own variable.
        OmegaConf.register_new_resolver(
            "wandb_offline",
            lambda: os.environ.get("WANDB_MODE", "offline").lower() not in ("online", "run"),
        )


register_configs()


# --------------------------------------------------------------------------------------------
# Validation
# --------------------------------------------------------------------------------------------
def _suggest(key: str, options: typing.Iterable[str]) -> str:
    close = difflib.get_close_matches(key, list(options), n=1)
    return f" (did you mean '{close[0]}'?)" if close else ""


def _check_schema(cfg: DictConfig, schema: type) -> None:
    """Merge ``cfg`` into a fresh copy of ``schema``: unknown keys and bad types raise."""
    plain = typing.cast(dict[str, Any], OmegaConf.to_container(cfg, resolve=False))
    for key in APPENDABLE_TOP_LEVEL_KEYS:
        plain.pop(key, None)
    plain.pop("hydra", None)
    base = OmegaConf.structured(schema)
    try:
        # merging into a structured (dict) config gives a DictConfig
        merged = typing.cast(DictConfig, OmegaConf.merge(base, plain))
        # Resolve the typed part so e.g. a bool field fed by an interpolation is checked too.
        for name in ("model", "cdl", "loss", "optim", "nonfinite_loss"):
            node = merged.get(name)
            if isinstance(node, DictConfig):
                OmegaConf.to_container(node, resolve=True)
    except Exception as err:  # omegaconf raises several error types; all mean "bad config"
        key = getattr(err, "full_key", None) or ""
        msg = str(err).splitlines()[0]
        leaf = key.rpartition(".")[2]
        owner = getattr(err, "object_type", None)
        legal = (
            [f.name for f in dataclasses.fields(owner)] if dataclasses.is_dataclass(owner) else []
        )
        hint = _suggest(leaf, legal)
        raise ConfigError(f"invalid config{f' at {key!r}' if key else ''}: {msg}{hint}") from None


def _annotation_accepts(annotation: Any, value: Any) -> bool:
    """Loose type check of a scalar config value against a constructor annotation."""
    if annotation is inspect.Parameter.empty or annotation is Any or value is None:
        return True
    if isinstance(annotation, str):  # postponed annotations that could not be evaluated
        return True
    origin = typing.get_origin(annotation)
    if origin in (typing.Union, types.UnionType):
        return any(_annotation_accepts(a, value) for a in typing.get_args(annotation))
    if origin is typing.Literal:
        return value in typing.get_args(annotation)
    simple = {int: (int,), float: (int, float), bool: (bool,), str: (str,)}
    if annotation in simple:
        if annotation is not bool and isinstance(value, bool):
            return False
        return isinstance(value, simple[annotation])
    return True


def _check_target(node: DictConfig, path: str) -> None:
    target = node.get("_target_")
    module_name, _, attr = str(target).rpartition(".")
    try:
        obj = getattr(importlib.import_module(module_name), attr)
    except (ImportError, AttributeError, ValueError) as err:
        raise ConfigError(f"{path}._target_: cannot import {target!r} ({err})") from None
    try:
        signature = inspect.signature(obj)
    except (TypeError, ValueError):
        return
    params = signature.parameters
    if any(p.kind is inspect.Parameter.VAR_KEYWORD for p in params.values()):
        return
    try:
        hints = typing.get_type_hints(obj.__init__ if inspect.isclass(obj) else obj)
    except Exception:  # unresolvable forward references: fall back to no type checks
        hints = {}
    for key in node:
        name = str(key)
        if name.startswith("_") and name.endswith("_"):
            continue
        if not isinstance(key, str) or key not in params:  # parameter names are str
            raise ConfigError(
                f"{path}.{name}: {target} accepts no argument '{name}'{_suggest(name, params)}"
            )
        value = node._get_node(key)
        if value is None or OmegaConf.is_interpolation(node, key):
            continue
        if isinstance(value, DictConfig | ListConfig):
            continue
        raw = value._value()
        if not _annotation_accepts(hints.get(key, inspect.Parameter.empty), raw):
            raise ConfigError(
                f"{path}.{key}={raw!r}: {target} expects {hints.get(key)}, got {type(raw).__name__}"
            )


def _walk_targets(node: Any, path: str) -> None:
    if isinstance(node, DictConfig):
        if "_target_" in node:
            _check_target(node, path)
        for key in node:
            child = node._get_node(key)
            if isinstance(child, DictConfig | ListConfig):
                name = str(key)
                _walk_targets(child, f"{path}.{name}" if path else name)
    elif isinstance(node, ListConfig):
        for i, child in enumerate(node):
            _walk_targets(child, f"{path}[{i}]")


def _int(v: Any) -> bool:
    return isinstance(v, int) and not isinstance(v, bool)


def _number(v: Any) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool)


def _epochs(v: Any) -> bool:  # Lightning: None or -1 = no limit
    return v is None or (_int(v) and (v >= 1 or v == -1))


def _val_interval(v: Any) -> bool:  # Lightning: a fraction of an epoch, or a step count
    return (_int(v) and v >= 1) or (isinstance(v, float) and 0.0 < v <= 1.0)


#: Every value a run's data, network, optimiser and trainer read that its type alone does not
#: make valid: (key, test, what is allowed). Checked on the resolved config before anything is
#: built or generated (``validate_config``); keys a config lacks are skipped.
VALUE_RANGES: tuple[tuple[str, Callable[[Any], bool], str], ...] = (
    ("seed", _int, "an integer"),
    ("data.batch_size", lambda v: _int(v) and v >= 1, "an integer >= 1"),
    ("data.eval_batch_size", lambda v: v is None or (_int(v) and v >= 1),
     "an integer >= 1, or null (data.batch_size)"),
    ("data.num_points", lambda v: _int(v) and v >= 1, "an integer >= 1"),
    ("data.num_model_points", lambda v: _int(v) and v >= 1, "an integer >= 1"),
    ("data.crop_size", lambda v: _int(v) and v >= 8 and v % 8 == 0,
     "a multiple of 8, at least 8 (the RGB branch halves it three times)"),
    ("data.num_workers", lambda v: _int(v) and v >= 0, "an integer >= 0"),
    ("model.num_points", lambda v: _int(v) and v >= 1, "an integer >= 1"),
    ("model.copy_grid_size", lambda v: _int(v) and (v == 0 or v >= 2),
     "0 (the MLP colour field) or an integer >= 2 (cells per axis)"),
    ("model.copy_ray_tolerance", lambda v: _number(v) and v >= 0, "a number >= 0 (metres)"),
    ("optim.lr", lambda v: _number(v) and v > 0, "a number > 0"),
    ("optim.min_lr", lambda v: _number(v) and v >= 0, "a number >= 0"),
    ("optim.weight_decay", lambda v: _number(v) and v >= 0, "a number >= 0"),
    ("optim.betas", lambda v: isinstance(v, list) and len(v) == 2
     and all(_number(b) and 0 <= b < 1 for b in v), "two numbers in [0, 1)"),
    ("optim.warmup_epochs", lambda v: _number(v) and v >= 0, "a number >= 0"),
    ("optim.lr_scale", lambda v: isinstance(v, dict)
     and all(_number(f) and f > 0 for f in v.values()), "factors > 0"),
    ("loss.w", lambda v: _number(v) and v >= 0, "a number >= 0"),
    ("trainer.max_epochs", _epochs, "an integer >= 1, or -1 (no limit)"),
    ("trainer.max_steps", lambda v: _int(v) and (v >= 1 or v == -1),
     "an integer >= 1, or -1 (no limit)"),
    ("trainer.val_check_interval", lambda v: v is None or _val_interval(v),
     "a step count >= 1 or a fraction of an epoch in (0, 1]"),
    ("trainer.log_every_n_steps", lambda v: _int(v) and v >= 1, "an integer >= 1"),
    ("trainer.accumulate_grad_batches", lambda v: _int(v) and v >= 1, "an integer >= 1"),
    ("trainer.check_val_every_n_epoch", lambda v: v is None or (_int(v) and v >= 1),
     "an integer >= 1, or null (val_check_interval counts steps across epochs)"),
)  # fmt: skip


def check_value_ranges(cfg: DictConfig) -> None:
    """:data:`VALUE_RANGES` on ``cfg`` (resolved): a :class:`ConfigError` naming the key, the
    value and what is allowed."""
    missing = object()
    for key, ok, allowed in VALUE_RANGES:
        try:
            value = OmegaConf.select(cfg, key, default=missing, throw_on_missing=False)
        except Exception as err:  # an interpolation that cannot resolve
            raise ConfigError(f"{key}: cannot be resolved ({str(err).splitlines()[0]})") from None
        if value is missing:
            continue
        if isinstance(value, DictConfig | ListConfig):
            value = OmegaConf.to_container(value, resolve=True)
        if not ok(value):
            raise ConfigError(f"{key}={value!r}: must be {allowed}")


def validate_config(cfg: DictConfig, schema: type = TrainConfig) -> None:
    """Fail fast, with the offending key named, on a config that cannot run.

    Checks: the whole tree against ``schema`` (unknown keys, wrong types, missing values), the
    appendable ``gff`` key's type, every ``_target_`` node against the target's signature, and
    every value's range (:data:`VALUE_RANGES`).
    """
    if "gff" in cfg and not isinstance(cfg.gff, bool):
        raise ConfigError(f"gff must be true or false, got {cfg.gff!r}")
    _check_schema(cfg, schema)
    for group in ("model", "data", "trainer", "logger", "callbacks"):
        if group in cfg and cfg[group] is not None:
            _walk_targets(cfg[group], group)
    check_value_ranges(cfg)
    if schema is TrainConfig:
        if cfg.cdl.reference not in ("cad", "cad_posed", "depth", "none"):
            raise ConfigError(
                f"cdl.reference must be cad, cad_posed, depth or none, got {cfg.cdl.reference!r}"
            )
        nonfinite = cfg.nonfinite_loss
        if nonfinite.action not in ("stop", "skip"):
            raise ConfigError(
                f"nonfinite_loss.action must be stop or skip, got {nonfinite.action!r}"
                f"{_suggest(str(nonfinite.action), ('stop', 'skip'))}"
            )
        if nonfinite.max_consecutive < 0 or not 0.0 <= nonfinite.max_fraction <= 1.0:
            raise ConfigError(
                "nonfinite_loss needs max_consecutive >= 0 and 0 <= max_fraction <= 1, got "
                f"{nonfinite.max_consecutive} and {nonfinite.max_fraction}"
            )
        if cfg.test_ckpt not in ("best", "last"):
            raise ConfigError(f"test_ckpt must be best or last, got {cfg.test_ckpt!r}")
        if not cfg.train and not cfg.test:
            raise ConfigError("train=false and test=false: nothing to do")
    if cfg.ckpt_path is not None and not Path(cfg.ckpt_path).is_file():
        raise ConfigError(f"ckpt_path={cfg.ckpt_path!r} is not a file")


def resolved_container(cfg: DictConfig) -> dict:
    """The config as plain Python with every ``${...}`` resolved (for loggers and outputs)."""
    cfg = cfg.copy()
    with open_dict(cfg):
        cfg.pop("hydra", None)
    return typing.cast(dict[str, Any], OmegaConf.to_container(cfg, resolve=True))
