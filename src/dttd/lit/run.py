"""What ``src/train.py`` and ``src/eval.py`` do, as functions of a composed config.

Kept out of the entry points so tests can call them in-process on configs composed with Hydra's
compose API, and so the entry points stay thin.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
import torch.distributed as dist
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import Logger, WandbLogger
from lightning.pytorch.overrides.distributed import UnrepeatedDistributedSampler
from lightning.pytorch.utilities import rank_zero_info, rank_zero_only
from omegaconf import DictConfig, OmegaConf, open_dict
from torch.utils.data import DataLoader

from dttd.lit.callbacks import AtomicCheckpointIO
from dttd.lit.config import (
    ConfigError,
    EvalConfig,
    TrainConfig,
    resolved_container,
    validate_config,
)
from dttd.lit.module import DTTDLitModule
from dttd.utils.console import print_config_tree, print_preset, print_summary

__all__ = ["evaluate", "load_run_config", "train"]


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------
def _instantiate_group(node: DictConfig | None) -> list[Any]:
    """Instantiate every ``_target_`` entry of a dict-of-objects group (callbacks, logger)."""
    if not node:
        return []
    return [instantiate(v) for v in node.values() if isinstance(v, DictConfig) and "_target_" in v]


def _without_padding(make_loader: Callable[[], Any]) -> Callable[[], Any]:
    """Wrap a ``*_dataloader`` hook so that, under DDP, every instance is evaluated exactly once.

    Lightning's DistributedSampler pads the last ranks with duplicates of the first samples,
    which would change pooled metrics; the unrepeated sampler splits without padding (ranks may
    get one batch fewer; the module never synchronises per step in evaluation).
    """

    def hook():
        loader = make_loader()
        if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
            return loader
        if not isinstance(loader, DataLoader):
            return loader
        sampler = UnrepeatedDistributedSampler(
            loader.dataset,
            num_replicas=dist.get_world_size(),
            rank=dist.get_rank(),
            shuffle=False,
        )
        return DataLoader(
            loader.dataset,
            batch_size=loader.batch_size,
            sampler=sampler,
            num_workers=loader.num_workers,
            collate_fn=loader.collate_fn,
            pin_memory=loader.pin_memory,
            drop_last=False,
            worker_init_fn=loader.worker_init_fn,
            persistent_workers=loader.persistent_workers,
        )

    return hook


def build_datamodule(data_cfg: DictConfig) -> pl.LightningDataModule:
    dm = instantiate(data_cfg)
    dm.val_dataloader = _without_padding(dm.val_dataloader)
    dm.test_dataloader = _without_padding(dm.test_dataloader)
    return dm


def _module_kwargs(cfg: DictConfig) -> dict[str, Any]:
    resolved = resolved_container(cfg)
    return {
        "net": resolved["model"],
        "cdl": resolved["cdl"],
        "loss": resolved["loss"],
        "optim": resolved["optim"],
        "preset": str(cfg.preset),
        "baseline": bool(cfg.baseline),
    }


def _read_checkpoint(path: str | Path) -> dict[str, Any]:
    # Our own checkpoints hold plain Python + tensors + numpy RNG state: not weights-only.
    return torch.load(path, map_location="cpu", weights_only=False)


def _build_loggers(cfg: DictConfig, resume_run_id: str | None) -> list[Logger]:
    if not cfg.get("logger"):
        return []
    logger_cfg = cfg.logger.copy()
    if resume_run_id and "wandb" in logger_cfg:
        with open_dict(logger_cfg):
            logger_cfg.wandb.id = resume_run_id
            logger_cfg.wandb.resume = "allow"
    loggers = _instantiate_group(logger_cfg)
    hparams = resolved_container(cfg)
    for logger in loggers:
        logger.log_hyperparams(hparams)
    return loggers


def _finish(loggers: Sequence[Logger]) -> None:
    """Flush and close the loggers (a W&B run is finished so its files are complete)."""
    for logger in loggers:
        logger.finalize("success")
        if isinstance(logger, WandbLogger) and rank_zero_only.rank == 0:
            logger.experiment.finish()


def _prepare_run(cfg: DictConfig, schema: type) -> Path:
    """Validate, print and save the config; seed; return the run's output directory."""
    validate_config(cfg, schema)
    if cfg.extras.ignore_warnings:
        warnings.filterwarnings("ignore", message=".*does not have many workers.*")
        warnings.filterwarnings("ignore", message=".*recommended to use `self.log.*sync_dist.*")
    output_dir = Path(cfg.paths.output_dir)
    output_dir.mkdir(parents=True, exist_ok=True)
    print_preset(cfg)
    if cfg.extras.print_config:
        print_config_tree(cfg, save_to=output_dir / "config_tree.log")
    if rank_zero_only.rank == 0:
        OmegaConf.save(resolved_container(cfg), output_dir / "config_resolved.yaml")
    if cfg.seed is not None:
        pl.seed_everything(int(cfg.seed), workers=True)
    return output_dir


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


