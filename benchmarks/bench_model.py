"""DTTDNet speed, FLOPs and memory on CPU, against an official-structure reference run here.

The issue's official figures (m8p4 + GFF, N = 1000, batch 1; eval 0.92 s / 2.0 s at 160 / 320,
training forward+backward 4.6 s / 8.0 s, 3.6 GB peak at 320 in training) were measured on a CPU
with AMX; they are not comparable with another machine's absolute times. So this benchmark builds,
with the SAME weights, an *official-structure reference* and times it INTERLEAVED with ours:

* batch 1, NCHW (no channels_last), the dense full-resolution last up-sampling stage
  (``RGBEncoder.forward_dense``, then a gather at ``choose``);
* ``torch.nn.TransformerEncoderLayer`` modules (GELU, batch_first) holding the state dicts of our
  layers (eval under no_grad takes its fused fast path; training takes the slow path, as official);
* the textbook loss: the ``(B, N, M, 3)`` posed model points and a per-point norm for ADD, the
  ``(B, N, M)`` squared distances for the Chamfer term;
* eval under ``torch.no_grad`` (ours: ``inference_mode``).

Rows give seconds per sample; ``ratio`` = reference (B=1) / this (the target is >= 4x). ``note``:
GFLOP per sample (FlopCounterMode, with formulas added for the CPU flash-attention and fused
encoder-layer kernels, which it otherwise counts as 0) and the fraction of this run's 2048^2 fp32
matmul throughput. Peak RSS growth of a training step at 320 is measured in a fresh subprocess per
model. bf16 autocast is measured only where this CPU's bf16 matmul beats fp32 (AVX512-BF16 / AMX).

Also: the ADD loss forward+backward, ours (quadratic form) vs the textbook version, interleaved, at
the CPU preset size and at the paper size, with 2 threads and 1 thread.

Run: ``python benchmarks/bench_model.py [--quick]``.
"""

from __future__ import annotations

import contextlib
import copy
import gc
import json
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import torch
from torch import nn
from torch.utils.flop_counter import FlopCounterMode, sdpa_backward_flop_count, sdpa_flop_count

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import PeakMemory, Row, format_table, max_rss_mb
from dttd.data.sample import random_batch
from dttd.geometry import quaternion_to_matrix, transform_points
from dttd.models import DTTDNet, PoseLoss, add_per_pose

OFFICIAL = {("eval", 160): 0.92, ("eval", 320): 2.0, ("train", 160): 4.6, ("train", 320): 8.0}
OFFICIAL_PEAK_MB_TRAIN_320 = 3.6 * 1024
THREADS = 2


# ----------------------------------------------------------------------------- helpers


def _matmul_tflops(dtype: torch.dtype, n: int = 2048) -> float:
    a = torch.randn(n, n).to(dtype)
    a @ a
    reps = 3 if dtype == torch.float32 else 1
    t0 = time.perf_counter()
    for _ in range(reps):
        a @ a
    return 2 * n**3 * reps / (time.perf_counter() - t0) / 1e12


def _stats(times: list[float]) -> tuple[float, float]:
    if len(times) >= 4:
        q = statistics.quantiles(times, n=4)
        return statistics.median(times), q[2] - q[0]
    return statistics.median(times), max(times) - min(times)


def _interleaved(fns: dict[str, Callable[[], object]], repeats: int) -> dict[str, list[float]]:
    """Time each fn ``repeats`` times, round-robin (order reversed every other round)."""
    times = {k: [] for k in fns}
    for r in range(repeats):
        for k in list(fns) if r % 2 == 0 else list(reversed(fns)):
            gc.collect()
            t0 = time.perf_counter()
            fns[k]()
            times[k].append(time.perf_counter() - t0)
    return times


def _encoder_layer_flops(src, embed_dim, num_heads, qkv_w, *args, out_shape=None, **kw) -> int:
    B, L, E = src
    ffn = args[10][0]  # ffn_weight_1 (F, E)
    return 2 * B * L * (4 * E * E + 2 * E * ffn) + 4 * B * L * L * E


