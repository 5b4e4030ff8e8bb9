"""Sweep outputs -> the paper's figures (PNG and PDF, matplotlib Agg).

- :func:`shadow_plot`: per-instance ADD against depth-ADD with a band per method (paper Figs 1, 8),
  from the jobs' ``test/per_instance.csv``.
- :func:`robustness_plot`: ADD AUC against mean depth-ADD per noise strength (seed mean ± std).
- :func:`accuracy_curves`: accuracy-threshold curves (ADD and ADD-S) per table row.
- :func:`gff_token_histogram`: first principal component of the geometry tokens before and after
  the GFF module for one test batch (paper Fig. 9), through a forward hook on ``net.gff``.
- :func:`attention_maps`: last-layer attention of each fusion stage for one sample (paper Fig. 10).

The last two need a finished job's checkpoint; they rebuild its network and test data from the
run's ``config_resolved.yaml``.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
import torch

from dttd.reports.published import PUBLISHED_DEPTH_ADD
from dttd.reports.stats import read_per_instance
from dttd.reports.tables import BASELINE_LABEL

__all__ = [
    "accuracy_curves",
    "attention_maps",
    "capture_gff_tokens",
    "first_principal_component",
    "gff_token_histogram",
    "load_run_model",
    "read_per_instance",
    "robustness_plot",
    "save_figure",
    "shadow_band",
    "shadow_plot",
]


def save_figure(fig, out_base: str | os.PathLike) -> list[Path]:
    """Write ``<out_base>.png`` and ``<out_base>.pdf``; close the figure; return the paths."""
    base = Path(out_base)
    base.parent.mkdir(parents=True, exist_ok=True)
    paths = [base.with_suffix(".png"), base.with_suffix(".pdf")]
    fig.savefig(paths[0], dpi=150, bbox_inches="tight")
    fig.savefig(paths[1], bbox_inches="tight")
    plt.close(fig)
    return paths


def pooled_instances(paths: Sequence[str | os.PathLike]) -> dict[str, np.ndarray]:
    """The per-instance results of several runs, concatenated (empty arrays for none)."""
    parts = [read_per_instance(p) for p in paths if Path(p).is_file()]
    keys = ("add", "adds", "add_or_adds", "depth_add", "obj_id", "name")
    if not parts:
        return {k: np.zeros(0) for k in keys}
    return {k: np.concatenate([p[k] for p in parts]) for k in keys}


# --------------------------------------------------------------------------------------------
# ADD versus depth-ADD
# --------------------------------------------------------------------------------------------
def shadow_band(
    depth_add: np.ndarray, add: np.ndarray, num_bins: int = 8, min_count: int = 3
) -> dict[str, np.ndarray]:
    """Median and 25-75 % band of ``add`` in log-spaced bins of ``depth_add`` (metres).

    Instances with non-positive or non-finite depth-ADD are left out; failed poses (infinite ADD)
    stay in and pull the upper quantile up. Bins with fewer than ``min_count`` instances are
    dropped. Returns ``centre, median, low, high`` arrays of equal length.
    """
    keep = np.isfinite(depth_add) & (depth_add > 0)
    d, a = depth_add[keep], add[keep]
    empty = {k: np.zeros(0) for k in ("centre", "median", "low", "high")}
    if d.size < min_count:
        return empty
    lo, hi = np.log10(d.min()), np.log10(d.max())
    edges = np.logspace(lo, hi if hi > lo else lo + 1e-3, num_bins + 1)
    which = np.clip(np.digitize(d, edges) - 1, 0, num_bins - 1)
    rows = []
    for b in range(num_bins):
        values = a[which == b]
        if values.size >= min_count:
            q = np.quantile(np.where(np.isfinite(values), values, np.inf), [0.25, 0.5, 0.75])
            rows.append((math.sqrt(edges[b] * edges[b + 1]), q[1], q[0], q[2]))
    if not rows:
        return empty
    centre, median, low, high = (np.array(c) for c in zip(*rows))
    return {"centre": centre, "median": median, "low": low, "high": high}


def _reference_lines(ax) -> None:
    for i, (name, value) in enumerate(PUBLISHED_DEPTH_ADD.items()):
        ax.axvline(value, color="0.5", ls=":", lw=1)
        ax.text(value, 0.98 - 0.06 * i, f" {name} (published)", transform=ax.get_xaxis_transform(),
                fontsize=7, color="0.35", va="top")  # fmt: skip


def shadow_plot(
    series: Mapping[str, Mapping[str, np.ndarray]], metric: str = "add", title: str = ""
):
    """Scatter of per-instance ``metric`` (m) against depth-ADD (m), one colour and band per
    method (``series``: label -> :func:`read_per_instance`-style arrays). Returns the figure."""
    fig, ax = plt.subplots(figsize=(6.4, 4.4))
    colours = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (label, inst) in enumerate(series.items()):
        colour = colours[i % len(colours)]
        d, a = np.asarray(inst["depth_add"]), np.asarray(inst[metric])
        ok = np.isfinite(d) & (d > 0) & np.isfinite(a) & (a > 0)
        ax.scatter(d[ok], a[ok], s=6, alpha=0.35, color=colour, linewidths=0)
        band = shadow_band(d, a)
        if band["centre"].size:
            ax.fill_between(band["centre"], band["low"], band["high"], color=colour, alpha=0.2)
            ax.plot(
                band["centre"], band["median"], color=colour, lw=2, label=f"{label} (n={ok.sum()})"
            )
        else:
            ax.plot([], [], color=colour, lw=2, label=f"{label} (n={ok.sum()})")
    lims = [1e-3, 10.0]
    ax.plot(lims, lims, color="0.6", lw=0.8, ls="--", label="ADD = depth-ADD")
    _reference_lines(ax)
    ax.set(
        xscale="log",
        yscale="log",
        xlabel="depth-ADD (m)",
        ylabel=f"{metric.upper().replace('S', '-S')} (m)",
    )
    ax.set_title(title or "Pose error against depth error (median, 25-75 % band)", fontsize=10)
    ax.legend(fontsize=7, loc="lower right")
    ax.grid(alpha=0.3, which="both", lw=0.4)
    return fig


def robustness_plot(
    points: Mapping[str, Sequence[tuple[float, float, Any]]], metric_name: str = "ADD AUC"
):
    """``points``: label -> [(mean depth-ADD m, mean metric, spread), ...] -> the figure; the
    spread is a std over seeds, a ``(lo, hi)`` interval, or None."""
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    intervals = False
    for label, pts in points.items():
        pts = sorted((p for p in pts if p[0] is not None and p[1] is not None), key=lambda p: p[0])
        if not pts:
            continue
        x, y = [p[0] for p in pts], [p[1] for p in pts]
        lower, upper = [], []
        for _, mean, spread in pts:
            if isinstance(spread, tuple):
                intervals = True
                lower.append(max(0.0, mean - spread[0]))
                upper.append(max(0.0, spread[1] - mean))
            else:
                lower.append(spread or 0.0)
                upper.append(spread or 0.0)
        # The trivial baseline as a reference line, not a method.
        style: dict[str, Any] = (
            dict(color="0.45", linestyle="--") if label == BASELINE_LABEL else {}
        )
        ax.errorbar(x, y, yerr=[lower, upper], marker="o", capsize=3, label=label, **style)
    spread_text = "95 % interval over seeds and instances" if intervals else "± std over seeds"
    _reference_lines(ax)
    ax.set(
        xscale="log", xlabel="mean depth-ADD of the test set (m)", ylabel=f"{metric_name} (x100)"
    )
    ax.set_title(f"{metric_name} against depth noise (mean, {spread_text})", fontsize=10)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both", lw=0.4)
    return fig


# --------------------------------------------------------------------------------------------
# Accuracy-threshold curves
# --------------------------------------------------------------------------------------------
def accuracy_curves(series: Mapping[str, Mapping[str, np.ndarray]], max_threshold: float = 0.1):
    """ADD and ADD-S accuracy-threshold curves (percent of instances with distance <= t) per
    label; the legend carries each curve's AUC (the YCB-Video convention, x100)."""
    from dttd.metrics.functional import accuracy_curve, auc

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharey=True)
    for ax, metric, name in zip(axes, ("add", "adds"), ("ADD", "ADD-S")):
        for label, inst in series.items():
            d = torch.as_tensor(np.asarray(inst[metric], dtype=np.float64))
            if d.numel() == 0:
                continue
            t, acc = accuracy_curve(d, max_threshold=max_threshold)
            ax.plot(
                t.numpy() * 100, acc.numpy(), label=f"{label} (AUC {auc(d, max_threshold):.1f})"
            )
        ax.set(
            xlabel="threshold (cm)",
            title=f"{name} accuracy-threshold curve",
            xlim=(0, max_threshold * 100),
        )
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel("instances below threshold (%)")
    return fig