def _make_trainer(cfg: DictConfig, callbacks: list, loggers: list) -> pl.Trainer:
    return instantiate(
        cfg.trainer,
        callbacks=callbacks,
        logger=loggers if loggers else False,
        plugins=[AtomicCheckpointIO()],
    )


# --------------------------------------------------------------------------------------------
# Training
# --------------------------------------------------------------------------------------------
def train(cfg: DictConfig, extra_callbacks: Sequence[pl.Callback] = ()) -> dict[str, Any]:
    """Fit (optionally resuming from ``cfg.ckpt_path``) and test; return the figures and paths."""
    output_dir = _prepare_run(cfg, TrainConfig)
    start = time.perf_counter()
    resume_id = None
    if cfg.ckpt_path:
        resume_id = _read_checkpoint(cfg.ckpt_path).get("dttd", {}).get("wandb_run_id")
        rank_zero_info(f"Resuming from {cfg.ckpt_path} (W&B run id {resume_id})")

    dm = build_datamodule(cfg.data)
    module = DTTDLitModule(**_module_kwargs(cfg))
    module.output_dir = output_dir
    callbacks = [*_instantiate_group(cfg.get("callbacks")), *extra_callbacks]
    loggers = _build_loggers(cfg, resume_id)
    trainer = _make_trainer(cfg, callbacks, loggers)

    if cfg.train:
        trainer.fit(module, datamodule=dm, ckpt_path=cfg.ckpt_path)
    fit_seconds = time.perf_counter() - start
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
        }
        trainer.test(module, datamodule=dm, ckpt_path=tested_ckpt, weights_only=False)
    _finish(loggers)
    summary = {
        "output_dir": str(output_dir),
        "last_ckpt": last_ckpt,
        "best_ckpt": best_ckpt,
        "tested_ckpt": tested_ckpt,
        "metrics": {**metrics, **_scalars(trainer.callback_metrics)},
        "test": module.test_summary,
        "seconds": round(time.perf_counter() - start, 1),
    }
    wandb_dir = [str(lg.save_dir) + "/wandb" for lg in loggers if isinstance(lg, WandbLogger)]
    print_summary(
        output_dir=output_dir,
        checkpoints={"last ckpt": summary["last_ckpt"], "best ckpt": summary["best_ckpt"]},
        test_summary=module.test_summary,
        extra_paths=[("W&B (offline)", d) for d in wandb_dir],
    )
    return summary


# --------------------------------------------------------------------------------------------
# Evaluation
# --------------------------------------------------------------------------------------------
#: Eval overrides that would change what the checkpoint *is* (rejected when they conflict).
_MODEL_OVERRIDES = ("model", "gff", "cdl", "loss", "optim", "preset")
#: Data keys that are part of the model's input contract: always taken from the training run.
_INPUT_KEYS = ("num_points", "crop_size", "num_model_points")


def load_run_config(ckpt_path: str | Path) -> DictConfig | None:
    """The composed config saved by the training run that wrote ``ckpt_path``, if any.

    ``<run>/checkpoints/x.ckpt`` -> ``<run>/.hydra/config.yaml``.
    """
    run_dir = Path(ckpt_path).resolve().parent.parent
    path = run_dir / ".hydra" / "config.yaml"
    return OmegaConf.load(path) if path.is_file() else None


