"""DTTDNet speed, FLOPs and memory on CPU, against the official release's figures.

Reference (the official implementation, m8p4 + GFF, N = 1000, measured for this project on the
2-core development machine, per sample at batch 1): eval forward 0.92 s (160x160) / 2.0 s
(320x320); training forward+backward 4.6 s / 8.0 s; peak memory 3.6 GB at 320 in training.
``ratio`` = official / this (speed-up per sample). ``note`` gives GFLOP per sample (FlopCounterMode),
the fraction of the 2048^2 fp32 matmul throughput measured in the same run, and the ratio with this
run's time rescaled to the reference machine's 0.32 TFLOP/s (an estimate for a busy machine).

bf16 autocast is measured only where this CPU runs bf16 matmuls faster than fp32 (AVX512-BF16 /
AMX); elsewhere bf16 is emulated (hundreds of times slower) and the rows say so.

Also: the loss's share of a training step at the CPU preset (about 0.4M parameters).

Run: ``python benchmarks/bench_model.py [--quick]``.
"""

from __future__ import annotations

import contextlib
import sys
import time
from pathlib import Path

import torch
from torch.utils.flop_counter import FlopCounterMode

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import PeakMemory, Row, format_table, time_repeated
from dttd.geometry import random_rotation, transform_points
from dttd.models import CPU_PRESET, DTTDNet, PoseLoss

OFFICIAL = {("eval", 160): 0.92, ("eval", 320): 2.0, ("train", 160): 4.6, ("train", 320): 8.0}
OFFICIAL_PEAK_MB_TRAIN_320 = 3.6 * 1024
# fp32 2048^2 matmul throughput of the machine the official figures were measured on (brief).
OFFICIAL_MACHINE_TFLOPS = 0.32


def _matmul_tflops(dtype: torch.dtype, n: int = 2048) -> float:
    a = torch.randn(n, n).to(dtype)
    a @ a
    reps = 3 if dtype == torch.float32 else 1
    t0 = time.perf_counter()
    for _ in range(reps):
        a @ a
    return 2 * n**3 * reps / (time.perf_counter() - t0) / 1e12


def _batch(B: int, S: int, N: int, M: int, num_classes: int, seed: int = 0) -> dict:
    g = torch.Generator().manual_seed(seed)
    mp = (torch.rand(B, M, 3, generator=g) - 0.5) * 0.1
    R = random_rotation(B, generator=g)
    t = torch.tensor([0.0, 0.0, 0.7]).expand(B, 3).clone()
    target = transform_points(R, t, mp)
    return {
        "rgb": torch.randn(B, 3, S, S, generator=g),
        "points": target[:, torch.randint(0, M, (N,), generator=g)]
        + 0.003 * torch.randn(B, N, 3, generator=g),
        "choose": torch.randint(0, S * S, (B, N), generator=g),
        "model_points": mp,
        "target": target,
        "R": R,
        "t": t,
        "obj_id": torch.arange(B) % num_classes,
    }


def _autocast(bf16: bool):
    return torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()


def _model_rows(quick: bool, tflops_fp32: float, bf16_ok: bool) -> list[Row]:
    net = DTTDNet(20, num_points=1000, modality_layers=8, pointwise_layers=4, gff=True)
    net = net.to(memory_format=torch.channels_last)
    loss_fn = PoseLoss()
    cases = [("eval", 160, 1), ("train", 160, 1), ("eval", 160, 8)]
    if not quick:
        cases += [("eval", 320, 1), ("train", 320, 1), ("train", 160, 8)]
    rows = []
    for precision in ("fp32", "bf16"):
        for mode, S, B in cases:
            name = f"m8p4+gff {mode} S={S} B={B} {precision}"
            if precision == "bf16" and not bf16_ok:
                rows.append(
                    Row(
                        "model",
                        name,
                        float("nan"),
                        note="skipped: bf16 matmul slower than fp32 on this CPU",
                    )
                )
                continue
            b = _batch(B, S, 1000, 500, 20)
            bf16 = precision == "bf16"

            def call(b=b, mode=mode, bf16=bf16):
                if mode == "eval":
                    net.eval()
                    with torch.inference_mode(), _autocast(bf16):
                        net(b["rgb"], b["points"], b["choose"], b["obj_id"])
                else:
                    net.train()
                    with _autocast(bf16):
                        out = net(b["rgb"], b["points"], b["choose"], b["obj_id"])
                        loss = loss_fn(out, b)["loss"]
                    loss.backward()
                    net.zero_grad(set_to_none=True)

            counter = FlopCounterMode(display=False)
            with counter:  # doubles as the warm-up call
                call()
            gflop = counter.get_total_flops() / B / 1e9
            repeats = 1 if (B > 1 or S > 160 or (quick and mode == "train")) else 3
            with PeakMemory() as mem:
                med, iqr, _ = time_repeated(call, repeats=repeats, warmup=0)
            per_sample = med / B
            ref = OFFICIAL.get((mode, S))
            frac = gflop / per_sample / 1e3 / tflops_fp32
            note = f"{gflop:.0f} GFLOP/sample, {100 * frac:.0f}% of fp32 matmul"
            if ref:  # the same work at the reference machine's throughput (a busy CPU is slower)
                scaled = per_sample * tflops_fp32 / OFFICIAL_MACHINE_TFLOPS
                note += f", load-normalised ratio {ref / scaled:.2f}x"
            if mode == "train" and S == 320:
                note += f"; official peak {OFFICIAL_PEAK_MB_TRAIN_320:.0f} MB"
            rows.append(
                Row(
                    "model", name, per_sample, iqr / B, "s/sample", repeats, mem.peak_mb,
                    ratio=ref / per_sample if ref else float("nan"), note=note,
                )
            )  # fmt: skip
    return rows


