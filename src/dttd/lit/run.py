"""What ``src/train.py`` and ``src/eval.py`` do, as functions of a composed config.

Kept out of the entry points so tests can call them in-process on configs composed with Hydra's
compose API, and so the entry points stay thin.
"""

from __future__ import annotations

import contextlib
import os
import time
import warnings
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import lightning.pytorch as pl
import torch
from hydra.core.hydra_config import HydraConfig
from hydra.utils import instantiate
from lightning.pytorch.callbacks import ModelCheckpoint
from lightning.pytorch.loggers import Logger, WandbLogger
from lightning.pytorch.utilities import rank_zero_info, rank_zero_only, rank_zero_warn
from omegaconf import DictConfig, OmegaConf, open_dict

from dttd.lit.callbacks import AtomicCheckpointIO
from dttd.lit.checkpoint import CheckpointError, load_module, read_checkpoint
from dttd.lit.config import (
    ConfigError,
    EvalConfig,
    TrainConfig,
    resolved_container,
    validate_config,
)
from dttd.lit.module import DTTDLitModule
from dttd.utils.console import print_config_tree, print_preset, print_summary

__all__ = [
    "CheckpointError",
    "evaluate",
    "load_run_config",
    "read_checkpoint",
    "train",
]


# --------------------------------------------------------------------------------------------
# Building blocks
# --------------------------------------------------------------------------------------------
def _instantiate_group(node: DictConfig | None) -> list[Any]:
    """Instantiate every ``_target_`` entry of a dict-of-objects group (callbacks, logger)."""
    if not node:
        return []
    return [instantiate(v) for v in node.values() if isinstance(v, DictConfig) and "_target_" in v]


def build_datamodule(data_cfg: DictConfig) -> pl.LightningDataModule:
    return instantiate(data_cfg)


def _module_kwargs(cfg: DictConfig) -> dict[str, Any]:
    resolved = resolved_container(cfg)
    return {
        "net": resolved["model"],
        "cdl": resolved["cdl"],
        "loss": resolved["loss"],
        "optim": resolved["optim"],
        "preset": str(cfg.preset),
        "baseline": bool(cfg.baseline),
        "nonfinite": resolved.get("nonfinite_loss"),
    }


