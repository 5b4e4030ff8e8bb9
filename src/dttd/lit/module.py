"""DTTDLitModule: a pose network + PoseLoss + PoseMetrics under Lightning.

The network is any class that meets the contract of :mod:`dttd.models.contract` (DTTDNet,
DenseFusion, or a new one): built from the ``model`` config, checked on its first output.

The network is built in :meth:`configure_model`, once the datamodule has told the module how many
classes the dataset has; the metrics are built in :meth:`setup` from the datamodule's evaluation
model points and symmetric classes. Metric objects are kept out of ``state_dict`` (a checkpoint
holds the network only), so one checkpoint can be evaluated on any split or dataset.

Logged names: ``train/loss``, ``train/loss_add``, ``train/loss_chamfer``, ``train/add_dist``
(``PoseLoss``'s ``dis``: ADD(S) of the most confident point's pose, metres), ``train/w``,
``train/lr``; ``{val,test}/add_auc``, ``adds_auc``, ``add_or_adds_auc``, ``add_lt_1cm``,
``add_lt_2cm``, ``adds_lt_1cm``, ``adds_lt_2cm``, and ``val/add_mean`` (mean ADD(S) of the
predicted poses over the validation instances, metres, from PoseMetrics: the DenseFusion decay
criterion), ``val/loss``;
``test_baseline/*`` for the centroid + identity baseline; ``train/nonfinite_skipped`` (batches
skipped so far for a non-finite loss, with ``nonfinite_loss.action=skip``).

A non-finite loss (NaN or inf in any loss part) is handled as ``nonfinite_loss`` says:
``stop`` raises :class:`NonFiniteLossError` naming the step, epoch, batch, the non-finite parts and
the batch's frames and objects (the checkpoints on disk are those from before); ``skip`` skips the
optimiser step of that batch (the network's buffers, e.g. BatchNorm statistics, are restored),
counts it, and stops once ``max_consecutive`` batches in a row or more than ``max_fraction`` of an
epoch's batches were skipped.

Over 500 lines, one class: the LightningModule's hooks, which share its state (the network,
the metrics per stage and evaluation set, the checkpoint fields). What has a job of its own lives
beside it: the non-finite policy (``nonfinite.py``), the optimiser and schedule
(``schedule.py``), the test tables (``outputs.py``), the RNG state (``rng.py``).
"""

from __future__ import annotations

import inspect
import logging
import math
import time
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any, cast

import lightning.pytorch as pl
import torch
import torch.distributed as dist
from hydra.utils import instantiate
from lightning.pytorch.utilities import rank_zero_warn
from torchmetrics import MeanMetric

from dttd.lit.baseline import centroid_baseline
from dttd.lit.bop import BopExport, BopTestRecorder, results_name
from dttd.lit.config import LossConfig
from dttd.lit.nonfinite import NonFiniteLossError, NonfinitePolicy
from dttd.lit.outputs import log_media, to_builtin, write_test_outputs
from dttd.lit.rng import rng_state, set_rng_state
from dttd.lit.schedule import adamw_warmup_cosine
from dttd.metrics.spec import logged_keys
from dttd.symmetry import shape_symmetry_table

if TYPE_CHECKING:
    from torch import nn

__all__ = ["METRIC_KEYS", "DTTDLitModule", "NonFiniteLossError"]

#: PoseMetrics figures logged per stage (pooled over all instances): the spec table's.
METRIC_KEYS = logged_keys()

log = logging.getLogger(__name__)


#: Loss terms PoseLoss reports only when the configuration has them (logged as train/loss_<name>).
OPTIONAL_LOSS_PARTS = ("symmetry", "appearance", "refine")


def _stage_name(stage: str, eval_set: str | None) -> str:
    """``val`` / ``test`` / ``baseline`` of the main split, ``<stage>_<set>`` of an extra set."""
    return stage if eval_set is None else f"{stage}_{eval_set}"


