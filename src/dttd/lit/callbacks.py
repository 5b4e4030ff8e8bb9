"""Training callbacks and plugins: the DenseFusion-style decay, plain-text progress, atomic
checkpoint writes."""

from __future__ import annotations

import logging
import os
import sys
import time
from pathlib import Path
from typing import Any, Literal

import lightning.pytorch as pl
import torch
from lightning.fabric.utilities.cloud_io import get_filesystem
from lightning.pytorch.plugins.io import TorchCheckpointIO

from dttd.lit.schedule import WarmupCosineLR
from dttd.utils.io import atomic_path, atomic_write_text, remove_temporaries

__all__ = [
    "AtomicCheckpointIO",
    "DenseFusionDecay",
    "LearningCurve",
    "RefineStart",
    "TextProgress",
]


class DenseFusionDecay(pl.Callback):
    """When the mean validation ADD(S) falls below ``margin``, decay lr, min lr and ``w``.

    DenseFusion / DTTDNet schedule: on a decay, the schedule's lr and min lr and the confidence
    weight ``w`` of the ADD loss are multiplied by ``factor`` (0.3) and the margin shrinks by
    ``margin_factor`` (0.8), so later, finer improvements trigger further decays.

    The criterion is ``monitor`` (default ``val/add_mean``: the mean over validation instances of
    the ADD(S) distance of the predicted pose, in metres, from ``PoseMetrics`` over the full
    evaluation model points). ``margin``, the number of decays and their epochs are in this
    callback's ``state_dict``; the scheduler's ``scale`` and the loss's ``w`` are saved by the
    scheduler and the LightningModule, so a resumed run decays exactly like an uninterrupted one.
    """

    def __init__(
        self,
        margin: float = 0.033,
        factor: float = 0.3,
        margin_factor: float = 0.8,
        monitor: str = "val/add_mean",
    ) -> None:
        if margin <= 0 or not 0 < factor <= 1 or not 0 < margin_factor <= 1:
            raise ValueError(
                f"need margin > 0 and factors in (0, 1]: {margin}, {factor}, {margin_factor}"
            )
        self.margin = float(margin)
        self.factor = float(factor)
        self.margin_factor = float(margin_factor)
        self.monitor = monitor
        self.decay_epochs: list[int] = []

    @property
    def state_key(self) -> str:
        return "DenseFusionDecay"

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.sanity_checking or self.monitor not in trainer.callback_metrics:
            return
        value = float(trainer.callback_metrics[self.monitor])
        if not value < self.margin:
            return
        schedulers = [
            cfg.scheduler
            for cfg in trainer.lr_scheduler_configs
            if isinstance(cfg.scheduler, WarmupCosineLR)
        ]
        for scheduler in schedulers:
            scheduler.decay(self.factor)
        loss_fn = getattr(pl_module, "loss_fn", None)
        if loss_fn is not None and hasattr(loss_fn, "w"):
            loss_fn.w = float(loss_fn.w) * self.factor
        if trainer.is_global_zero:  # into the run's log file, beside the progress lines
            logging.getLogger("dttd.progress").info(
                f"[decay] epoch {trainer.current_epoch}: {self.monitor}={value:.4f} m < margin "
                f"{self.margin:.4f} m -> lr, min lr and w x{self.factor}; margin "
                f"x{self.margin_factor}"
            )
        self.margin *= self.margin_factor
        self.decay_epochs.append(int(trainer.current_epoch))

    def state_dict(self) -> dict[str, Any]:
        return {"margin": self.margin, "decay_epochs": list(self.decay_epochs)}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.margin = float(state_dict["margin"])
        self.decay_epochs = list(state_dict["decay_epochs"])


class RefineStart(pl.Callback):
    """Start a refining network's refiner once the mean validation ADD(S) is below ``margin``.

    DenseFusion's schedule: the iterative refiner is trained only once the estimator is good
    (the release: ``refine_margin`` 0.013 m on YCB-Video); from then on the estimator is frozen
    (:meth:`~dttd.models.DenseFusion.start_refinement`). A network without a refiner (no
    ``start_refinement``, or ``refine_iterations`` 0) is left alone. Whether refinement has
    started is saved with the weights (the network's ``refine_active`` buffer), so a resumed
    run goes on refining.
    """

    def __init__(self, margin: float = 0.013, monitor: str = "val/add_mean") -> None:
        if margin <= 0:
            raise ValueError(f"need a refine margin > 0 (metres), got {margin}")
        self.margin, self.monitor = float(margin), monitor

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        net = getattr(pl_module, "net", None)
        if (
            net is None
            or trainer.sanity_checking
            or self.monitor not in trainer.callback_metrics
            or getattr(net, "refiner", None) is None
            or bool(net.refine_active)
        ):
            return
        value = float(trainer.callback_metrics[self.monitor])
        if value < self.margin:
            net.start_refinement()
            message = (
                f"[refine] epoch {trainer.current_epoch}: {self.monitor}={value:.4f} m < margin "
                f"{self.margin:.4f} m -> the estimator is frozen and the refiner trains"
            )
            if trainer.is_global_zero:  # into the run's log file too, beside the progress lines
                logging.getLogger("dttd.progress").info(message)


