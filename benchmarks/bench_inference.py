"""Inference latency of the exported pose graph (network + pose selection) on each route.

The graph is :class:`dttd.inference.export.PoseGraph` of DTTDNet built from the composed configs
(random weights: latency does not depend on them), at the CPU preset (m2p1, the main job's
sizes) and the paper preset (M8P4 + GFF, N = 1000 points, 160-px crops). Cases, each in objects
per second and seconds per object:

* ``object``: one object, batch 1;
* ``frame x1``: a frame of 3 objects, one forward per object;
* ``frame x3``: the same frame in one batched forward (what ``PosePredictor`` does).

Routes: torch eager fp32 (the reference: ratio 1.00), torch eager with bf16 autocast (only where
this CPU has native bf16: AMX or AVX512-BF16), ``torch.compile`` (inductor, fp32, and with bf16
autocast where native; the compile time in the note), and onnxruntime fp32 on the exported ONNX
file (its threads do not spin between runs, which would slow the interleaved reference). Every route of a case is
timed interleaved with the reference (ref, route, ref, route, ...) so that drifting machine load
hits both alike; medians over the repeats. The paper reports 17.2 ms per object (58 objects/s)
on an RTX A6000; that figure is in the notes for scale, it is not measured here.

What limits a route: the graph's FLOPs per object (``torch.utils.flop_counter``) over its
time, against this run's measured fp32 matmul rate (a 2048 x 2048 x 2048 GEMM), in the note.

Run: ``python benchmarks/bench_inference.py [--quick] [--preset cpu|paper]``.
"""

from __future__ import annotations

import statistics
import sys
import tempfile
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from hydra import compose, initialize_config_dir
from hydra.utils import instantiate
from omegaconf import OmegaConf

import dttd.lit.config  # noqa: F401  (registers the schemas and resolvers)
from common import Row, format_table, iqr
from dttd.inference.export import PoseGraph, example_inputs
from dttd.models import full_model_config, model_label
from dttd.utils.hardware import cpu_has_native_bf16, describe_cpu

CONF = Path(__file__).resolve().parents[1] / "conf"
CLASSES = 18
FRAME_OBJECTS = 3
PAPER_MS_PER_OBJECT = 17.2  # DTTDNet on an RTX A6000 (the paper's figure)
PRESETS = {"cpu": ["model=m2p1"], "paper": ["model=m8p4", "+gff=true"]}


def _graph(preset: str):
    with initialize_config_dir(config_dir=str(CONF), version_base="1.3"):
        cfg = compose("train", overrides=[f"experiment={preset}", *PRESETS[preset]])
    model_cfg = full_model_config(OmegaConf.to_container(cfg.model, resolve=True))
    net = instantiate(model_cfg, num_classes=CLASSES, _convert_="all").eval()
    return PoseGraph(net).eval(), model_cfg, int(cfg.data.num_points), int(cfg.data.crop_size)


def _matmul_gflops(repeats: int = 5) -> float:
    a, b = torch.randn(2048, 2048), torch.randn(2048, 2048)
    a @ b
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        a @ b
        times.append(time.perf_counter() - t0)
    return 2 * 2048**3 / statistics.median(times) / 1e9


def _flops(graph, args) -> float:
    from torch.utils.flop_counter import FlopCounterMode

    with torch.no_grad(), FlopCounterMode(display=False) as counter:
        graph(*args)
    return float(counter.get_total_flops())


