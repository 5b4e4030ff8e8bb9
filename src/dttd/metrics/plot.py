"""Accuracy-threshold curves (the YCB-Video figure): percentage of instances with distance below
a threshold, for thresholds from 0 to 10 cm.

Drawn on a bare ``matplotlib.figure.Figure`` with the Agg canvas: no pyplot state and no display,
so it works in workers, tests and CI; ``fig.savefig(...)`` writes the file.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import torch
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from dttd.metrics.functional import accuracy_curve, auc

__all__ = ["plot_accuracy_curves", "plot_learning_curve"]

_LABELS = {"add": "ADD", "adds": "ADD-S", "add_or_adds": "ADD(S)"}


def plot_accuracy_curves(
    distances: Mapping[str, torch.Tensor],
    obj_id: torch.Tensor | None = None,
    class_names: Mapping[int, str] | None = None,
    max_threshold: float = 0.1,
    num: int = 201,
    ax=None,
):
    """Plot accuracy-threshold curves, labelled with their AUC.

    Args:
        distances: ``{"add": (n,), "adds": (n,), ...}`` per-instance distances, metres (non-finite
            = failure).
        obj_id: ``(n,)`` class indices; with ``class_names``, one thin curve per object and
            distance is drawn as well as the pooled one.
        class_names: ``{class index: name}``; None draws only the pooled curves.
        max_threshold: the x range and AUC upper end, metres.
        num: number of thresholds per curve.
        ax: an existing axes to draw on (its figure is returned), or None for a new figure.
    Returns:
        ``(fig, ax)``.
    """
    per_object = class_names is not None and obj_id is not None
    if ax is None:
        num_objects = len(set(torch.as_tensor(obj_id).reshape(-1).tolist())) if per_object else 0
        # room for one legend line per curve beside the axes
        height = max(4.8, 0.16 * len(distances) * (1 + num_objects) + 0.8)
        fig = Figure(figsize=(10.0, height) if per_object else (6.4, 4.8))
        FigureCanvasAgg(fig)
        ax = fig.add_subplot(1, 1, 1)
    else:
        fig = ax.figure
    linestyles = ["-", "--", ":", "-."]
    for i, (name, values) in enumerate(distances.items()):
        label = _LABELS.get(name, name)
        style = linestyles[i % len(linestyles)]
        x, y = accuracy_curve(values, max_threshold, num)
        ax.plot(
            x.numpy() * 100.0,
            y.numpy(),
            linestyle=style,
            linewidth=2.2,
            color="black",
            label=f"{label}, all (AUC {auc(values, max_threshold):.2f})",
        )
        if per_object:
            assert class_names is not None  # per_object
            obj = torch.as_tensor(obj_id).reshape(-1)
            values = torch.as_tensor(values).reshape(-1)
            for k in sorted(set(obj.tolist())):
                mask = obj == k
                x, y = accuracy_curve(values[mask], max_threshold, num)
                ax.plot(
                    x.numpy() * 100.0,
                    y.numpy(),
                    linestyle=style,
                    linewidth=0.9,
                    alpha=0.8,
                    label=f"{label}, {class_names.get(k, str(k))} "
                    f"({auc(values[mask], max_threshold):.1f})",
                )
    ax.set_xlim(0.0, max_threshold * 100.0)
    ax.set_ylim(0.0, 100.0)
    ax.set_xlabel("threshold (cm)")
    ax.set_ylabel("accuracy (%)")
    ax.grid(True, alpha=0.3)
    if per_object:
        ax.legend(loc="center left", bbox_to_anchor=(1.01, 0.5), fontsize="x-small")
        fig.subplots_adjust(right=0.66)
    else:
        ax.legend(loc="lower right", fontsize="small")
    return fig, ax


def plot_learning_curve(rows: Sequence[Mapping[str, float]], main_label: str = "main split"):
    """Validation ADD / ADD-S AUC (left) and median rotation errors (right) against minutes.

    ``rows``: :class:`dttd.lit.callbacks.LearningCurve` rows (``minutes`` plus ``val/...``
    keys, and ``val_<set>/...`` of extra evaluation sets, drawn dashed; NaN or missing values
    are skipped); ``main_label``: the main split's name. Returns the figure (Agg canvas).
    """
    fig = Figure(figsize=(10, 3.8))
    FigureCanvasAgg(fig)
    left, right = fig.subplots(1, 2)
    minutes = [float(r["minutes"]) for r in rows]

    def series(ax, key, label, style):
        pts = [(m, float(r[key])) for m, r in zip(minutes, rows) if key in r and r[key] == r[key]]
        if pts:
            ax.plot(*zip(*pts), style, label=label)

    extras = sorted({k.split("/")[0][4:] for r in rows for k in r if k.startswith("val_")})
    series(left, "val/add_auc", "ADD AUC" + (f" ({main_label})" if extras else ""), "o-")
    for name in extras:
        series(left, f"val_{name}/add_auc", f"ADD AUC ({name})", "o--")
    tag = f" ({main_label})" if extras else ""
    series(left, "val/adds_auc", f"ADD-S AUC{tag}", "s--")
    series(left, "val/add_lt_2cm", f"ADD < 2 cm (%){tag}", "^:")
    left.set(xlabel="training time (min)", ylabel="validation figure", ylim=(0, 100))
    series(right, "val/rot_err_median", f"plain{tag}", "o-")
    label = "appearance-symmetry-aware" + (f" ({main_label})" if extras else "")
    series(right, "val/rot_err_sym_median", label, "s-")
    for name in extras:
        series(right, f"val_{name}/rot_err_sym_median", f"appearance-aware ({name})", "s--")
    series(right, "val/rot_err_shape_median", f"shape-symmetry-aware{tag}", "^:")
    # 20 deg: the main job's target for the appearance-symmetry-aware median.
    right.axhline(20.0, color="0.6", lw=0.8, ls="--", label="20 deg")
    right.set(xlabel="training time (min)", ylabel="median rotation error (deg)", ylim=(0, 135))
    for ax in (left, right):
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("validation against wall-clock training time")
    return fig


def plot_robustness_curve(rows: Sequence[Mapping[str, float]], title: str = ""):
    """ADD AUC (left) and the appearance-symmetry-aware median rotation error (right) against
    the mean depth-ADD (m) of the test scenes, the model beside the centroid + identity baseline.

    ``rows``: :func:`dttd.jobs.robustness.robustness_rows`. Returns the figure (Agg canvas).
    """
    fig = Figure(figsize=(10, 3.8))
    FigureCanvasAgg(fig)
    left, right = fig.subplots(1, 2)
    order = sorted(rows, key=lambda r: float(r["depth_add_m"]))
    x = [float(r["depth_add_m"]) for r in order]
    for ax, key, ylabel in ((left, "add_auc", "ADD AUC"),
                            (right, "rot_err_sym_median",
                             "appearance-aware median rotation error (deg)")):  # fmt: skip
        ax.plot(x, [float(r[f"model/{key}"]) for r in order], "o-", label="model")
        ax.plot(x, [float(r[f"baseline/{key}"]) for r in order], "s--", color="0.5",
                label="baseline: centroid + identity R")  # fmt: skip
        for r in order:
            ax.annotate(f"{float(r['strength']):g}", (float(r["depth_add_m"]),
                        float(r[f"model/{key}"])), fontsize=7, xytext=(3, 3),
                        textcoords="offset points")  # fmt: skip
        ax.set(xlabel="mean depth-ADD of the test scenes (m)", ylabel=ylabel)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8)
    left.set_ylim(0, 100)
    right.set_ylim(0, 180)
    # DTTD-Mobile's mean depth-ADD (the paper's Table 1).
    for ax in (left, right):
        ax.axvline(0.239, color="0.7", lw=0.8, ls=":")
    fig.suptitle("robustness to depth noise (labels: noise strength; dotted: DTTD-Mobile)"
                 + (f" - {title}" if title and title != "robustness" else ""))  # fmt: skip
    return fig