class TextProgress(pl.Callback):
    """Plain progress lines through ``logging`` (logger ``dttd.progress``) for non-terminal output.

    The rich progress bar draws nothing useful when stdout is not a terminal
    (``python src/train.py > log.txt``, a batch job): then this callback logs one line every
    ``every_n_steps`` training batches (epoch, batch, step, loss, ADD(S) of the best point, lr)
    and one at the end of every epoch (epoch means of the training loss and ADD, the validation
    ADD AUC and mean ADD). Under Hydra the lines go to the console and ``<run>/train.log``.

    Args:
        every_n_steps: a line every this many training batches (0: only the epoch lines).
        when: ``auto`` (only when stdout is not a terminal), ``always`` or ``never``.
    """

    def __init__(
        self, every_n_steps: int = 50, when: Literal["auto", "always", "never"] = "auto"
    ) -> None:
        if when not in ("auto", "always", "never"):
            raise ValueError(f"TextProgress when must be auto, always or never, got {when!r}")
        if every_n_steps < 0:
            raise ValueError(f"TextProgress every_n_steps must be >= 0, got {every_n_steps}")
        self.every_n_steps = int(every_n_steps)
        self.when = when
        self._out = logging.getLogger("dttd.progress")
        self._start = time.perf_counter()

    @property
    def enabled(self) -> bool:
        if self.when == "auto":
            isatty = getattr(sys.stdout, "isatty", None)
            return not (isatty is not None and isatty())
        return self.when == "always"

    @staticmethod
    def _figures(trainer: pl.Trainer, names: dict[str, str]) -> str:
        parts = []
        for key, label in names.items():
            value = trainer.callback_metrics.get(key)
            if value is not None and torch.as_tensor(value).numel() == 1:
                parts.append(f"{label} {float(value):.4g}")
        return ", ".join(parts)

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._start = time.perf_counter()

    def _elapsed(self) -> str:
        return f"{time.perf_counter() - self._start:.0f}s"

    def on_train_batch_end(self, trainer, pl_module, outputs, batch, batch_idx) -> None:
        n = self.every_n_steps
        if not (n and self.enabled and trainer.is_global_zero) or (batch_idx + 1) % n:
            return
        total = trainer.num_training_batches
        total = str(total) if isinstance(total, int) else "?"
        figures = self._figures(
            trainer, {"train/loss_step": "loss", "train/add_dist_step": "ADD m", "train/lr": "lr"}
        )
        self._out.info(
            f"epoch {trainer.current_epoch + 1}/{trainer.max_epochs} batch {batch_idx + 1}/"
            f"{total} step {trainer.global_step}: {figures} [{self._elapsed()}]"
        )

    def on_train_epoch_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if not (self.enabled and trainer.is_global_zero) or trainer.sanity_checking:
            return
        figures = self._figures(
            trainer,
            {
                "train/loss_epoch": "train loss",
                "train/add_dist_epoch": "train ADD m",
                "val/add_auc": "val ADD AUC",
                "val/add_mean": "val mean ADD m",
                "val/rot_err_median": "val median R err deg",
                "val/rot_err_sym_median": "sym.-aware",
                "val/rot_err_shape_median": "shape-sym.-aware",
                "val/trans_err_median": "val median t err m",
                "train/nonfinite_skipped": "skipped batches",
            },
        )
        self._out.info(
            f"epoch {trainer.current_epoch + 1}/{trainer.max_epochs} done, step "
            f"{trainer.global_step}: {figures} [{self._elapsed()}]"
        )