def _flash_fwd_flops(q, k, v, *args, out_shape=None, **kw) -> int:
    return sdpa_flop_count(q, k, v)


def _flash_bwd_flops(grad_out, q, k, v, *args, out_shape=None, **kw) -> int:
    return sdpa_backward_flop_count(grad_out, q, k, v)


_aten = torch.ops.aten
# Kernels FlopCounterMode has no formula for (it would count them as 0 FLOPs).
CUSTOM_FLOPS = {
    _aten._scaled_dot_product_flash_attention_for_cpu: _flash_fwd_flops,
    _aten._scaled_dot_product_flash_attention_for_cpu_backward: _flash_bwd_flops,
    _aten._transformer_encoder_layer_fwd: _encoder_layer_flops,
}


def _gflop(fn: Callable[[], object]) -> tuple[float, object]:
    """(GFLOP of one call, its result)."""
    counter = FlopCounterMode(display=False, custom_mapping=CUSTOM_FLOPS)
    with counter:
        res = fn()
    return counter.get_total_flops() / 1e9, res


def _batch(B: int, S: int, N: int, M: int, num_classes: int, seed: int = 0) -> dict:
    return random_batch(B=B, S=S, N=N, M=M, num_classes=num_classes, seed=seed)


def _autocast(bf16: bool):
    return torch.autocast("cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()


# ----------------------------------------------------------------------------- reference


class OfficialStructure(nn.Module):
    """The official release's compute pattern around a copy of a :class:`DTTDNet`'s weights."""

    def __init__(self, net: DTTDNet):
        super().__init__()
        self.net = copy.deepcopy(net).to(memory_format=torch.contiguous_format)
        self.stacks = nn.ModuleDict()
        for name in ("modality_fusion", "pointwise_fusion"):
            stage = getattr(net, name)
            if stage is None:
                continue
            layers = nn.ModuleList()
            for layer in stage.stack.layers:
                ref = nn.TransformerEncoderLayer(
                    layer.linear1.in_features,
                    layer.self_attn.num_heads,
                    layer.linear1.out_features,
                    layer.dropout,
                    activation="gelu",
                    layer_norm_eps=layer.norm1.eps,
                    batch_first=True,
                )
                ref.load_state_dict(layer.state_dict())
                layers.append(ref)
            self.stacks[name] = layers

    def _stack(self, name: str, x: torch.Tensor) -> torch.Tensor:
        stack = getattr(self.net, name).stack
        x = stack.linear_projection(x)
        for layer in self.stacks[name]:
            x = layer(x)
        return stack.norm(x)

    def forward(self, rgb, points, choose, obj_id) -> dict[str, torch.Tensor]:
        n = self.net
        B, N = choose.shape
        dense = n.rgb.forward_dense(rgb.contiguous())  # (B, C, S, S), NCHW
        C = dense.shape[1]
        emb = torch.gather(dense.view(B, C, -1), 2, choose[:, None].expand(B, C, N))
        rgb_feat = emb.transpose(1, 2)
        geo, recon = n.geometry(points)
        if n.gff is not None:
            geo = n.gff(geo)
        fused = []
        if "modality_fusion" in self.stacks:
            y = self._stack("modality_fusion", torch.cat([rgb_feat, geo], dim=1))
            fused.append(y.view(B, 2, N, -1).transpose(1, 2).reshape(B, N, -1))
        if "pointwise_fusion" in self.stacks:
            tokens = torch.cat([rgb_feat, geo, *fused], dim=-1)
            fused.append(self._stack("pointwise_fusion", tokens))
        quat, offset, conf = n.heads(torch.cat(fused, dim=-1), obj_id)
        out = {"quat": quat, "trans": points + offset, "conf": conf}
        if recon is not None:
            out["recon"] = recon
        return out


def textbook_add(out: dict, b: dict, w: float = 0.015) -> torch.Tensor:
    """ADD loss materialising every ``(B, N, M, 3)`` posed model point, then a per-point norm."""
    pred = transform_points(
        quaternion_to_matrix(out["quat"]), out["trans"], b["model_points"][:, None]
    )
    dis = (pred - b["target"][:, None]).norm(dim=-1).mean(-1)
    return (out["conf"] * dis - w * out["conf"].log()).mean()


def textbook_loss(out: dict, b: dict, w: float = 0.015, cdl_weight: float = 0.3) -> torch.Tensor:
    """``textbook_add`` + the Chamfer term from the full ``(B, N, M)`` squared distances."""
    d = (out["recon"][:, :, None] - b["model_points"][:, None]).square().sum(-1)
    cd = d.min(2).values.mean(1) + d.min(1).values.mean(1)
    return textbook_add(out, b, w) + cdl_weight * cd.mean()


def ours_add(out: dict, b: dict, w: float = 0.015) -> torch.Tensor:
    R = quaternion_to_matrix(out["quat"])
    dis = add_per_pose(R, out["trans"], b["R"], b["t"], b["model_points"])
    return (out["conf"] * dis - w * out["conf"].clamp_min(1e-12).log()).mean()


# ----------------------------------------------------------------------------- model rows


def _build(channels_last: bool = True) -> DTTDNet:
    torch.manual_seed(0)  # the same weights in every process
    net = DTTDNet(20, num_points=1000, modality_layers=8, pointwise_layers=4, gff=True)
    return net.to(memory_format=torch.channels_last) if channels_last else net


def _step(model: nn.Module, b: dict, mode: str, which: str, bf16: bool = False) -> Callable:
    loss_fn = PoseLoss()

    def call():
        if mode == "eval":
            model.eval()
            ctx = torch.no_grad() if which == "ref" else torch.inference_mode()
            with ctx, _autocast(bf16):
                return model(b["rgb"], b["points"], b["choose"], b["obj_id"])
        model.train()
        with _autocast(bf16):
            out = model(b["rgb"], b["points"], b["choose"], b["obj_id"])
            loss = textbook_loss(out, b) if which == "ref" else loss_fn(out, b)["loss"]
        loss.backward()
        model.zero_grad(set_to_none=True)

    return call


def _check_same(out_ours: dict, out_ref: dict, b: dict, S: int) -> Row:
    """Eval outputs of ours vs the reference on the same batch, and PoseLoss vs the textbook loss."""
    diff = max((out_ours[k] - out_ref[k]).abs().max().item() for k in out_ours)
    with torch.no_grad():
        dl = (PoseLoss()(out_ours, b)["loss"] - textbook_loss(out_ours, b)).abs().item()
    msg = f"eval outputs ours vs reference S={S}: max abs diff {diff:.2e}; loss ours vs textbook {dl:.1e}"
    print(msg, file=sys.stderr)
    return Row("model", f"check S={S}: max |ours - ref| (quat,trans,conf,recon)", diff, unit="abs",
               note=f"|PoseLoss - textbook loss| = {dl:.1e}")  # fmt: skip


# (mode, S) -> (variants, timed repeats). This machine (2 shared cores, load ~6-8) runs the model
# at ~10-20 GFLOP/s: one ours-B=8 training step at 160 takes ~5 min, so the default plan times
# B=8 in eval at 160 only and takes training at 320 from the fresh-process memory runs (one cold
# step each, not interleaved). ``--thorough`` = the complete plan, for an idle machine.
PLANS = {
    "quick": {("eval", 160): (("reference B=1", "ours B=1"), 2)},
    "full": {
        ("eval", 160): (("reference B=1", "ours B=1", "ours B=8"), 2),
        ("train", 160): (("reference B=1", "ours B=1"), 2),
        ("eval", 320): (("reference B=1", "ours B=1"), 1),
    },
    "thorough": {
        (mode, S): (("reference B=1", "ours B=1", "ours B=8"), 3)
        for mode in ("eval", "train")
        for S in (160, 320)
    },
}


def _model_rows(plan: str, tflops: float, bf16_ok: bool) -> list[Row]:
    net = _build()
    ref = OfficialStructure(net)
    rows = []
    for (mode, S), (names, repeats) in PLANS[plan].items():
        batches = {1: _batch(1, S, 1000, 500, 20), 8: _batch(8, S, 1000, 500, 20)}
        variants = {}
        for k in names:
            B = int(k.split("B=")[1])
            model, which = (ref, "ref") if k.startswith("reference") else (net, "ours")
            variants[k] = (_step(model, batches[B], mode, which), B)
        # FLOPs per sample do not depend on B (no op mixes samples): count at B=1 only; the
        # counted call doubles as the warm-up of the B=1 variants.
        counted = {k: _gflop(fn) for k, (fn, B) in variants.items() if B == 1}
        gflop = {k: g for k, (g, _) in counted.items()}
        gflop["ours B=8"] = gflop["ours B=1"]
        if mode == "eval" and not any(r.case.startswith("check") for r in rows):
            out_ref, out_ours = counted["reference B=1"][1], counted["ours B=1"][1]
            rows.append(_check_same(out_ours, out_ref, batches[1], S))
        times = _interleaved({k: v[0] for k, v in variants.items()}, repeats)
        ref_med = _stats(times["reference B=1"])[0]
        for k, (_, B) in variants.items():
            med, iqr = _stats([t / B for t in times[k]])
            frac = gflop[k] / med / 1e3 / tflops
            note = f"{gflop[k]:.0f} GFLOP/sample, {100 * frac:.0f}% of fp32 matmul"
            if k.startswith("reference"):
                note += f"; official release {OFFICIAL[(mode, S)]} s (on an AMX CPU)"
            else:
                note += f"; 4x target {'met' if ref_med / med >= 4 else 'NOT met'}"
            rows.append(
                Row("model", f"m8p4+gff {mode} S={S} {k} fp32", med, iqr, "s/sample", repeats,
                    ratio=ref_med / med, note=note)
            )  # fmt: skip
    if plan != "quick":
        rows += _memory_rows(tflops)
    for mode in ("eval", "train"):
        name = f"m8p4+gff {mode} S=160 ours B=1 bf16"
        if not bf16_ok:
            rows.append(
                Row("model", name, float("nan"), note="skipped: bf16 matmul slower than fp32")
            )
            continue
        fn = _step(net, _batch(1, 160, 1000, 500, 20), mode, "ours", bf16=True)
        fn()
        med, iqr = _stats(_interleaved({"x": fn}, 3)["x"])
        rows.append(Row("model", name, med, iqr, "s/sample", 3))
    return rows


def _memory_rows(tflops: float, S: int = 320) -> list[Row]:
    rows, res = [], {}
    for which in ("ref", "ours"):  # a fresh process each: no allocator reuse between the two
        proc = subprocess.run(
            [sys.executable, __file__, "--peak", which, str(S)],
            capture_output=True, text=True, check=True, timeout=900,
        )  # fmt: skip
        res[which] = json.loads(proc.stdout.strip().splitlines()[-1])
    r = res["ref"]
    for which, label in (("ref", "reference B=1"), ("ours", "ours B=1")):
        p = res[which]
        rows.append(
            Row("model", f"m8p4+gff train S={S} {label} fp32 (cold 1st step, own process)",
                p["time_s"], unit="s/sample", repeats=1, peak_mem_mb=p["growth_mb"],
                ratio=r["time_s"] / p["time_s"],
                note=f"{p['gflop']:.0f} GFLOP/sample, "
                f"{100 * p['gflop'] / p['time_s'] / 1e3 / tflops:.0f}% of fp32 matmul; "
                f"peak RSS growth {p['growth_mb']:.0f} MB (ref/this {r['growth_mb'] / p['growth_mb']:.2f}x), "
                f"process max RSS {p['max_rss_mb']:.0f} MB; official {OFFICIAL[('train', S)]} s, "
                f"{OFFICIAL_PEAK_MB_TRAIN_320:.0f} MB")
        )  # fmt: skip
    return rows


def _peak_subprocess(which: str, S: int) -> None:
    """Fresh process: time, FLOPs and peak RSS growth (over the model and batch) of one cold
    training step."""
    torch.set_num_threads(THREADS)
    net = _build(channels_last=which == "ours")
    model = OfficialStructure(net) if which == "ref" else net
    if which == "ref":
        del net
    b = _batch(1, S, 1000, 500, 20)
    fn = _step(model, b, "train", which)
    gc.collect()
    counter = FlopCounterMode(display=False, custom_mapping=CUSTOM_FLOPS)  # ~1% time overhead
    with PeakMemory(interval_s=0.001) as mem, counter:
        t0 = time.perf_counter()
        fn()
        dt = time.perf_counter() - t0
    out = {"growth_mb": mem.peak_mb, "max_rss_mb": max_rss_mb(), "base_mb": mem._base / 2**20}
    out.update(time_s=dt, gflop=counter.get_total_flops() / 1e9)
    print(json.dumps(out))


# ----------------------------------------------------------------------------- loss rows


def _loss_rows(quick: bool) -> list[Row]:
    sizes = [(16, 256, 300, "cpu preset")] + ([] if quick else [(8, 1000, 500, "paper")])
    rows = []
    for B, N, M, label in sizes:
        b = _batch(B, 64, N, M, 20)
        g = torch.Generator().manual_seed(2)
        frozen = {
            "quat": torch.nn.functional.normalize(torch.randn(B, N, 4, generator=g), dim=-1),
            "trans": b["t"][:, None] + 0.01 * torch.randn(B, N, 3, generator=g),
            "conf": torch.rand(B, N, generator=g) * 0.9 + 0.05,
        }

        def loss_only(fn, frozen=frozen, b=b):
            out = {k: v.clone().requires_grad_() for k, v in frozen.items()}
            fn(out, b).backward()

        check = (ours_add(frozen, b) - textbook_add(frozen, b)).abs().item()
        fns = {"ours": lambda: loss_only(ours_add), "textbook": lambda: loss_only(textbook_add)}
        for threads in (THREADS, 1):
            torch.set_num_threads(threads)
            _interleaved(fns, 2)  # warm-up
            reps = 5 if quick else 9
            times = _interleaved(fns, reps)
            t_ref = _stats(times["textbook"])[0]
            for k in ("textbook", "ours"):
                med, iqr = _stats(times[k])
                rows.append(
                    Row("loss", f"ADD fwd+bwd {k}, {label} B={B} N={N} M={M}, {threads} thr",
                        med, iqr, "s", reps, ratio=t_ref / med,
                        note="ratio = textbook / this" + (f"; |diff| {check:.1e}" if k == "ours" else ""))
                )  # fmt: skip
        torch.set_num_threads(THREADS)
    return rows


def run(quick: bool = False, thorough: bool = False) -> list[Row]:
    plan = "quick" if quick else "thorough" if thorough else "full"
    torch.set_num_threads(THREADS)
    torch.manual_seed(0)
    fp32 = _matmul_tflops(torch.float32)
    bf16 = _matmul_tflops(torch.bfloat16, n=512 if quick else 1024)  # small: may be emulated
    bf16_ok = bf16 > fp32
    if not bf16_ok:
        print(
            f"bf16 rows skipped: bf16 matmul {bf16:.3f} TFLOP/s < fp32 {fp32:.3f} TFLOP/s "
            "(no AVX512-BF16/AMX: bf16 is emulated on this CPU)",
            file=sys.stderr,
        )
    rows = [
        Row("model", "matmul 2048^2 fp32", fp32, unit="TFLOP/s", repeats=3),
        Row("model", "matmul bf16 (512^2 quick, 1024^2 full)", bf16, unit="TFLOP/s", repeats=1),
    ]
    rows += _loss_rows(quick)
    rows += _model_rows(plan, fp32, bf16_ok)
    return rows


if __name__ == "__main__":
    if "--peak" in sys.argv:
        i = sys.argv.index("--peak")
        _peak_subprocess(sys.argv[i + 1], int(sys.argv[i + 2]))
    else:
        t0 = time.perf_counter()
        print(format_table(run(quick="--quick" in sys.argv, thorough="--thorough" in sys.argv)))
        print(f"total {time.perf_counter() - t0:.0f} s", file=sys.stderr)
