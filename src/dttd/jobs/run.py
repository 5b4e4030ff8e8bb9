"""What ``src/train.py`` and ``src/eval.py`` do, as functions of a composed config.

Kept out of the entry points so tests can call them in-process on configs composed with Hydra's
compose API, and so the entry points stay thin.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Sequence
from pathlib import Path
from typing import Any, cast

import lightning.pytorch as pl
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import WandbLogger
from lightning.pytorch.utilities import rank_zero_info, rank_zero_only, rank_zero_warn
from omegaconf import DictConfig, OmegaConf, open_dict

from dttd.checkpoint import (
    CheckpointError,
    checkpoint_run_dir,
    load_run_config,
    read_checkpoint,
)
from dttd.jobs.console import print_config_tree, print_preset, print_summary
from dttd.lit.callbacks import AtomicCheckpointIO
from dttd.lit.config import (
    ConfigError,
    EvalConfig,
    TrainConfig,
    resolved_container,
    validate_config,
)
from dttd.lit.disk import check_output_dir
from dttd.lit.loggers import build_loggers, finish_loggers
from dttd.lit.module import DTTDLitModule
from dttd.models.contract import full_model_config, model_label, without_retired_args

__all__ = ["evaluate", "train"]


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------
def _instantiate_group(node: DictConfig | None) -> list[Any]:
    """Instantiate every ``_target_`` entry of a dict-of-objects group (callbacks, logger); an
    entry whose factory returns None (a feature switched off by its value) is left out."""
    if not node:
        return []
    built = [instantiate(v) for v in node.values() if isinstance(v, DictConfig) and "_target_" in v]
    return [obj for obj in built if obj is not None]


def build_datamodule(data_cfg: DictConfig) -> pl.LightningDataModule:
    return instantiate(data_cfg)


def _module_kwargs(resolved: dict[str, Any]) -> dict[str, Any]:
    """DTTDLitModule's arguments from the resolved config (:func:`resolved_container`)."""
    return {
        "net": full_model_config(resolved["model"]),
        "cdl": resolved["cdl"],
        "loss": resolved["loss"],
        "optim": resolved["optim"],
        "preset": str(resolved["preset"]),
        "baseline": bool(resolved["baseline"]),
        "nonfinite": resolved.get("nonfinite_loss"),
    }


def check_resume_config(
    path: str | Path,
    checkpoint: dict[str, Any],
    cfg: DictConfig,
    resolved: dict[str, Any] | None = None,
) -> None:
    """Refuse to resume a checkpoint of another network; warn on other changed hyperparameters.
    ``resolved``: ``cfg`` already resolved (:func:`resolved_container`), when the caller has it."""
    trained = checkpoint["hyper_parameters"]
    asked = _module_kwargs(resolved if resolved is not None else resolved_container(cfg))
    try:
        trained_net = without_retired_args(trained["net"])  # an earlier version's checkpoint
    except ValueError as err:
        raise CheckpointError(f"{path}: {err}") from None
    net_diff = _diff(trained_net, asked["net"])
    if net_diff:
        raise CheckpointError(
            f"{path}: the checkpoint is a {model_label(trained['net'])} network but this run "
            f"configures {model_label(asked['net'])} (differs in {net_diff}): resume with the "
            "checkpoint's own model config"
        )
    old_scale = dict((trained.get("optim") or {}).get("lr_scale") or {})
    new_scale = dict((asked.get("optim") or {}).get("lr_scale") or {})
    if sorted(old_scale) != sorted(new_scale):
        groups = [len(s.get("param_groups", [])) for s in checkpoint.get("optimizer_states", [])]
        raise CheckpointError(
            f"{path}: the checkpoint's optimiser was built with optim.lr_scale={old_scale} "
            f"({groups[0] if groups else '?'} parameter groups), this run asks for "
            f"optim.lr_scale={new_scale}, which groups the parameters differently, so its "
            f"optimiser state cannot be resumed. Resume with optim.lr_scale="
            f"{_override_value(old_scale)}, or start a new run"
        )
    changed: dict[str, str] = {}
    for key in ("cdl", "loss", "optim", "preset"):
        if key in trained and trained[key] != asked.get(key):
            for sub in _diff(trained[key], asked[key]):
                old = trained[key].get(sub) if sub else trained[key]
                new = asked[key].get(sub) if sub else asked[key]
                changed[f"{key}.{sub}" if sub else key] = f"{old!r} -> {new!r}"
    if changed:
        rank_zero_warn(f"{path}: resuming with changed settings (checkpoint -> now): {changed}")


def _override_value(mapping: dict[str, Any]) -> str:
    """A mapping as a Hydra command-line value: ``{a: 1.0}`` -> ``'{a:1.0}'``."""
    return "'{" + ",".join(f"{k}:{v}" for k, v in mapping.items()) + "}'"