# --------------------------------------------------------------------------------------------
# Model-based figures: GFF tokens, attention maps
# --------------------------------------------------------------------------------------------
def _checkpoint(run_dir: Path) -> Path:
    for name in ("best.ckpt", "last.ckpt"):
        path = run_dir / "checkpoints" / name
        if path.is_file():
            return path
    raise FileNotFoundError(f"{run_dir}/checkpoints holds no best.ckpt or last.ckpt")


def load_run_model(run_dir: str | os.PathLike, num_workers: int = 0) -> tuple[torch.nn.Module, Any]:
    """The trained network of a run (eval mode, CPU) and its datamodule, set up for testing."""
    import yaml
    from hydra.utils import instantiate

    from dttd.checkpoint import load_module

    run = Path(run_dir)
    module = load_module(_checkpoint(run))
    data = yaml.safe_load((run / "config_resolved.yaml").read_text())["data"]
    data.update(num_workers=num_workers, persistent_workers=False, progress=False)
    dm = instantiate(data)
    dm.prepare_data()
    dm.setup("test")
    return module.net.eval(), dm


def first_test_batch(dm, batch_size: int | None = None) -> dict:
    loader = dm.test_dataloader()
    batch = next(iter(loader))
    if batch_size is not None:
        batch = {k: v[:batch_size] for k, v in batch.items()}
    return batch


