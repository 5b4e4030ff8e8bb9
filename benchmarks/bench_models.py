"""Per-sample training and inference time of each model at each scale preset, from the configs.

The networks and the loss are built from the composed configs exactly as a run builds them
(``experiment=<preset> model=<model>``: DTTDNet's main variant of the preset and DenseFusion),
on a random batch of the preset's sizes (batch, points, crop, model points). Cases:

* ``train``: forward + loss + backward + AdamW step, seconds per sample;
* ``eval``: forward under ``inference_mode`` in eval mode, seconds per sample.

DTTDNet is the reference of each (preset, case): its rows have ratio 1.00 and DenseFusion's ratio
is DTTDNet time / DenseFusion time (> 1: DenseFusion is faster). The two models are timed
interleaved (A, B, A, B, ...) so that a machine's drifting load hits both alike. The CPU preset
uses its training batch; the paper preset batch 1 (the paper's widths on a CPU: one sample per
step is what fits a benchmark). fp32; bf16 only where this CPU has native bf16 (then also rows
with ``bf16``).

Run: ``python benchmarks/bench_models.py [--quick]``.
"""

from __future__ import annotations

import statistics
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf

import dttd.lit.config  # noqa: F401  (registers the schemas and resolvers)
from common import Row, format_table, iqr
from dttd.data.sample import random_batch
from dttd.models import PoseLoss, full_model_config, model_label
from dttd.utils.hardware import cpu_has_native_bf16, describe_cpu

CONF = Path(__file__).resolve().parents[1] / "conf"
CLASSES = 18
#: (preset, model overrides) -> the models compared at that preset; DTTDNet first (reference).
PLANS = {
    "cpu": [["model=m2p1"], ["model=densefusion"]],
    "paper": [["model=m8p4", "+gff=true"], ["model=densefusion"]],
}


def _compose(overrides: list[str]):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        return compose("train", overrides=overrides)


def _build(preset: str, overrides: list[str]):
    cfg = _compose([f"experiment={preset}", *overrides])
    model_cfg = full_model_config(OmegaConf.to_container(cfg.model, resolve=True))
    net = instantiate(model_cfg, num_classes=CLASSES, _convert_="all")
    loss = PoseLoss(
        w=float(cfg.loss.w),
        cdl_weight=float(cfg.cdl.weight),
        cdl_reference=str(cfg.cdl.reference),
        symmetry_weight=float(cfg.loss.get("symmetry_weight", 0.02)),
        symmetry_target=str(cfg.loss.get("symmetry_target", "nearest")),
    )
    return cfg, model_cfg, net, loss


def _batch(B: int, N: int, S: int, M: int, K: int, seed: int = 0) -> dict:
    """A random batch with ``K`` copies about z as every instance's shape symmetries."""
    batch = random_batch(B=B, S=S, N=N, M=M, num_classes=CLASSES, seed=seed)
    angles = torch.arange(K) * (2 * torch.pi / K)
    S_z = torch.eye(4).repeat(K, 1, 1)
    S_z[:, 0, 0], S_z[:, 0, 1] = angles.cos(), -angles.sin()
    S_z[:, 1, 0], S_z[:, 1, 1] = angles.sin(), angles.cos()
    batch["symmetries"] = S_z.expand(B, K, 4, 4)
    batch["symmetry_valid"] = torch.ones(B, K, dtype=torch.bool)
    return batch


def _train_step(net, loss, batch):
    optimizer = torch.optim.AdamW(net.parameters(), lr=1e-4)
    args = [batch[k] for k in ("rgb", "points", "choose", "obj_id")]

    def step():
        out = net(*args)
        if getattr(net, "symmetry_head", None) is not None:
            parts = loss(out, batch, symmetries=batch["symmetries"],
                         symmetry_valid=batch["symmetry_valid"])  # fmt: skip
        else:
            parts = loss(out, batch, torch.zeros(len(args[3]), dtype=torch.bool))
        optimizer.zero_grad(set_to_none=True)
        parts["loss"].backward()
        optimizer.step()

    return step


def _eval_step(net, batch):
    args = [batch[k] for k in ("rgb", "points", "choose", "obj_id")]

    def step():
        net.eval()
        with torch.inference_mode():
            net(*args)
        net.train()

    return step


def _interleaved(fns: list, repeats: int) -> list[list[float]]:
    for fn in fns:
        fn()  # warm-up
    times: list[list[float]] = [[] for _ in fns]
    for _ in range(repeats):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            fn()
            times[i].append(time.perf_counter() - t0)
    return times


def run(quick: bool = False) -> list[Row]:
    torch.manual_seed(0)
    rows: list[Row] = []
    dtypes = [False, True] if cpu_has_native_bf16() else [False]
    for preset, plans in PLANS.items():
        built = [_build(preset, overrides) for overrides in plans]
        cfg = built[0][0]
        B = int(cfg.data.batch_size) if preset == "cpu" else 1
        N, S, M = int(cfg.data.num_points), int(cfg.data.crop_size), int(cfg.data.num_model_points)
        K = max(int(b[1].get("symmetry_copies", 0)) for b in built) or 1
        batch = _batch(B, N, S, M, K)
        repeats = (3 if quick else 7) if preset == "cpu" else (2 if quick else 3)
        for case in ("train", "eval"):
            for bf16 in dtypes:
                fns = []
                for _, _, net, loss in built:
                    step = (
                        _train_step(net, loss, batch) if case == "train" else _eval_step(net, batch)
                    )
                    if bf16:
                        plain = step

                        def step(plain=plain):
                            with torch.autocast("cpu", dtype=torch.bfloat16):
                                plain()

                    fns.append(step)
                times = _interleaved(fns, repeats)
                ref = statistics.median(times[0]) / B
                for (_, model_cfg, net, _), t in zip(built, times, strict=True):
                    per = statistics.median(t) / B
                    params = sum(p.numel() for p in net.parameters())
                    rows.append(Row(
                        "models", f"{preset} {model_label(model_cfg)} {case}{' bf16' if bf16 else ''}",
                        per, iqr(t) / B, unit="s/sample", repeats=repeats, ratio=ref / per,
                        note=f"B={B} N={N} S={S}, {params:,} params",
                    ))  # fmt: skip
    rows[0].note += f"; {describe_cpu()}, {torch.get_num_threads()} threads"
    return rows


if __name__ == "__main__":
    print(format_table(run(quick="--quick" in sys.argv)))