def _naive_add_loss(out: dict, b: dict, w: float = 0.015) -> torch.Tensor:
    """Reference: the textbook ADD loss materialising every (B, N, M, 3) transformed point."""
    from dttd.geometry import quaternion_to_matrix

    pred = transform_points(
        quaternion_to_matrix(out["quat"]), out["trans"], b["model_points"][:, None]
    )
    dis = (pred - b["target"][:, None]).norm(dim=-1).mean(-1)
    return (out["conf"] * dis - w * out["conf"].log()).mean()


def _loss_rows(quick: bool) -> list[Row]:
    B, S, N, M = (16, 64, 256, 300) if quick else (32, 64, 500, 500)
    net = DTTDNet(
        20, num_points=N, modality_layers=2, pointwise_layers=1, gff=True, **CPU_PRESET
    ).train()
    params = sum(p.numel() for p in net.parameters())
    b = _batch(B, S, N, M, 20)
    loss_fn = PoseLoss()

    def step():
        out = net(b["rgb"], b["points"], b["choose"], b["obj_id"])
        loss_fn(out, b)["loss"].backward()
        net.zero_grad(set_to_none=True)

    with torch.no_grad():
        frozen = net(b["rgb"], b["points"], b["choose"], b["obj_id"])

    def loss_only(fn):
        out = {k: v.detach().requires_grad_() for k, v in frozen.items()}
        fn(out).backward()

    reps = 3 if quick else 5
    t_step, s_step, _ = time_repeated(step, repeats=reps)
    t_loss, s_loss, _ = time_repeated(
        lambda: loss_only(lambda o: loss_fn(o, b)["loss"]), repeats=reps
    )
    t_add, s_add, _ = time_repeated(lambda: loss_only(lambda o: loss_fn(o, b)["add"]), repeats=reps)
    t_naive, s_naive, _ = time_repeated(
        lambda: loss_only(lambda o: _naive_add_loss(o, b)), repeats=reps
    )
    case = f"cpu preset ({params / 1e6:.2f}M params) m2p1+gff B={B} S={S} N={N} M={M}"
    return [
        Row("loss", f"train step, {case}", t_step, s_step, "s", reps),
        Row("loss", "PoseLoss fwd+bwd (ADD + Chamfer)", t_loss, s_loss, "s", reps,
            ratio=t_loss / t_step, note="ratio = share of the training step"),
        Row("loss", "ADD part fwd+bwd (quadratic form)", t_add, s_add, "s", reps,
            ratio=t_naive / t_add, note="ratio = speed-up over the (B,N,M,3) reference"),
        Row("loss", "ADD fwd+bwd, (B,N,M,3) reference", t_naive, s_naive, "s", reps),
    ]  # fmt: skip


def run(quick: bool = False) -> list[Row]:
    torch.set_num_threads(2)
    torch.manual_seed(0)
    fp32 = _matmul_tflops(torch.float32)
    bf16 = _matmul_tflops(torch.bfloat16, n=512 if quick else 1024)  # small: may be emulated
    rows = [
        Row("model", "matmul 2048^2 fp32", fp32, unit="TFLOP/s", repeats=3),
        Row("model", "matmul bf16 (512^2 quick, 1024^2 full)", bf16, unit="TFLOP/s", repeats=1),
    ]
    rows += _loss_rows(quick)
    rows += _model_rows(quick, fp32, bf16_ok=bf16 > fp32)
    return rows


if __name__ == "__main__":
    print(format_table(run(quick="--quick" in sys.argv)))