def _user_overrides() -> list[str]:
    try:
        return list(HydraConfig.get().overrides.task)
    except ValueError:  # composed without a Hydra run (tests): no command line
        return []


def _override_key(override: str) -> str:
    return override.lstrip("~+").split("=", 1)[0].split("@", 1)[0]


def merge_eval_config(cfg: DictConfig, run_cfg: DictConfig, overrides: Sequence[str]) -> DictConfig:
    """The training run's config with the eval run's paths, trainer, logger and data overrides.

    Raises ``ConfigError`` if an override asks for a different model than the checkpoint's.
    """
    model_overrides = [o for o in overrides if _override_key(o).split(".")[0] in _MODEL_OVERRIDES]
    if model_overrides:
        asked = OmegaConf.to_container(cfg.model, resolve=True)
        trained = OmegaConf.to_container(run_cfg.model, resolve=True)
        if asked != trained:
            diff = sorted(k for k in set(asked) | set(trained) if asked.get(k) != trained.get(k))
            raise ConfigError(
                f"the checkpoint was trained as {_variant(trained)}, but the overrides "
                f"{model_overrides} ask for {_variant(asked)} (differs in {diff}). "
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
        for key in ("train", "test", "test_ckpt"):
            merged.pop(key, None)
    return merged


def _variant(model: dict) -> str:
    gff = "+GFF" if model.get("gff") else ""
    return f"m{model.get('modality_layers')}p{model.get('pointwise_layers')}{gff}"


def evaluate(cfg: DictConfig) -> dict[str, Any]:
    """Test a checkpoint on the test split (and/or predict on unlabeled frames)."""
    ckpt_path = cfg.get("ckpt_path")
    if not ckpt_path or not Path(str(ckpt_path)).is_file():
        raise ConfigError(f"ckpt_path={ckpt_path!r}: give the checkpoint of a training run")
    checkpoint = _read_checkpoint(ckpt_path)
    hparams = checkpoint.get("hyper_parameters")
    if hparams is None:
        raise ConfigError(f"{ckpt_path} holds no hyper_parameters: not a DTTDLitModule checkpoint")
    run_cfg = load_run_config(ckpt_path)
    if run_cfg is None:
        # No saved run config next to the checkpoint: its hyperparameters define the model.
        with open_dict(cfg):
            cfg.model = OmegaConf.merge(cfg.model, hparams["net"])
            cfg.data.num_points = hparams["net"]["num_points"]
    else:
        cfg = merge_eval_config(cfg, run_cfg, _user_overrides())
        trained_net = {k: v for k, v in hparams["net"].items()}
        composed = OmegaConf.to_container(cfg.model, resolve=True)
        if composed != trained_net:
            raise ConfigError(
                f"{ckpt_path}: the run's saved config ({_variant(composed)}) does not match the "
                f"checkpoint's hyperparameters ({_variant(trained_net)})"
            )
    output_dir = _prepare_run(cfg, EvalConfig)
    module = DTTDLitModule(**{k: v for k, v in hparams.items() if k != "num_classes"})
    module.output_dir = output_dir
    module.run_info = {"tested_checkpoint": str(ckpt_path)}
    result: dict[str, Any] = {"output_dir": str(output_dir)}
    if cfg.get("frames_dir"):
        from dttd.lit.predict import predict_frames

        num_classes = checkpoint.get("dttd", {}).get("num_classes") or hparams.get("num_classes")
        module.build(int(num_classes))
        module.load_state_dict(checkpoint["state_dict"])
        result["predictions"] = predict_frames(
            module,
            frames_dir=cfg.frames_dir,
            frames_list=cfg.frames_list,
            data_cfg=cfg.data,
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
    dm = build_datamodule(cfg.data)
    loggers = _build_loggers(cfg, None)
    trainer = _make_trainer(cfg, [], loggers)
    trainer.test(module, datamodule=dm, ckpt_path=str(ckpt_path), weights_only=False)
    _finish(loggers)
    result["metrics"] = _scalars(trainer.callback_metrics)
    result["test"] = module.test_summary
    print_summary(
        output_dir=output_dir,
        checkpoints={"checkpoint": str(ckpt_path)},
        test_summary=module.test_summary,
    )
    return result