class LearningCurve(pl.Callback):
    """Validation figures against wall-clock training time, so a user sees whether more time
    would help: ``<dirpath>/learning_curve.csv`` and ``learning_curve.png``, rewritten after
    every validation (a killed run keeps its curve).

    Minutes count from the start of training (validation included; data preparation not). The
    rows are in this callback's ``state_dict``, so a resumed run continues the curve where the
    checkpoint left it (the time of the interruption is not counted).

    With extra evaluation sets (``data.extra_sets``) each set's figures get columns of their
    own (``val_<name>/add_auc``, ...), so both splits read against the same minutes.

    Args:
        dirpath: where the two files go (the run's output directory).
        keys: the logged validation metrics of the main split to record (missing ones are left
            empty).
    """

    KEYS = (
        "val/add_auc",
        "val/adds_auc",
        "val/add_lt_2cm",
        "val/rot_err_median",
        "val/rot_err_sym_median",
        "val/rot_err_shape_median",
        "val/trans_err_median",
    )

    def __init__(self, dirpath: str | os.PathLike, keys: tuple[str, ...] | list[str] = KEYS):
        self.dirpath = Path(dirpath)
        self.keys = tuple(keys)
        self.rows: list[dict[str, float]] = []
        self.main_label = "main split"
        self._start = time.perf_counter()
        self._offset = 0.0

    @property
    def state_key(self) -> str:
        return "LearningCurve"

    def state_dict(self) -> dict[str, Any]:
        return {"rows": [dict(r) for r in self.rows]}

    def load_state_dict(self, state_dict: dict[str, Any]) -> None:
        self.rows = [dict(r) for r in state_dict.get("rows", [])]

    def on_train_start(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        self._start = time.perf_counter()
        self._offset = float(self.rows[-1]["minutes"]) if self.rows else 0.0
        datamodule = getattr(trainer, "datamodule", None)
        label = getattr(datamodule, "eval_set_label", None)
        self.main_label = str(label(None)) if callable(label) else "main split"
        extras = [n for n in getattr(datamodule, "eval_set_names", [None]) if n]
        main = [k for k in self.keys if k.startswith("val/")]
        self.keys = (*self.keys, *(k.replace("val/", f"val_{n}/", 1) for n in extras for k in main
                                   if k.replace("val/", f"val_{n}/", 1) not in self.keys))  # fmt: skip

    def on_validation_end(self, trainer: pl.Trainer, pl_module: pl.LightningModule) -> None:
        if trainer.sanity_checking or trainer.state.fn != "fit":
            return
        row = {
            "minutes": self._offset + (time.perf_counter() - self._start) / 60.0,
            "epoch": float(trainer.current_epoch + 1),
            "step": float(trainer.global_step),
        }
        for key in self.keys:
            value = trainer.callback_metrics.get(key)
            row[key] = float(value) if value is not None else float("nan")
        self.rows.append(row)
        if trainer.is_global_zero:
            self.write()

    def write(self) -> tuple[Path, Path | None]:
        """Write the CSV (and the PNG; a plotting failure never loses the CSV)."""
        import csv
        import io

        self.dirpath.mkdir(parents=True, exist_ok=True)
        csv_path = self.dirpath / "learning_curve.csv"
        buf = io.StringIO()
        writer = csv.DictWriter(buf, fieldnames=["minutes", "epoch", "step", *self.keys])
        writer.writeheader()
        writer.writerows(self.rows)
        atomic_write_text(csv_path, buf.getvalue())
        try:
            from dttd.metrics.plot import plot_learning_curve

            fig = plot_learning_curve(self.rows, self.main_label)
            png = self.dirpath / "learning_curve.png"
            with atomic_path(png) as tmp:
                fig.savefig(tmp, dpi=110, bbox_inches="tight")
            return csv_path, png
        except Exception as err:  # the figure is a convenience; the CSV holds the data
            logging.getLogger(__name__).warning("learning-curve figure failed: %s", err)
            return csv_path, None


class AtomicCheckpointIO(TorchCheckpointIO):
    """Write checkpoints atomically and read them with ``weights_only=True``.

    A save goes to a temporary file in the target's directory (``.last.ckpt.<pid>.tmp.ckpt``,
    :func:`dttd.utils.io.atomic_path`), is fsynced, renamed over the target with ``os.replace``
    and the directory is fsynced: an interrupted save (SIGKILL, full disk, pre-emption) leaves the
    previous ``last.ckpt`` intact. The temporary files of saves that were killed are removed by
    the next save of the same target.
    (Reading is ``dttd.checkpoint.read_checkpoint``: ``weights_only`` and checks with clear errors.)
    """

    def save_checkpoint(
        self, checkpoint: dict[str, Any], path: str | os.PathLike, storage_options: Any = None
    ) -> None:
        if storage_options is not None:
            raise TypeError("AtomicCheckpointIO takes no storage_options")
        path = path if isinstance(path, str) else Path(path)  # Lightning's helpers: str | Path
        fs = get_filesystem(path)
        if fs.protocol not in ("file", ("file", "local")) and "file" not in fs.protocol:
            super().save_checkpoint(checkpoint, path)
            return
        target = Path(path)
        remove_temporaries(target)
        with atomic_path(target, fsync=True) as tmp:
            torch.save(checkpoint, tmp)