def check_resume_config(path: str | Path, checkpoint: dict[str, Any], cfg: DictConfig) -> None:
    """Refuse to resume a checkpoint of another network; warn on other changed hyperparameters."""
    trained = checkpoint["hyper_parameters"]
    asked = _module_kwargs(cfg)
    net_diff = _diff(trained["net"], asked["net"])
    if net_diff:
        raise CheckpointError(
            f"{path}: the checkpoint is a {_variant(trained['net'])} network but this run "
            f"configures {_variant(asked['net'])} (differs in {net_diff}): resume with the "
            "checkpoint's own model config"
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


def _diff(a: Any, b: Any) -> list[str]:
    if not (isinstance(a, dict) and isinstance(b, dict)):
        return [""] if a != b else []
    return sorted(str(k) for k in set(a) | set(b) if a.get(k) != b.get(k))


def _build_loggers(cfg: DictConfig, resume_run_id: str | None) -> list[Logger]:
    """The configured loggers, started. W&B never blocks the run: an online W&B run without an
    API key or without a reachable server falls back to offline logging (with a warning), so the
    run goes on and its local outputs are written; ``wandb sync`` uploads it later."""
    if not cfg.get("logger"):
        return []
    logger_cfg = cfg.logger.copy()
    if resume_run_id and "wandb" in logger_cfg:
        with open_dict(logger_cfg):
            logger_cfg.wandb.id = resume_run_id
            logger_cfg.wandb.resume = "allow"
    hparams = resolved_container(cfg)
    loggers = []
    for node in logger_cfg.values():
        if not (isinstance(node, DictConfig) and "_target_" in node):
            continue
        if _is_wandb(node):
            loggers.append(_start_wandb(node, hparams))
            continue
        logger = instantiate(node)
        logger.log_hyperparams(hparams)
        loggers.append(logger)
    return loggers


#: Seconds to wait for the W&B server (connection probe, then ``wandb.init``) before going offline.
WANDB_CONNECT_TIMEOUT = 5.0
WANDB_INIT_TIMEOUT = 30  # WANDB_INIT_TIMEOUT in the environment wins


def _is_wandb(node: DictConfig) -> bool:
    return str(node.get("_target_", "")).rsplit(".", 1)[-1] == "WandbLogger"


def _wandb_offline(node: DictConfig) -> bool:
    mode = os.environ.get("WANDB_MODE", "").lower()
    return bool(node.get("offline")) or mode in ("offline", "dryrun", "disabled")


def _wandb_online_problem() -> str | None:
    """Why an online W&B run cannot start here (no API key, server unreachable), or None."""
    import netrc
    import socket
    from urllib.parse import urlsplit

    url = os.environ.get("WANDB_BASE_URL", "https://api.wandb.ai").rstrip("/")
    parts = urlsplit(url if "://" in url else f"https://{url}")
    host = parts.hostname or "api.wandb.ai"
    if not (os.environ.get("WANDB_API_KEY") or os.environ.get("WANDB_IDENTITY_TOKEN_FILE")):
        try:
            path = os.environ.get("NETRC") or os.path.join(os.path.expanduser("~"), ".netrc")
            found = netrc.netrc(path).authenticators(host) if os.path.isfile(path) else None
        except (OSError, netrc.NetrcParseError):
            found = None
        if not found:
            return f"no W&B API key for {host} (set WANDB_API_KEY or run `wandb login`)"
    if any(os.environ.get(v) for v in ("HTTPS_PROXY", "https_proxy", "HTTP_PROXY", "http_proxy",
                                       "ALL_PROXY", "all_proxy")):  # fmt: skip
        return None  # the connection goes through a proxy: let wandb.init (bounded) find out
    port = parts.port or (80 if parts.scheme == "http" else 443)
    try:
        with socket.create_connection((host, port), timeout=WANDB_CONNECT_TIMEOUT):
            return None
    except OSError as err:
        return f"the W&B server {url} is unreachable ({err})"


def _offline_wandb_node(node: DictConfig) -> DictConfig:
    offline = node.copy()
    with open_dict(offline):
        offline.offline = True
        offline.mode = "offline"  # explicit: wandb keeps the settings of a failed online start
        if "log_model" in offline:
            offline.log_model = False  # nothing can be uploaded offline
    return offline


def _start_wandb(node: DictConfig, hparams: dict) -> Logger:
    """A started W&B logger: online if asked and possible, else offline (with a warning)."""
    online = not _wandb_offline(node)
    problem = _wandb_online_problem() if online else None
    if problem:
        rank_zero_warn(f"W&B: {problem}; logging OFFLINE instead (upload later: wandb sync).")
        node, online = _offline_wandb_node(node), False
    if online:
        os.environ.setdefault("WANDB_INIT_TIMEOUT", str(WANDB_INIT_TIMEOUT))
    logger = instantiate(node)
    try:
        logger.log_hyperparams(hparams)  # starts the W&B run (wandb.init)
    except Exception as err:  # wandb raises UsageError, CommError, AuthenticationError, ...
        if not online:
            raise
        first = (str(err).strip().splitlines() or [""])[0]
        rank_zero_warn(
            f"W&B: the online run could not start ({type(err).__name__}: {first}); "
            "logging OFFLINE instead (upload later: wandb sync)."
        )
        _finish_wandb_quietly()
        logger = instantiate(_offline_wandb_node(node))
        logger.log_hyperparams(hparams)
    return logger


def _finish_wandb_quietly() -> None:
    try:
        import wandb

        if wandb.run is not None:
            wandb.finish(exit_code=1)
    except Exception:  # a failed online start may leave nothing to finish
        pass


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
    check_output_dir(output_dir)
    print_preset(cfg)
    if cfg.extras.print_config:
        print_config_tree(cfg, save_to=output_dir / "config_tree.log")
    if rank_zero_only.rank == 0:
        OmegaConf.save(resolved_container(cfg), output_dir / "config_resolved.yaml")
    if cfg.seed is not None:
        pl.seed_everything(int(cfg.seed), workers=True)
    return output_dir


class OutputDirError(ConfigError):
    """The run's output directory cannot hold the run: not creatable, not writable, disk full."""


class DiskFullError(OSError):
    """The disk filled up while the run wrote its outputs (the message names the directory)."""


#: A run refuses to start with less free space than this (MB) on its output directory's disk;
#: the environment variable DTTD_MIN_FREE_MB overrides it (0: no check).
MIN_FREE_MB = 100


def check_output_dir(output_dir: Path) -> None:
    """Create ``output_dir`` and make sure it is writable and has room, before any work starts."""
    import shutil
    import tempfile

    try:
        output_dir.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=output_dir)
        try:
            os.write(fd, b"x")
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(probe)
    except OSError as err:
        raise OutputDirError(
            f"the output directory {output_dir} is not writable: {err.strerror or err} "
            f"({err.filename or output_dir}). Choose another with hydra.run.dir=... (or "
            "paths.output_dir=...)."
        ) from None
    minimum = float(os.environ.get("DTTD_MIN_FREE_MB", MIN_FREE_MB))
    free_mb = shutil.disk_usage(output_dir).free / 2**20
    if minimum > 0 and free_mb < minimum:
        raise OutputDirError(
            f"the disk of the output directory {output_dir} is (nearly) full: {free_mb:.0f} MB "
            f"free, a run needs at least {minimum:.0f} MB for its checkpoints and tables. Free "
            "some space or choose another directory (DTTD_MIN_FREE_MB sets the minimum)."
        )