def _diff(a: Any, b: Any) -> list[str]:
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return [""] if a != b else []
    return sorted(str(k) for k in set(a) | set(b) if a.get(k) != b.get(k))


def _prepare_run(cfg: DictConfig, schema: type) -> tuple[Path, dict[str, Any]]:
    """Validate, print and save the config; seed; return the run's output directory and the
    resolved config (resolved once: the saved file, the module and the loggers all get it)."""
    validate_config(cfg, schema)
    resolved = resolved_container(cfg)
    if cfg.extras.ignore_warnings:
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=".*recommended to use `self.log.*sync_dist.*")
    output_dir = Path(cfg.paths.output_dir)
    check_output_dir(output_dir)
    print_preset(cfg)
    if cfg.extras.print_config:
        print_config_tree(cfg, save_to=output_dir / "config_tree.log")
    # `rank` is set on the function at import by lightning; its overloaded stub lacks it
    if rank_zero_only.rank == 0:  # type: ignore[attr-defined]
        OmegaConf.save(resolved, output_dir / "config_resolved.yaml")
    if cfg.seed is not None:
        pl.seed_everything(int(cfg.seed), workers=True)
    return output_dir, resolved


def _checkpoint_paths(trainer: pl.Trainer) -> tuple[str | None, str | None]:
    """(best by the monitored metric, latest) checkpoint files written by this run."""
    best = latest = None
    for cb in trainer.checkpoint_callbacks:
        if not isinstance(cb, ModelCheckpoint) or not cb.best_model_path:
            continue
        if cb.monitor is None:
            latest = cb.best_model_path
        else:
            best = cb.best_model_path
        latest = latest or (cb.last_model_path or None)
    return best, latest


def _scalars(metrics: dict) -> dict[str, float]:
    return {k: float(v) for k, v in metrics.items() if torch.as_tensor(v).numel() == 1}


def resolve_precision(trainer_cfg: DictConfig) -> DictConfig:
    """``trainer.precision=auto`` -> what this machine runs best (:func:`auto_precision`)."""
    if str(trainer_cfg.get("precision")) != "auto":
        return trainer_cfg
    from dttd.utils.hardware import auto_precision, describe_cpu

    resolved = trainer_cfg.copy()
    with open_dict(resolved):
        resolved.precision = auto_precision(str(trainer_cfg.get("accelerator", "cpu")))
    rank_zero_info(f"trainer.precision=auto -> {resolved.precision} ({describe_cpu()})")
    return resolved


def _make_trainer(cfg: DictConfig, callbacks: list, loggers: list) -> pl.Trainer:
    return instantiate(
        resolve_precision(cfg.trainer),
        callbacks=callbacks,
        logger=loggers if loggers else False,
        plugins=[AtomicCheckpointIO()],
    )


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------
def train(cfg: DictConfig, extra_callbacks: Sequence[pl.Callback] = ()) -> dict[str, Any]:
    """Fit (optionally resuming from ``cfg.ckpt_path``) and test; return the figures and paths."""
    _continue_in_run_dir(cfg)
    output_dir, resolved = _prepare_run(cfg, TrainConfig)
    start = time.perf_counter()
    resume_id = None
    if cfg.ckpt_path:
        checkpoint = read_checkpoint(cfg.ckpt_path)
        check_resume_config(cfg.ckpt_path, checkpoint, cfg, resolved)
        resume_id = (checkpoint.get("dttd") or {}).get("wandb_run_id")
        del checkpoint
        rank_zero_info(f"Resuming from {cfg.ckpt_path} (W&B run id {resume_id})")

    dm = build_datamodule(cfg.data)
    module = DTTDLitModule(**_module_kwargs(resolved))
    module.output_dir = output_dir
    module.checkpoint_source = str(cfg.ckpt_path) if cfg.ckpt_path else None
    callbacks = [*_instantiate_group(cfg.get("callbacks")), *extra_callbacks]
    loggers = build_loggers(cfg, resume_id, resolved)
    trainer = _make_trainer(cfg, callbacks, loggers)

    if cfg.train:
        trainer.fit(module, datamodule=dm, ckpt_path=cfg.ckpt_path, weights_only=True)
    fit_seconds = time.perf_counter() - start
    skipped = module.nonfinite_skipped
    metrics = _scalars(trainer.callback_metrics)  # the test stage replaces callback_metrics
    # Read now: testing from a checkpoint restores the callbacks' state of that moment.
    best_ckpt, last_ckpt = _checkpoint_paths(trainer)
    tested_ckpt = None
    if cfg.test:
        if cfg.train:
            tested_ckpt = (best_ckpt if cfg.test_ckpt == "best" else None) or last_ckpt
        else:
            tested_ckpt = cfg.ckpt_path
        module.run_info = {
            "tested_checkpoint": tested_ckpt,
            "fit_seconds": round(fit_seconds, 1),
            "epochs_trained": trainer.current_epoch,
            "global_step": trainer.global_step,
            "nonfinite_skipped": skipped,
        }
        trainer.test(module, datamodule=dm, ckpt_path=tested_ckpt, weights_only=True)
    finish_loggers(loggers)
    summary = {
        "output_dir": str(output_dir),
        "last_ckpt": last_ckpt,
        "best_ckpt": best_ckpt,
        "tested_ckpt": tested_ckpt,
        "metrics": {**metrics, **_scalars(trainer.callback_metrics)},
        "test": module.test_summary,
        "nonfinite_skipped": skipped,
        "seconds": round(time.perf_counter() - start, 1),
    }
    wandb_dir = [str(lg.save_dir) + "/wandb" for lg in loggers if isinstance(lg, WandbLogger)]
    print_summary(
        output_dir=output_dir,
        checkpoints={"last ckpt": last_ckpt, "best ckpt": best_ckpt},
        test_summary=module.test_summary,
        extra_paths=[("W&B (offline)", d) for d in wandb_dir],
    )
    return summary


