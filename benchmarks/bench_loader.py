"""Data loading throughput (samples/s) beside the model's training step rate.

On a small synthetic tree (the generator's default 320x240 frames, generated once into the temp
dir and reused): DTTDMobileDataset through a DataLoader at the CPU preset (N=256, S=64, batch 16)
and at paper scale (N=1000, S=160, batch 8), with 0 and 2 workers, with and without the
in-RAM crop cache (``cache_crops="preload"``), plus the index build time per frame and the
CPU-preset DTTDNet training step rate (forward + loss + backward + AdamW step, float32), so the
two rates can be compared: loading must not be the bottleneck.

Run: ``python benchmarks/bench_loader.py [--quick]``.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from pathlib import Path

import torch
from torch.utils.data import DataLoader

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from common import PeakMemory, Row, format_table, time_repeated  # noqa: E402
from dttd.data import DTTDMobileDataset  # noqa: E402

BENCH = "loader"
CPU_PRESET = {"num_points": 256, "crop_size": 64, "num_model_points": 200, "batch": 16}
PAPER = {"num_points": 1000, "crop_size": 160, "num_model_points": 500, "batch": 8}


def synthetic_tree(num_frames: int) -> Path:
    """A generated synthetic tree of ``num_frames`` training frames (cached in the temp dir)."""
    from dttd.data.datamodule import synthetic_complete
    from dttd.data.sources import synthetic_dataset_dir
    from dttd.data.synthetic import SyntheticConfig, generate_dataset

    fields = {"num_train_frames": num_frames, "num_val_frames": 1, "num_test_frames": 1}
    cfg = SyntheticConfig.from_dict(fields)
    root = synthetic_dataset_dir(Path(tempfile.gettempdir()) / "dttd-bench", fields)
    if not synthetic_complete(root):
        generate_dataset(root, cfg, workers=2, progress=False)
    return root


def _dataset(root: Path, setting: dict, cache: str, **kw) -> DTTDMobileDataset:
    return DTTDMobileDataset(
        root,
        "config/train_data_list.txt",
        num_points=setting["num_points"],
        crop_size=setting["crop_size"],
        num_model_points=setting["num_model_points"],
        augment=True,
        cache_crops=cache,
        progress=False,
        **kw,
    )


def _loader_rate(ds, batch: int, workers: int, repeats: int) -> tuple[float, float, float]:
    """(median samples/s, IQR samples/s, peak MB) of full epochs over ``ds``."""
    loader = DataLoader(
        ds, batch_size=batch, shuffle=True, num_workers=workers, persistent_workers=workers > 0
    )

    def epoch():
        for _ in loader:
            pass

    with PeakMemory() as mem:
        med, _, times = time_repeated(epoch, repeats=repeats, warmup=1)  # warm-up starts workers
    rates = sorted(len(ds) / t for t in times)
    spread = (
        rates[(3 * len(rates)) // 4] - rates[len(rates) // 4] if len(rates) >= 4 else float("nan")
    )
    return len(ds) / med, spread, mem.peak_mb


def _model_rate(num_classes: int, repeats: int) -> tuple[float, float] | None:
    """CPU-preset DTTDNet m8p4 training steps: (median samples/s, IQR) or None if absent."""
    try:
        from omegaconf import OmegaConf

        from dttd.models import DTTDNet
        from dttd.models.losses import PoseLoss
    except ImportError:
        return None
    preset = OmegaConf.load(HERE.parent / "conf" / "experiment" / "cpu.yaml")
    widths = OmegaConf.to_container(preset.model)
    N, S, B, M = (CPU_PRESET[k] for k in ("num_points", "crop_size", "batch", "num_model_points"))
    net = DTTDNet(num_classes, num_points=N, modality_layers=8, pointwise_layers=4, **widths)
    opt = torch.optim.AdamW(net.parameters(), lr=1e-4)
    loss_fn = PoseLoss()
    g = torch.Generator().manual_seed(0)
    mp = torch.randn(B, M, 3, generator=g) * 0.05
    batch = {
        "rgb": torch.randn(B, 3, S, S, generator=g),
        "points": torch.randn(B, N, 3, generator=g) * 0.05 + torch.tensor([0, 0, 0.7]),
        "choose": torch.randint(0, S * S, (B, N), generator=g),
        "obj_id": torch.randint(0, num_classes, (B,), generator=g),
        "model_points": mp,
        "target": mp + torch.tensor([0, 0, 0.7]),
        "R": torch.eye(3).expand(B, 3, 3).clone(),
        "t": torch.tensor([0, 0, 0.7]).expand(B, 3).clone(),
    }
    symmetric = torch.zeros(B, dtype=torch.bool)
    net.train()

    def step():
        out = net(batch["rgb"], batch["points"], batch["choose"], batch["obj_id"])
        loss = loss_fn(out, batch, symmetric)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    med, iqr, _ = time_repeated(step, repeats=repeats, warmup=1)
    return B / med, iqr


def run(quick: bool = False) -> list[Row]:
    repeats = 2 if quick else 4
    t0 = time.perf_counter()
    root = synthetic_tree(16)  # one tree for both modes: generated once, then reused
    gen_s = time.perf_counter() - t0
    rows: list[Row] = []

    probe = _dataset(root, CPU_PRESET, "none", index_cache=False)
    t0 = time.perf_counter()
    probe._scan_frames()  # the index build alone (2 threads), without loading model points
    index_s = time.perf_counter() - t0
    n_frames = len(probe.frames)
    rows.append(
        Row(BENCH, "index build (labels + depths, no cache)", index_s / n_frames * 1e3, unit="ms/frame",
            repeats=1, note=f"{len(probe)} instances / {n_frames} frames; tree ready in {gen_s:.1f} s")
    )  # fmt: skip

    cases = [(CPU_PRESET, "cpu", w, c) for w in (0, 2) for c in ("none", "preload")]
    cases += [(PAPER, "paper", w, "none") for w in (0, 2)]
    if quick:
        cases = [c for c in cases if c[1] == "cpu" and (c[2] == 0 or c[3] == "none")]
    reference = {}
    for setting, name, workers, cache in cases:
        ds = _dataset(root, setting, cache)
        rate, spread, peak = _loader_rate(ds, setting["batch"], workers, repeats)
        reference.setdefault(name, rate)
        label = f"{name} N={setting['num_points']} S={setting['crop_size']} b={setting['batch']}"
        rows.append(
            Row(BENCH, f"{label} workers={workers} cache={cache}", rate, spread, unit="samples/s",
                repeats=repeats, peak_mem_mb=peak, ratio=rate / reference[name],
                note=f"ratio = rate / workers=0 cache=none; cache {ds.cache_nbytes / 2**20:.1f} MB")
        )  # fmt: skip

    model = None if quick else _model_rate(probe.num_classes, repeats=2)
    if model is None:
        why = "--quick (a step takes seconds)" if quick else "dttd.models.DTTDNet absent"
        rows.append(Row(BENCH, "model train step", float("nan"), note=f"skipped: {why}"))
    else:
        rate, spread = model
        rows.append(
            Row(BENCH, "model train step cpu m8p4 b=16 fp32", rate, spread, unit="samples/s",
                repeats=2, ratio=reference["cpu"] / rate,
                note="ratio = loader (workers=0, no cache) / model rate; > 1: loading keeps up")
        )  # fmt: skip
    return rows


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true")
    print(format_table(run(quick=p.parse_args().quick)))