@contextlib.contextmanager
def disk_errors(output_dir: str | os.PathLike) -> Iterator[None]:
    """Turn "no space left on device" (and quota) errors into :class:`DiskFullError` naming the
    output directory, the file being written and the checkpoints that are still intact."""
    import errno
    import shutil

    try:
        yield
    except OSError as err:
        if err.errno not in (errno.ENOSPC, errno.EDQUOT) or isinstance(err, DiskFullError):
            raise
        out = Path(output_dir)
        try:
            free = f"{shutil.disk_usage(out).free / 2**20:.0f} MB free now"
        except OSError:
            free = "free space unknown"
        intact = sorted(str(p) for p in (out / "checkpoints").glob("*.ckpt"))
        kept = f"checkpoints written before, intact: {intact}" if intact else "no checkpoint yet"
        where = f" writing {err.filename}" if err.filename else ""
        raise DiskFullError(
            err.errno,
            f"disk full (no space left on device){where} while the run wrote its outputs under "
            f"{out} ({free}); the run stopped. The {kept}. Free some space and resume with "
            f"ckpt_path={out / 'checkpoints' / 'last.ckpt'}",
        ) from err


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
    output_dir = _prepare_run(cfg, TrainConfig)
    start = time.perf_counter()
    resume_id = None
    if cfg.ckpt_path:
        checkpoint = read_checkpoint(cfg.ckpt_path)
        check_resume_config(cfg.ckpt_path, checkpoint, cfg)
        resume_id = (checkpoint.get("dttd") or {}).get("wandb_run_id")
        del checkpoint
        rank_zero_info(f"Resuming from {cfg.ckpt_path} (W&B run id {resume_id})")

    dm = build_datamodule(cfg.data)
    module = DTTDLitModule(**_module_kwargs(cfg))
    module.output_dir = output_dir
    module.checkpoint_source = str(cfg.ckpt_path) if cfg.ckpt_path else None
    callbacks = [*_instantiate_group(cfg.get("callbacks")), *extra_callbacks]
    loggers = _build_loggers(cfg, resume_id)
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
    _finish(loggers)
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
        checkpoints={"last ckpt": summary["last_ckpt"], "best ckpt": summary["best_ckpt"]},
        test_summary=module.test_summary,
        extra_paths=[("W&B (offline)", d) for d in wandb_dir],
    )
    return summary


def checkpoint_run_dir(ckpt_path: str | Path) -> Path | None:
    """``<run>/checkpoints/last.ckpt`` -> ``<run>``, when ``<run>`` is a run's output directory."""
    ckpt = Path(ckpt_path).resolve()
    run_dir = ckpt.parent.parent
    if ckpt.parent.name == "checkpoints" and (run_dir / "config_resolved.yaml").is_file():
        return run_dir
    return None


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
    checkpoint = read_checkpoint(ckpt_path)
    hparams = checkpoint["hyper_parameters"]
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
    result: dict[str, Any] = {"output_dir": str(output_dir)}
    if cfg.get("frames_dir"):
        from dttd.lit.predict import predict_frames

        module = load_module(ckpt_path, checkpoint)
        module.output_dir = output_dir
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
    # Lightning reads the weights itself (weights_only, after the DataModule sets the classes).
    module = DTTDLitModule(**{k: v for k, v in hparams.items() if k != "num_classes"})
    module.output_dir = output_dir
    module.run_info = {"tested_checkpoint": str(ckpt_path)}
    dm = build_datamodule(cfg.data)
    loggers = _build_loggers(cfg, None)
    trainer = _make_trainer(cfg, [], loggers)
    trainer.test(module, datamodule=dm, ckpt_path=str(ckpt_path), weights_only=True)
    _finish(loggers)
    result["metrics"] = _scalars(trainer.callback_metrics)
    result["test"] = module.test_summary
    print_summary(
        output_dir=output_dir,
        checkpoints={"checkpoint": str(ckpt_path)},
        test_summary=module.test_summary,
    )
    return result