class DTTDLitModule(pl.LightningModule):
    """Trains and evaluates one pose network.

    Args:
        net: the network's config (``_target_`` + constructor kwargs, without ``num_classes``;
            see :mod:`dttd.models.contract`).
        cdl: ``{"reference": cad|cad_posed|depth|none, "weight": float}``.
        loss: ``{"w": float}``, the confidence weight of the ADD loss.
        optim: AdamW + schedule settings (see ``dttd.lit.config.OptimConfig``).
        preset: name of the scale preset, recorded with the hyperparameters.
        baseline: also score the centroid + identity baseline in the test stage.
        num_classes: fixed class count; ``None`` takes it from the datamodule.
        nonfinite: ``{"action": stop|skip, "max_consecutive": int, "max_fraction": float}``
            (see the module docstring); ``None``: stop.
    """

    # Buffers registered in :meth:`setup` (non-persistent: rebuilt from the data).
    symmetric_lut: torch.Tensor
    shape_symmetry_lut: torch.Tensor
    shape_symmetry_counts: torch.Tensor
    shape_symmetry_valid: torch.Tensor

    def __init__(
        self,
        net: Mapping[str, Any],
        cdl: Mapping[str, Any],
        loss: Mapping[str, Any],
        optim: Mapping[str, Any],
        preset: str = "",
        baseline: bool = True,
        num_classes: int | None = None,
        nonfinite: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__()
        self.save_hyperparameters()
        from dttd.models import PoseLoss  # imported here: the model package is optional at import
        from dttd.models.losses import CdlReference

        # The loss's own keys of the config (a checkpoint from before a key existed: the
        # default, which PoseLoss's signature holds and LossConfig reads from there).
        own = inspect.signature(PoseLoss).parameters
        self.loss_fn = PoseLoss(
            cdl_weight=float(cdl["weight"]),
            cdl_reference=cast(CdlReference, str(cdl["reference"])),  # PoseLoss validates it
            **{k: v for k, v in dict(loss).items() if k in own},
        )
        self.net: nn.Module | None = None
        self._output_checked = False  # the first forward's output is checked against the contract
        self.output_dir: Path | None = None  # where the test stage writes its tables
        self.test_summary: dict[str, Any] | None = None  # filled at the end of a test stage
        self.run_info: dict[str, Any] = {}  # extra fields for test/metrics.json
        self.class_names: dict[int, str] = {}  # set from the data at set-up
        self.input_settings: dict[str, int] = {}  # the data's num_points, crop_size, ... (setup)
        self.checkpoint_source: str | None = None  # the file a fit resumes from (for messages)
        self.val_loss = MeanMetric()
        # Kept in a plain dict so they stay out of state_dict (see the module docstring).
        self._metrics: dict[str, Any] = {}
        self.eval_sets: list[str | None] = [None]  # the datamodule's (setup): None = main split
        self.eval_set_labels: dict[str | None, str] = {None: "test"}
        # Per evaluation set: frame ids, and (B, 12) rows per batch: R row-major, t (m).
        self._test_frames: dict[str | None, list[str]] = {}
        self._test_poses: dict[str | None, list[torch.Tensor]] = {}
        self._bop = BopTestRecorder()  # cameras, depth images, BOP ids, scores, times (test)
        self.nonfinite = NonfinitePolicy(nonfinite)
        if num_classes is not None:
            self.build(num_classes)

    # ---------------------------------------------------------------- construction
    def build(self, num_classes: int) -> None:
        """Instantiate the network for ``num_classes`` classes (once)."""
        if self.net is not None:
            return
        from dttd.models.contract import model_label, without_retired_args

        net_cfg = without_retired_args(dict(self.hparams["net"]))  # an earlier version's too
        net = instantiate(net_cfg, num_classes=int(num_classes), _convert_="all")
        if (
            self.loss_fn.cdl_reference != "none"
            and self.loss_fn.cdl_weight > 0
            and not getattr(net, "reconstructs", False)
        ):
            raise ValueError(
                f"cdl.reference={self.loss_fn.cdl_reference} trains a reconstruction, but the "
                f"{model_label(net_cfg)} network has none (no decoder): use cdl=none"
            )
        self.net = net
        self.hparams["num_classes"] = int(num_classes)

    def _datamodule(self):
        dm = getattr(self.trainer, "datamodule", None) if self._trainer is not None else None
        if dm is None:
            raise RuntimeError(
                "DTTDLitModule needs a DTTDDataModule (trainer.fit/test(model, datamodule=dm)): "
                "it provides the class count, evaluation model points and symmetric classes"
            )
        return dm

    def configure_model(self) -> None:
        if self.net is None:
            self.build(self._datamodule().num_classes)
        if getattr(self.net, "symmetry_head", None) is not None and hasattr(
            self, "shape_symmetry_lut"
        ):
            # The copies come from the data (a checkpoint's own table is loaded over them).
            assert self.net is not None
            cast(Any, self.net).set_symmetries(
                self.shape_symmetry_lut, self.shape_symmetry_counts, model_points=self._model_points
            )

    def on_fit_start(self) -> None:
        strategy = self.trainer.strategy
        if (
            getattr(self.net, "refiner", None) is not None
            and isinstance(strategy, pl.strategies.DDPStrategy)
            and not strategy._ddp_kwargs.get("find_unused_parameters", False)
        ):
            raise ValueError(
                "model.refine_iterations > 0 under DDP needs "
                "trainer.strategy.find_unused_parameters=true: the refiner is idle until it "
                "starts, and the estimator is frozen after"
            )

    def setup(self, stage: str) -> None:
        from dttd.metrics import PoseMetrics

        if (
            self.device.type == "cpu"
            and torch.get_num_threads() == 1
            and torch.backends.mkldnn.enabled
        ):
            # oneDNN's channels-last convolution backward corrupts the heap with one thread
            # (torch 2.13 CPU; DDP on CPU sets one thread per process): use the native kernels.
            rank_zero_warn("one CPU thread: disabling oneDNN (mkldnn) to avoid a torch crash")
            # torch's stubs declare the flag as the ContextProp descriptor, not a bool.
            torch.backends.mkldnn.enabled = False  # type: ignore[assignment]
        dm = self._datamodule()
        self.class_names = {int(k): str(v) for k, v in dm.class_names.items()}
        options = getattr(dm, "dataset_options", None)
        if options is not None:  # what a predictor needs to prepare a frame as the data did
            self.input_settings = {
                "num_points": int(options.num_points),
                "crop_size": int(options.crop_size),
                "min_valid_pixels": int(options.min_valid_pixels),
                "seed": int(options.seed),
            }
        symmetric = [int(c) for c in dm.symmetric_classes]
        num_classes = int(self.hparams["num_classes"] or dm.num_classes)
        lut = torch.zeros(num_classes, dtype=torch.bool)
        lut[symmetric] = True
        self.register_buffer("symmetric_lut", lut, persistent=False)
        object_info = {int(k): v for k, v in getattr(dm, "object_info", {}).items()}
        steps = int(self.hparams["loss"].get("symmetry_steps", LossConfig.symmetry_steps))
        table, counts = shape_symmetry_table(object_info, num_classes, steps)  # (C, K, 4, 4)
        self.register_buffer("shape_symmetry_lut", table, persistent=False)
        self.register_buffer("shape_symmetry_counts", counts, persistent=False)
        valid = torch.arange(table.shape[1])[None] < counts[:, None]  # (C, K): not padding
        self.register_buffer("shape_symmetry_valid", valid, persistent=False)
        # The metrics' points, and the symmetry head's distances between copies (configure_model).
        self._model_points = {int(k): torch.as_tensor(v) for k, v in dm.eval_model_points.items()}
        # One set of metric objects per evaluation set (the main split, then the extra sets).
        self.eval_sets = list(getattr(dm, "eval_set_names", [None]))
        self.eval_set_labels = {
            name: str(getattr(dm, "eval_set_label", lambda n: n or "test")(name))
            for name in self.eval_sets
        }
        for set_name in self.eval_sets:
            for stage in ("val", "test", "baseline"):
                self._metrics[_stage_name(stage, set_name)] = PoseMetrics(
                    model_points=self._model_points,
                    symmetric_classes=symmetric,
                    class_names=self.class_names,
                    object_info=object_info,
                    with_mssd=stage != "val",  # no decision reads it; a sizeable share of a pass
                )

    def _metric(self, name: str):
        metric = self._metrics[name]
        return metric.to(self.device)

    # ---------------------------------------------------------------- forward
    def forward(self, batch: Mapping[str, Any]) -> dict[str, torch.Tensor]:
        assert self.net is not None, "the network is built in configure_model"
        # The ground-truth pose is a training target, like the model points: the predictions
        # do not depend on it.
        wants = getattr(self.net, "wants_fit_pose", False) and "R" in batch
        extra = {"fit_pose": (batch["R"], batch["t"])} if wants else {}
        out = self.net(batch["rgb"], batch["points"], batch["choose"], batch["obj_id"], **extra)
        if not self._output_checked:
            from dttd.models.contract import check_pose_output

            check_pose_output(out, *batch["points"].shape[:2])
            self._output_checked = True
        return out

    def in_symmetry_warmup(self) -> bool:
        """True while training uses the shape-symmetry-aware loss (``loss.symmetry_warmup_epochs``,
        counted in optimiser steps so a fraction of an epoch works)."""
        epochs = float(
            self.hparams["loss"].get("symmetry_warmup_epochs", LossConfig.symmetry_warmup_epochs)
        )
        if epochs <= 0 or self._trainer is None or not self.training:
            return False
        batches = self.trainer.num_training_batches
        accumulate = self.trainer.accumulate_grad_batches
        per_epoch = max(1, math.ceil(batches / accumulate)) if math.isfinite(batches) else 1
        return self.trainer.global_step < epochs * per_epoch

    def _loss(self, out: Mapping[str, torch.Tensor], batch: Mapping[str, Any]):
        obj_id = batch["obj_id"]
        if self.in_symmetry_warmup() or getattr(self.net, "symmetry_head", None) is not None:
            return self.loss_fn(out, batch, symmetries=self.shape_symmetry_lut[obj_id],
                                symmetry_valid=self.shape_symmetry_valid[obj_id])  # fmt: skip
        return self.loss_fn(out, batch, self.symmetric_lut[obj_id])

    @property
    def nonfinite_skipped(self) -> int:
        """Batches skipped for a non-finite loss over the whole run (resumed runs included)."""
        return self.nonfinite.skipped

    def training_step(self, batch: Mapping[str, Any], batch_idx: int) -> torch.Tensor | None:
        skip = self.nonfinite.skips
        assert self.net is not None, "the network is built in configure_model"
        buffers = [(b, b.detach().clone()) for b in self.net.buffers()] if skip else []
        out = self(batch)
        parts = self._loss(out, batch)
        bs = int(batch["obj_id"].shape[0])
        keys = [k for k in ("loss", "add", "chamfer", *OPTIONAL_LOSS_PARTS) if k in parts]
        finite = torch.isfinite(torch.stack([parts[k].detach().float() for k in keys])).tolist()
        bad = [k for k, ok in zip(keys, finite, strict=True) if not ok]  # one device sync
        if self._any_rank(bool(bad)):
            if not skip:
                self.nonfinite.stop(batch, self._where(batch_idx), parts, bad)
            with torch.no_grad():  # leave no trace of the batch (BatchNorm running statistics)
                for buf, saved in buffers:
                    buf.copy_(saved)
            self._log_skipped(bs, 1)
            self.nonfinite.skip(batch, self._where(batch_idx), parts, bad,
                                self.trainer.num_training_batches)  # fmt: skip
            return None
        self.nonfinite.passed()
        log: dict[str, Any] = dict(on_step=True, on_epoch=True, batch_size=bs, sync_dist=True)
        self.log("train/loss", parts["loss"], prog_bar=True, **log)
        self.log("train/loss_add", parts["add"], **log)
        self.log("train/loss_chamfer", parts["chamfer"], **log)
        for extra in OPTIONAL_LOSS_PARTS:
            if extra in parts:
                self.log(f"train/loss_{extra}", parts[extra], **log)
        self.log("train/add_dist", parts["dis"], prog_bar=True, **log)
        self.log("train/w", float(self.loss_fn.w), on_step=True, on_epoch=False, batch_size=bs)
        lr = self.trainer.optimizers[0].param_groups[0]["lr"] if self.trainer.optimizers else 0.0
        self.log("train/lr", lr, on_step=True, on_epoch=False, batch_size=bs)
        if skip:
            self._log_skipped(bs)
        return parts["loss"]

    def _any_rank(self, flag: bool) -> bool:
        """``flag`` on any process (all ranks must skip or stop together, or DDP hangs)."""
        if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
            return flag
        value = torch.tensor([float(flag)], device=self.device)
        dist.all_reduce(value, op=dist.ReduceOp.MAX)
        return bool(value.item() > 0)

    def _log_skipped(self, bs: int, pending: int = 0) -> None:
        self.log("train/nonfinite_skipped", float(self.nonfinite.skipped + pending),
                 on_step=True, on_epoch=False, batch_size=bs)  # fmt: skip

    def _where(self, batch_idx: int) -> str:
        return (
            f"global step {self.trainer.global_step} (epoch {self.trainer.current_epoch}, "
            f"batch {batch_idx})"
        )

    def on_train_epoch_start(self) -> None:
        self.nonfinite.new_epoch()

    def on_train_end(self) -> None:
        if self.nonfinite_skipped:
            rank_zero_warn(
                f"{self.nonfinite_skipped} training batches were skipped for a non-finite loss"
            )

    def _update_pose_metric(self, name: str, R, t, batch: Mapping[str, Any], **camera) -> None:
        self._metric(name).update(
            R.float(),
            t.float(),
            batch["R"].float(),
            batch["t"].float(),
            batch["obj_id"],
            depth_add=batch.get("depth_add"),
            valid=batch.get("valid"),
            **camera,  # test stage: K, image_width, vsd (dttd.lit.bop)
        )

    def _eval_set(self, dataloader_idx: int) -> str | None:
        return self.eval_sets[dataloader_idx] if dataloader_idx < len(self.eval_sets) else None

    def validation_step(
        self, batch: Mapping[str, Any], batch_idx: int, dataloader_idx: int = 0
    ) -> None:
        set_name = self._eval_set(dataloader_idx)
        out = self(batch)
        valid = batch.get("valid")
        if set_name is None and (valid is None or bool(valid.all())):
            self.val_loss.update(self._loss(out, batch)["loss"].float(), len(batch["obj_id"]))
        assert self.net is not None
        R, t, _ = cast(Any, self.net).select_pose(out)  # the contract's (dttd.models.contract)
        self._update_pose_metric(_stage_name("val", set_name), R, t, batch)

    def test_step(self, batch: Mapping[str, Any], batch_idx: int, dataloader_idx: int = 0) -> None:
        set_name = self._eval_set(dataloader_idx)
        start = time.perf_counter()
        out = self(batch)
        assert self.net is not None
        R, t, conf = cast(Any, self.net).select_pose(out)  # the contract's (dttd.models.contract)
        poses = torch.cat([R.reshape(-1, 9), t], 1).detach().float().cpu()  # waits for the device
        seconds = time.perf_counter() - start  # the BOP file's time: forward + pose selection
        estimates = {"test": (R, t)}
        if self.hparams["baseline"]:
            estimates["baseline"] = centroid_baseline(batch["points"])
        test_metric = self._metric(_stage_name("test", set_name))
        camera = self._bop.metric_inputs(set_name, self.trainer, dataloader_idx, batch, estimates,
                                         test_metric)  # fmt: skip
        for stage, (R_s, t_s) in estimates.items():
            self._update_pose_metric(_stage_name(stage, set_name), R_s, t_s, batch, **camera[stage])
        self._test_poses.setdefault(set_name, []).append(poses)
        self._test_frames.setdefault(set_name, []).extend(str(f) for f in batch["frame"])
        self._bop.record(set_name, batch, conf, seconds)

    # ---------------------------------------------------------------- epoch ends
    def _log_pooled(self, prefix: str, pooled: Mapping[str, Any], prog: tuple[str, ...] = ()):
        # Values are already synchronised across processes by PoseMetrics.compute().
        for key in METRIC_KEYS:
            if key in pooled:
                self.log(f"{prefix}/{key}", float(pooled[key]), prog_bar=key in prog)

    def on_validation_epoch_end(self) -> None:
        for set_name in self.eval_sets:
            stage = _stage_name("val", set_name)
            metric = self._metric(stage)
            # No batch of this set on any process (e.g. limit_val_batches): nothing to pool. Asked
            # of every rank, since compute() synchronises and a rank without batches must join.
            if not self._any_rank(metric.update_called):
                continue
            results = metric.compute()
            add_or_adds = metric.per_instance()["add_or_adds"].float()
            finite = add_or_adds[torch.isfinite(add_or_adds)]
            mean_add = float(finite.mean()) if finite.numel() else math.inf
            metric.reset()
            self._log_pooled(stage, results["all"], prog=("add_auc",) if set_name is None else ())
            self.log(f"{stage}/add_mean", mean_add, prog_bar=set_name is None)
        if self.val_loss.update_called:
            self.log("val/loss", self.val_loss.compute())
        self.val_loss.reset()

    def on_test_epoch_start(self) -> None:
        self._test_frames, self._test_poses = {}, {}
        self._bop.reset()
        for set_name in self.eval_sets:
            for stage in ("test", "baseline"):
                self._metric(_stage_name(stage, set_name)).reset()

    def on_test_epoch_end(self) -> None:
        summaries: dict[str, Any] = {}
        for set_name in self.eval_sets:
            metric = self._metric(_stage_name("test", set_name))
            if not self._any_rank(metric.update_called):  # every rank joins compute()'s sync
                continue
            summaries[self.eval_set_labels.get(set_name, str(set_name))] = self._end_test_set(
                set_name, metric
            )
        main = next(iter(summaries.values()), None)
        self.test_summary = dict(main) if main is not None else None
        if self.test_summary is not None and len(summaries) > 1:
            self.test_summary["sets"] = summaries

    def _end_test_set(self, set_name: str | None, metric) -> dict[str, Any]:
        """Pool, log and write one evaluation set's test results; its summary."""
        stage = _stage_name("test", set_name)
        results = metric.compute()
        per_instance = metric.per_instance()
        baseline = None
        if self.hparams["baseline"]:
            baseline = self._metric(_stage_name("baseline", set_name)).compute()
        frames = self._gather(self._test_frames.get(set_name, []))
        poses = self._gather(self._test_poses.get(set_name, []))  # (B, 12) per batch, all ranks
        bop_rows = self._gather(self._bop.rows(set_name))  # per instance, all ranks
        self._log_pooled(stage, results["all"])
        if baseline is not None:
            self._log_pooled(f"{stage}_baseline" if set_name else "test_baseline", baseline["all"])
        summary: dict[str, Any] = {"results": to_builtin(results)}
        if baseline is not None:
            summary["baseline"] = to_builtin(baseline)
        if self.trainer.is_global_zero:
            out_dir = Path(self.output_dir or self.trainer.default_root_dir) / stage
            summary["paths"] = self._write_test_outputs(
                out_dir, metric, results, per_instance, frames, baseline, poses,
                {"eval_set": self.eval_set_labels.get(set_name, str(set_name))},
                bop=(set_name, bop_rows),
            )  # fmt: skip
        return summary

    def _gather(self, items: list) -> list:
        """This rank's ``items`` (frame ids, pose rows) -> every rank's, in rank order."""
        if not (dist.is_available() and dist.is_initialized()) or dist.get_world_size() == 1:
            return items
        gathered: list[list | None] = [None] * dist.get_world_size()
        dist.all_gather_object(gathered, items)
        # Rank order, as PoseMetrics' cat states; all_gather_object has filled every slot.
        return [f for part in cast("list[list]", gathered) for f in part]

    def _write_test_outputs(
        self, out_dir: Path, metric, results, per_instance, frames, baseline, poses, extra_info,
        bop: tuple[str | None, list] | None = None,
    ) -> dict[str, str]:  # fmt: skip
        try:
            figure = metric.plot(data=per_instance)[0]  # no sync: rank 0 alone draws
        except Exception as err:  # a plot must never lose the tables
            self.print(f"accuracy-threshold plot failed: {err}")
            figure = None
        assert self.net is not None
        run_info = {
            "preset": self.hparams["preset"],
            "net": dict(self.hparams["net"]),
            "cdl": dict(self.hparams["cdl"]),
            "num_parameters": sum(p.numel() for p in self.net.parameters()),
            "world_size": self.trainer.world_size,
            **self.run_info,
            **extra_info,
        }
        if len(frames) != len(per_instance["obj_id"]):
            frames = None  # cannot pair frame ids with results (should not happen)
        pose_rows = torch.cat(poses) if poses else None
        if pose_rows is not None and len(pose_rows) != len(per_instance["obj_id"]):
            pose_rows = None
        export = None
        if bop is not None and frames is not None and pose_rows is not None:
            for warning in self._bop.warnings:
                self.print(warning)
            set_name, instances = bop
            name = results_name(dict(self.hparams["net"]), self._datamodule(), set_name)
            if len(instances) == len(frames):
                export = BopExport(name, frames, per_instance["obj_id"].tolist(), pose_rows,
                                   instances)  # fmt: skip
        paths = write_test_outputs(
            out_dir,
            results=results,
            per_instance=per_instance,
            frames=frames,
            class_names=self.class_names,
            poses=pose_rows,
            baseline=baseline,
            run_info=run_info,
            figure=figure,
            bop=export,
        )
        log_media(self.loggers, results, paths, key=out_dir.name)
        if figure is not None:
            import matplotlib.pyplot as plt

            plt.close(figure)
        return {k: str(v) for k, v in paths.items()}

    # ---------------------------------------------------------------- optimisation
    def configure_optimizers(self):
        assert self.net is not None, "the network is built in configure_model"
        return adamw_warmup_cosine(self.net, self.hparams["optim"], self.trainer)

    # ---------------------------------------------------------------- checkpoint state
    def on_save_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        from lightning.pytorch.loggers import WandbLogger

        run_ids = [lg.version for lg in self.loggers if isinstance(lg, WandbLogger)]
        checkpoint["dttd"] = {
            "loss_w": float(self.loss_fn.w),
            "num_classes": self.hparams["num_classes"],
            "wandb_run_id": run_ids[0] if run_ids else None,
            "rng": rng_state(),
            "nonfinite_skipped": int(self.nonfinite_skipped),
            # for dttd.inference.PosePredictor: the classes' names and how inputs were prepared
            "class_names": dict(self.class_names),
            "inputs": dict(self.input_settings),
        }

    def on_load_checkpoint(self, checkpoint: dict[str, Any]) -> None:
        state = checkpoint.get("dttd", {})
        trained = (checkpoint.get("hyper_parameters") or {}).get("num_classes")
        if trained is not None and self.hparams["num_classes"] not in (None, trained):
            raise ValueError(
                f"{self.checkpoint_source or 'the checkpoint'}: its network has {trained} classes "
                f"but this data has {self.hparams['num_classes']}: it was trained on another dataset"
            )
        if self._trainer is not None and self.trainer.state.fn == "fit":
            # Resuming continues the run's count (a test checkpoint must not replace it).
            self.nonfinite.skipped = int(state.get("nonfinite_skipped", 0))
        if "loss_w" in state:
            self.loss_fn.w = float(state["loss_w"])
        # The global RNGs drive the training data order, augmentation and dropout: restoring them
        # here (the model is built, the next epoch's data iterator not yet) continues the data
        # stream exactly as in an uninterrupted run.
        if state.get("rng") is not None:
            set_rng_state(state["rng"])
