"""Training-step throughput and profile of the main job (``make train``'s CPU preset).

Two things, both from the real composed config (``conf/train.yaml`` + overrides), the real
DataModule and the real LightningModule under a Lightning ``Trainer``:

1. **Where a step's time goes**: data (waiting for the loader), forward + loss, backward, the
   optimiser, and the rest (Lightning's hooks, logging, the scheduler), plus one validation pass,
   timed by a callback at Lightning's hooks over ``--steps`` steps after a warm-up.
2. **The main job's steps per second with and without the kept speed levers**
   (``WITHOUT_LEVERS``: the overrides that undo them), a validation every
   ``trainer.val_check_interval`` steps included, alternating, median over repeats.

The data is the main job's own (generated on first use under ``data/``, as ``make train``
does). ``python benchmarks/bench_train_step.py [--quick] [--set OVERRIDE ...]``: ``--set``
profiles the step of one other configuration instead.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
sys.path.insert(0, str(HERE))

from common import Row, format_table  # noqa: E402

#: The kept speed levers: the override that undoes each (the shipped preset applies them all).
#: AdamW's fused kernel; validation on 75 of each split's 150 frames. (MSSD is left out of every
#: validation, in both rows: a validation figure no decision reads.)
WITHOUT_LEVERS = ("optim.fused=false", "data.val_frames=null")

#: The main job's own data (generated on first use, shared with `make train`): the validation
#: pass is timed on its real splits.
DATA_OVERRIDES = ["data.progress=false"]


def compose(overrides: list[str]):
    from hydra import compose as hydra_compose
    from hydra import initialize_config_dir
    from omegaconf import open_dict

    import dttd.lit.config  # noqa: F401  (schemas, resolvers)

    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base="1.3"):
        cfg = hydra_compose("train", overrides=overrides)
    with open_dict(cfg):  # what Hydra fills in when it runs an entry point
        cfg.paths.output_dir = str(ROOT / "outputs" / "bench_train_step")
        cfg.paths.work_dir = str(ROOT)
        cfg.paths.data_dir = str(ROOT / "data")
    return cfg


class PartTimer:
    """Forward time of each top-level part of the network in training steps (hooks on ``net``'s
    children; validation calls are not counted)."""

    def __init__(self) -> None:
        self.seconds: dict[str, list[float]] = {}
        self._t0: dict[str, float] = {}

    def attach(self, net: Any) -> None:
        for name, child in net.named_children():
            child.register_forward_pre_hook(lambda m, a, n=name: self._start(n))
            child.register_forward_hook(lambda m, a, o, n=name: self._stop(n, m.training))

    def _start(self, name: str) -> None:
        self._t0[name] = time.perf_counter()

    def _stop(self, name: str, training: bool) -> None:
        seconds = time.perf_counter() - self._t0.pop(name)
        if training:
            self.seconds.setdefault(name, []).append(seconds)


class PhaseTimer:
    """A Lightning callback that splits each training step at the hooks (seconds per phase)."""

    PHASES = ("data", "forward + loss", "backward", "optimiser", "rest")

    def __init__(self, warmup: int) -> None:
        import lightning.pytorch as pl

        timer = self

        class _Callback(pl.Callback):
            def on_train_start(self, trainer: Any, module: Any) -> None:
                timer.parts.attach(module.net)

            def on_train_batch_start(self, *a: Any) -> None:
                timer._mark("start")

            def on_before_backward(self, *a: Any) -> None:
                timer._mark("before_backward")

            def on_after_backward(self, *a: Any) -> None:
                timer._mark("after_backward")

            def on_before_optimizer_step(self, *a: Any) -> None:
                timer._mark("before_optimizer")

            def on_train_batch_end(self, *a: Any) -> None:
                timer._mark("end")
                timer._close_step()

            def on_validation_start(self, *a: Any) -> None:
                timer._val_start = time.perf_counter()

            def on_validation_end(self, trainer: Any, *a: Any) -> None:
                timer.validation.append(time.perf_counter() - timer._val_start)
                timer._marks = {"end": time.perf_counter()}

        self.callback = _Callback()
        self.parts = PartTimer()
        self.warmup = warmup
        self.steps: list[dict[str, float]] = []
        self.validation: list[float] = []
        self._marks: dict[str, float] = {}
        self._prev_end: float | None = None
        self._val_start = 0.0

    def _mark(self, name: str) -> None:
        if name == "start":
            self._prev_end = self._marks.get("end")
            self._marks = {}
        self._marks[name] = time.perf_counter()

    def _close_step(self) -> None:
        m = self._marks
        if self._prev_end is None or len(m) < 5:
            return
        step = {
            "data": m["start"] - self._prev_end,
            "forward + loss": m["before_backward"] - m["start"],
            "backward": m["after_backward"] - m["before_backward"],
            "optimiser": m["end"] - m["before_optimizer"],
        }
        step["rest"] = (m["end"] - self._prev_end) - sum(step.values())
        step["total"] = m["end"] - self._prev_end
        self.steps.append(step)

    def medians(self) -> dict[str, float]:
        kept = self.steps[self.warmup :]
        return {k: statistics.median(s[k] for s in kept) for k in (*self.PHASES, "total")}


def train_steps(overrides: list[str], steps: int, val_every: int | None = None) -> PhaseTimer:
    """Run ``steps`` training steps of the composed config; return the phase timings."""
    import lightning.pytorch as pl
    from hydra.utils import instantiate

    from dttd.jobs.run import _module_kwargs
    from dttd.lit.config import resolved_container
    from dttd.lit.module import DTTDLitModule

    cfg = compose(
        [*DATA_OVERRIDES, "logger=none", "callbacks=none", "extras.print_config=false", *overrides]
    )
    resolved = resolved_container(cfg)
    dm = instantiate(cfg.data)
    module = DTTDLitModule(**_module_kwargs(resolved))
    timer = PhaseTimer(warmup=3)
    pl.seed_everything(0, workers=True)
    trainer = pl.Trainer(
        accelerator="cpu",
        devices=1,
        precision=str(cfg.trainer.precision),
        max_steps=steps,
        max_epochs=-1,
        limit_val_batches=None if val_every else 0,
        val_check_interval=val_every,
        check_val_every_n_epoch=None if val_every else 1,
        num_sanity_val_steps=0,
        logger=False,
        enable_checkpointing=False,
        enable_progress_bar=False,
        enable_model_summary=False,
        log_every_n_steps=int(cfg.trainer.log_every_n_steps),
        callbacks=[timer.callback],
        default_root_dir=str(ROOT / "outputs" / "bench_train_step"),
    )
    trainer.fit(module, datamodule=dm)
    return timer


def phase_rows(timer: PhaseTimer, case: str) -> list[Row]:
    med = timer.medians()
    rows = [
        Row(
            "train_step",
            f"{case}: {phase}",
            med[phase],
            repeats=len(timer.steps) - timer.warmup,
            ratio=med[phase] / med["total"],
            note="share of the step",
        )
        for phase in PhaseTimer.PHASES
    ]
    rows.append(Row("train_step", f"{case}: whole step", med["total"], repeats=len(timer.steps),
                    ratio=1.0 / med["total"], note="ratio = steps per second"))  # fmt: skip
    for name, values in timer.parts.seconds.items():
        part = statistics.median(values)
        rows.append(Row("train_step", f"{case}: forward of net.{name}", part, repeats=len(values),
                        ratio=part / med["forward + loss"], note="share of forward + loss"))  # fmt: skip
    if timer.validation:
        rows.append(Row("train_step", f"{case}: one validation (both splits)",
                        statistics.median(timer.validation), repeats=len(timer.validation)))  # fmt: skip
    return rows


def effective_rate(timer: PhaseTimer, val_every: int) -> float:
    """Steps per second of the main job: the step, plus one validation every ``val_every``."""
    step = timer.medians()["total"]
    validation = statistics.median(timer.validation) if timer.validation else 0.0
    return val_every / (val_every * step + validation)


def run(quick: bool = False) -> list[Row]:
    from dttd.utils.hardware import describe_cpu

    print(f"CPU: {describe_cpu()}", flush=True)
    steps = 12 if quick else 40
    val_every = int(compose(DATA_OVERRIDES).trainer.val_check_interval)
    shipped = train_steps([], steps, val_every=steps // 2)
    rows = phase_rows(shipped, "shipped")
    shipped_rate, reference_rate = [effective_rate(shipped, val_every)], []
    for i in range(1 if quick else 3):  # alternating, so a drift of the machine hits both
        reference = train_steps(list(WITHOUT_LEVERS), steps, val_every=steps // 2)
        reference_rate.append(effective_rate(reference, val_every))
        if i == 0:
            rows += phase_rows(reference, "without the levers")
        if i > 0:
            shipped_rate.append(effective_rate(train_steps([], steps, steps // 2), val_every))
    ref, new = statistics.median(reference_rate), statistics.median(shipped_rate)
    note = f"a validation every {val_every} steps included"
    rows.append(Row("train_step", "main job, without the speed levers (reference)", ref,
                    unit="steps/s", repeats=len(reference_rate), ratio=1.0,
                    note=f"{note}; {' '.join(WITHOUT_LEVERS)}"))  # fmt: skip
    rows.append(Row("train_step", "main job, shipped preset", new, unit="steps/s",
                    repeats=len(shipped_rate), ratio=new / ref, note=f"{note}; ratio: speed-up"))  # fmt: skip
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="fewer steps and repeats")
    p.add_argument("--set", nargs="*", default=[], help="extra config overrides for one profile")
    a = p.parse_args()
    if a.set:
        print(format_table(phase_rows(train_steps(a.set, 12 if a.quick else 40), "custom")))
        return
    print(format_table(run(quick=a.quick)))


if __name__ == "__main__":
    main()