def _continue_in_run_dir(cfg: DictConfig) -> None:
    """Point ``paths.output_dir`` at the resumed run's own directory (``resume_in_place``).

    Checkpoints, tables and loggers then continue where the interrupted run left them, and
    Lightning keeps the best-checkpoint state (it drops it when the checkpoint dir changes), so a
    resumed run ends exactly as an uninterrupted one. This invocation's Hydra directory keeps
    only its own launch log.
    """
    if not cfg.get("ckpt_path") or not cfg.get("resume_in_place", True) or not cfg.get("train"):
        return
    run_dir = checkpoint_run_dir(cfg.ckpt_path)
    here = Path(cfg.paths.output_dir).resolve()
    if run_dir is None or run_dir == here:
        return
    rank_zero_info(f"Resuming in the run's own directory {run_dir} (resume_in_place=true)")
    # Lightning warns about a non-empty checkpoint dir; here that is the point.
    warnings.filterwarnings("ignore", message=r"Checkpoint directory .* exists and is not empty")
    with open_dict(cfg):
        cfg.paths.output_dir = str(run_dir)


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------
#: Eval overrides that would change what the checkpoint *is* (rejected when they conflict).
_MODEL_OVERRIDES = ("model", "gff", "cdl", "loss", "optim", "preset")
#: Data keys that are part of the model's input contract: always taken from the training run.
_INPUT_KEYS = ("num_points", "crop_size", "num_model_points")


def _user_overrides() -> list[str]:
    try:
        return list(HydraConfig.get().overrides.task)
    except ValueError:  # composed without a Hydra run (tests): no command line
        return []


def _override_key(override: str) -> str:
    return override.lstrip("~+").split("=", 1)[0].split("@", 1)[0]


def _plain_dict(node: DictConfig) -> dict[str, Any]:
    return cast(dict[str, Any], OmegaConf.to_container(node, resolve=True))


def merge_eval_config(cfg: DictConfig, run_cfg: DictConfig, overrides: Sequence[str]) -> DictConfig:
    """The training run's config with the eval run's paths, trainer, logger and data overrides.

    Raises ``ConfigError`` if an override asks for a different model than the checkpoint's.
    """
    run_cfg = run_cfg.copy()
    with open_dict(run_cfg):  # a run of an earlier version: the arguments its network dropped
        try:
            run_cfg.model = OmegaConf.create(without_retired_args(_plain_dict(run_cfg.model)))
        except ValueError as err:
            raise ConfigError(f"the checkpoint's network: {err}") from None
    model_overrides = [o for o in overrides if _override_key(o).split(".")[0] in _MODEL_OVERRIDES]
    if model_overrides:
        probe = cfg.copy()  # the asked model in the run's own context (its cdl: the decoder)
        with open_dict(probe):
            probe.cdl = run_cfg.get("cdl")
        asked = full_model_config(_plain_dict(probe.model))
        trained = full_model_config(_plain_dict(run_cfg.model))
        if asked != trained:
            diff = sorted(k for k in set(asked) | set(trained) if asked.get(k) != trained.get(k))
            raise ConfigError(
                f"the checkpoint was trained as {model_label(trained)}, but the overrides "
                f"{model_overrides} ask for {model_label(asked)} (differs in {diff}). "
                "src/eval.py evaluates a checkpoint with its own training config: drop those "
                "overrides."
            )
    merged = run_cfg.copy()
    with open_dict(merged):
        for key in ("paths", "trainer", "logger", "task_name", "tags", "seed", "extras"):
            merged[key] = cfg.get(key)
        for key in ("ckpt_path", "baseline", "frames_dir", "frames_list", "overlays"):
            merged[key] = cfg.get(key)
        data_overrides = [o for o in overrides if _override_key(o).split(".")[0] == "data"]
        if any(_override_key(o) == "data" for o in data_overrides):
            # Another data source: take it, but keep the model's input contract.
            data = cfg.data.copy()
            for key in _INPUT_KEYS:
                if key in run_cfg.data:
                    data[key] = run_cfg.data[key]
            merged.data = data
        else:
            for o in data_overrides:
                key, value = o.lstrip("~+").split("=", 1)
                if key.split(".", 1)[1] in _INPUT_KEYS:
                    raise ConfigError(f"{key} is fixed by the checkpoint's training config")
                OmegaConf.update(merged, key, OmegaConf.from_dotlist([f"v={value}"]).v, merge=True)
        # Training-only parts: an evaluation builds no callbacks (and a run of an earlier
        # version may name callbacks this one no longer has).
        for key in ("train", "test", "test_ckpt", "callbacks"):
            merged.pop(key, None)
    return merged