def _routes(graph, N: int, S: int, quick: bool) -> dict:
    """Route name -> (callable on torch inputs, note)."""
    routes: dict = {}

    def eager(*args):
        with torch.inference_mode():
            return graph(*args)

    routes["torch eager fp32"] = (eager, "")
    if cpu_has_native_bf16():

        def bf16(*args):
            with torch.inference_mode(), torch.autocast("cpu", dtype=torch.bfloat16):
                return graph(*args)

        routes["torch eager bf16"] = (bf16, "autocast")
    for bf16 in (False, True) if cpu_has_native_bf16() else (False,):
        name = "torch.compile bf16" if bf16 else "torch.compile"
        try:
            torch._dynamo.reset()
            compiled = torch.compile(graph, dynamic=False)

            def run_compiled(*args, compiled=compiled, bf16=bf16):
                with torch.inference_mode(), torch.autocast("cpu", torch.bfloat16, enabled=bf16):
                    return compiled(*args)

            t0 = time.perf_counter()
            for B in (1, FRAME_OBJECTS):
                run_compiled(*example_inputs(B, N, S, CLASSES))
            kind = "bf16 autocast" if bf16 else "fp32"
            note = f"compiled in {time.perf_counter() - t0:.0f} s (inductor, {kind})"
            routes[name] = (run_compiled, note)
        except Exception as err:  # no compiler, an unsupported op: say so, keep the others
            routes[name] = (None, f"failed: {type(err).__name__}: {str(err)[:80]}")
    try:
        import onnxruntime as ort

        from dttd.inference.export import export_onnx

        tmp = Path(tempfile.mkdtemp()) / "graph.onnx"
        settings = {"num_points": N, "crop_size": S, "min_valid_pixels": 1, "seed": 0,
                    "class_names": {k: str(k) for k in range(CLASSES)}}  # fmt: skip
        parity = export_onnx(graph.net, settings, tmp)
        options = ort.SessionOptions()
        # no busy-waiting threads after a run: they would slow the interleaved torch calls
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        session = ort.InferenceSession(str(tmp), options, providers=["CPUExecutionProvider"])

        def onnx(*args):
            names = ("rgb", "points", "choose", "obj_id")
            return session.run(None, {k: a.numpy() for k, a in zip(names, args, strict=True)})

        routes["onnxruntime fp32"] = (
            onnx,
            f"onnxruntime {ort.__version__}, vs eager: {parity['rotation_deg']:.1e} deg, "
            f"{parity['translation_m'] * 1000:.1e} mm",
        )
    except Exception as err:
        routes["onnxruntime fp32"] = (None, f"failed: {type(err).__name__}: {str(err)[:80]}")
    return routes


def _cases(N: int, S: int) -> dict:
    """Case name -> (list of input batches one call each, objects)."""
    one = example_inputs(1, N, S, CLASSES, seed=1)
    singles = [example_inputs(1, N, S, CLASSES, seed=s) for s in range(FRAME_OBJECTS)]
    frame = example_inputs(FRAME_OBJECTS, N, S, CLASSES, seed=1)
    return {
        "object": ([one], 1),
        f"frame x1 ({FRAME_OBJECTS} forwards)": (singles, FRAME_OBJECTS),
        f"frame x{FRAME_OBJECTS} (batched)": ([frame], FRAME_OBJECTS),
    }


def _time(fn, batches) -> float:
    t0 = time.perf_counter()
    for args in batches:
        fn(*args)
    return time.perf_counter() - t0


def run(quick: bool = False, presets: tuple[str, ...] = ("cpu", "paper")) -> list[Row]:
    torch.manual_seed(0)
    rows: list[Row] = []
    gflops = _matmul_gflops()
    for preset in presets:
        graph, model_cfg, N, S = _graph(preset)
        label = model_label(model_cfg)
        flops = _flops(graph, example_inputs(1, N, S, CLASSES))
        repeats = (3 if quick else 7) if preset == "cpu" else (2 if quick else 5)
        routes = _routes(graph, N, S, quick)
        reference = routes["torch eager fp32"][0]
        for case, (batches, objects) in _cases(N, S).items():
            for route, (fn, note) in routes.items():
                name = f"{preset} {label} {case}: {route}"
                if fn is None:
                    rows.append(Row("inference", name, float("nan"), note=note))
                    continue
                pair = [reference, fn] if fn is not reference else [reference]
                for f in pair:
                    _time(f, batches)  # warm-up
                times: list[list[float]] = [[] for _ in pair]
                for _ in range(repeats):
                    for i, f in enumerate(pair):
                        times[i].append(_time(f, batches) / objects)
                ref, per = statistics.median(times[0]), statistics.median(times[-1])
                rate = flops / per / 1e9
                extra = (f"{1 / per:.1f} objects/s (paper, A6000: {1000 / PAPER_MS_PER_OBJECT:.0f});"
                         f" {rate:.1f} GFLOP/s = {100 * rate / gflops:.0f} % of fp32 GEMM")  # fmt: skip
                rows.append(Row(
                    "inference", name, per, iqr(times[-1]), unit="s/object",
                    repeats=repeats, ratio=ref / per, note="; ".join(x for x in (extra, note) if x),
                ))  # fmt: skip
        rows.append(Row("inference", f"{preset} {label}: forward FLOPs per object", flops / 1e9,
                        unit="GFLOP", note=f"N={N} S={S}"))  # fmt: skip
    rows.append(Row("inference", "fp32 GEMM 2048^3 (this run)", gflops, unit="GFLOP/s",
                    note=f"{describe_cpu()}, {torch.get_num_threads()} threads"))  # fmt: skip
    return rows


if __name__ == "__main__":
    chosen = tuple(a.split("=", 1)[1] for a in sys.argv[1:] if a.startswith("--preset="))
    print(format_table(run(quick="--quick" in sys.argv, presets=chosen or ("cpu", "paper"))))