@torch.no_grad()
def capture_gff_tokens(net, batch: Mapping[str, Any]) -> tuple[torch.Tensor, torch.Tensor]:
    """Geometry tokens entering and leaving ``net.gff`` for ``batch``: two ``(B, N, C)`` tensors.

    Uses a forward hook, so it sees exactly what the network's forward pass feeds the module.
    """
    if getattr(net, "gff", None) is None:
        raise ValueError("the network has no GFF module (trained without +gff=true)")
    captured: dict[str, torch.Tensor] = {}

    def hook(module, inputs, output):
        captured["before"], captured["after"] = inputs[0].detach().float(), output.detach().float()

    handle = net.gff.register_forward_hook(hook)
    try:
        net(batch["rgb"], batch["points"], batch["choose"], batch["obj_id"])
    finally:
        handle.remove()
    return captured["before"], captured["after"]


def first_principal_component(tokens: torch.Tensor) -> np.ndarray:
    """Scores ``(B*N,)`` of ``(B, N, C)`` tokens on their first principal component.

    The sign is fixed so that the largest-magnitude loading is positive (deterministic plots).
    """
    x = tokens.reshape(-1, tokens.shape[-1]).double()
    x = x - x.mean(dim=0, keepdim=True)
    _, _, vh = torch.linalg.svd(x, full_matrices=False)
    v = vh[0]
    v = v * torch.sign(v[v.abs().argmax()])
    return (x @ v).numpy()


def _excess_kurtosis(x: np.ndarray) -> float:
    x = x - x.mean()
    var = float((x**2).mean())
    return float((x**4).mean() / var**2 - 3.0) if var > 0 else float("nan")


def gff_token_histogram(before: torch.Tensor, after: torch.Tensor, bins: int = 60):
    """Histograms of the first-principal-component scores before and after GFF (paper Fig. 9),
    each standardised by its own std so the shapes compare (the module ends with a LayerNorm)."""
    fig, ax = plt.subplots(figsize=(6.0, 3.8))
    for tokens, label in ((before, "before GFF"), (after, "after GFF")):
        s = first_principal_component(tokens)
        s = s / (s.std() or 1.0)
        ax.hist(s, bins=bins, density=True, alpha=0.5,
                label=f"{label} (excess kurtosis {_excess_kurtosis(s):.2f})")  # fmt: skip
    ax.set(xlabel="first principal component score / std", ylabel="density")
    ax.set_title(
        f"Geometry tokens, one test batch ({before.shape[0]} x {before.shape[1]} tokens)",
        fontsize=10,
    )
    ax.legend(fontsize=8)
    return fig


@torch.no_grad()
def attention_maps(net, batch: Mapping[str, Any], index: int = 0):
    """Head-averaged attention of the last layer of each fusion stage for sample ``index``."""
    out = net(
        batch["rgb"], batch["points"], batch["choose"], batch["obj_id"], return_attention=True
    )
    maps = {k: v[index].float().numpy() for k, v in out["attention"].items()}
    if not maps:
        raise ValueError("the network has no fusion stage with attention")
    fig, axes = plt.subplots(
        1, len(maps), figsize=(5.6 * len(maps), 4.6), squeeze=False, layout="constrained"
    )
    for ax, (stage, a) in zip(axes[0], maps.items()):
        im = ax.imshow(a, cmap="viridis", interpolation="nearest")
        fig.colorbar(im, ax=ax, fraction=0.046, pad=0.04)
        n = a.shape[0]
        if stage == "modality":  # tokens [rgb_1..rgb_N, geo_1..geo_N]
            for pos in (n // 2 - 0.5,):
                ax.axhline(pos, color="w", lw=0.8)
                ax.axvline(pos, color="w", lw=0.8)
            ax.set(xlabel="key token (RGB | geometry)", ylabel="query token (RGB | geometry)")
        else:
            ax.set(xlabel="key point", ylabel="query point")
        ax.set_title(f"{stage} fusion, last layer ({n} tokens)", fontsize=10)
    frame = batch.get("frame")
    name = frame[index] if isinstance(frame, list | tuple) else ""
    fig.suptitle(f"Attention maps, sample {name}", fontsize=10)
    return fig