def evaluate(cfg: DictConfig, overrides: Sequence[str] | None = None) -> dict[str, Any]:
    """Test a checkpoint on the test split (and/or predict on unlabeled frames).

    ``overrides``: what the user changed on the command line (default: this Hydra run's); a
    ``data`` override takes the composed data config instead of the training run's."""
    ckpt_path = cfg.get("ckpt_path")
    if not ckpt_path or not Path(str(ckpt_path)).is_file():
        raise ConfigError(f"ckpt_path={ckpt_path!r}: give the checkpoint of a training run")
    checkpoint = read_checkpoint(ckpt_path)
    hparams = checkpoint["hyper_parameters"]
    try:
        recorded_net = without_retired_args(hparams["net"])  # an earlier version's checkpoint
    except ValueError as err:
        raise CheckpointError(f"{ckpt_path}: {err}") from None
    run_cfg = load_run_config(ckpt_path)
    if run_cfg is None:
        # No saved run config next to the checkpoint: its hyperparameters define the model.
        with open_dict(cfg):
            cfg.model = OmegaConf.create(full_model_config(recorded_net))
            cfg.data.num_points = hparams["net"]["num_points"]
    else:
        cfg = merge_eval_config(
            cfg, run_cfg, _user_overrides() if overrides is None else list(overrides)
        )
        trained_net = full_model_config(recorded_net)
        composed = full_model_config(_plain_dict(cfg.model))
        if composed != trained_net:
            raise ConfigError(
                f"{ckpt_path}: the run's saved config ({model_label(composed)}) does not match the "
                f"checkpoint's hyperparameters ({model_label(trained_net)})"
            )
    output_dir, resolved = _prepare_run(cfg, EvalConfig)
    result: dict[str, Any] = {"output_dir": str(output_dir)}
    if cfg.get("frames_dir"):
        from dttd.checkpoint import load_trained
        from dttd.inference.frames import predict_frames
        from dttd.inference.predictor import PosePredictor

        predictor = PosePredictor.from_module(*load_trained(ckpt_path, checkpoint))
        result["predictions"] = predict_frames(
            predictor,
            frames_dir=cfg.frames_dir,
            frames_list=cfg.frames_list,
            output_dir=output_dir / "predictions",
            overlays=bool(cfg.overlays),
        )
        print_summary(
            output_dir=output_dir,
            checkpoints={"checkpoint": str(ckpt_path)},
            test_summary=None,
            extra_paths=[("predictions", str(output_dir / "predictions"))],
        )
        return result
    # Lightning reads the weights itself (weights_only, after the DataModule sets the classes).
    module = DTTDLitModule(**{k: v for k, v in hparams.items() if k != "num_classes"})
    module.output_dir = output_dir
    module.run_info = {"tested_checkpoint": str(ckpt_path)}
    dm = build_datamodule(cfg.data)
    loggers = build_loggers(cfg, None, resolved)
    trainer = _make_trainer(cfg, [], loggers)
    trainer.test(module, datamodule=dm, ckpt_path=str(ckpt_path), weights_only=True)
    finish_loggers(loggers)
    result["metrics"] = _scalars(trainer.callback_metrics)
    result["test"] = module.test_summary
    print_summary(
        output_dir=output_dir,
        checkpoints={"checkpoint": str(ckpt_path)},
        test_summary=module.test_summary,
    )
    return result
