"""Test-stage outputs of a run (docs/ARCHITECTURE.md, "Run outputs").

``<run>/test/``: ``metrics.json`` (``PoseMetrics.compute()`` + the baseline + run info),
``per_object.{md,csv,json}``, ``per_instance.csv``, ``poses.csv`` (each instance's predicted pose:
``R`` row-major and ``t`` in metres, float32 values written exactly), the same poses as a BOP
results file under ``bop/`` (:mod:`dttd.lit.bop`), ``accuracy_curve.png`` and ``comparison.md``
(model vs the centroid + identity baseline, side by side).
"""

from __future__ import annotations

import csv
import json
import math
import os
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import torch

from dttd.lit.bop import BopExport
from dttd.metrics.spec import metric, table_keys
from dttd.utils.io import atomic_write_text

__all__ = [
    "COLUMNS",
    "comparison_markdown",
    "log_media",
    "per_object_rows",
    "to_builtin",
    "write_test_outputs",
]

#: Per-object table columns: (key in a PoseMetrics block, header), from the spec table.
COLUMNS: tuple[tuple[str, str], ...] = tuple((k, metric(k).label) for k in table_keys())

#: ``per_instance.csv`` after frame, obj_id and name: (PoseMetrics.per_instance key, header,
#: decimals). Degrees get 4 decimals: beyond that they only show float32 round-off.
PER_INSTANCE_COLUMNS: tuple[tuple[str, str, int], ...] = (
    ("add", "add", 6),
    ("adds", "adds", 6),
    ("add_or_adds", "add_or_adds", 6),
    ("depth_add", "depth_add", 6),
    ("rot_err", "rot_err_deg", 4),
    ("rot_err_sym", "rot_err_sym_deg", 4),
    ("rot_err_shape", "rot_err_shape_deg", 4),
    ("trans_err", "trans_err", 6),
    ("mssd", "mssd", 6),
    ("mspd", "mspd_px", 4),
    ("vsd_recall", "vsd_recall", 4),
    ("diameter", "diameter", 6),  # metres: with mssd, the per-instance BOP recall (reports)
)

#: The figures of the model-vs-baseline comparison: the table's columns that have a direction.
SUMMARY_KEYS: tuple[tuple[str, str], ...] = tuple(
    column for column in COLUMNS if metric(column[0]).higher_is_better is not None
)


def to_builtin(value: Any) -> Any:
    """Tensors, numpy scalars and nested containers -> JSON-able Python (NaN/inf -> None)."""
    if isinstance(value, torch.Tensor):
        value = value.tolist() if value.numel() != 1 else value.item()
    if hasattr(value, "item") and not isinstance(value, list | tuple | dict):
        value = value.item()
    if isinstance(value, Mapping):
        return {str(k): to_builtin(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_builtin(v) for v in value]
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def _fmt(value: Any, key: str) -> str:
    if value is None:
        return "-"
    if key == "count":
        return str(int(value))
    return f"{float(value):.{metric(key).decimals}f}"


def per_object_rows(results: Mapping[str, Any]) -> list[dict[str, Any]]:
    """One row per object (name order), one per object family (``family: <name>``, where the
    objects have families), then the pooled and mean-of-objects rows, last."""
    rows = []
    for name, block in sorted(results["per_object"].items()):
        rows.append({"object": name, **{k: block.get(k) for k, _ in COLUMNS}})
    for name, block in sorted(results.get("per_family", {}).items()):
        rows.append({"object": f"family: {name}", **{k: block.get(k) for k, _ in COLUMNS}})
    rows.append({"object": "all (pooled)", **{k: results["all"].get(k) for k, _ in COLUMNS}})
    mean = results.get("mean_of_objects", {})
    rows.append({"object": "mean of objects", **{k: mean.get(k) for k, _ in COLUMNS}})
    return [to_builtin(r) for r in rows]


def _markdown_table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    lines = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def per_object_markdown(rows: Sequence[Mapping[str, Any]]) -> str:
    headers = ["object", *(h for _, h in COLUMNS)]
    body = [[str(r["object"]), *(_fmt(r[k], k) for k, _ in COLUMNS)] for r in rows]
    return _markdown_table(headers, body)


def comparison_markdown(
    model: Mapping[str, Any], baseline: Mapping[str, Any] | None, *, label: str = "model"
) -> str:
    """Pooled test figures of the model beside the centroid + identity baseline's."""
    headers = ["figure (all objects, pooled)", label]
    if baseline is not None:
        headers += ["baseline (centroid, identity R)", "difference"]
    body = []
    for key, name in SUMMARY_KEYS:
        m = model.get(key)
        row = [name, _fmt(m, key)]
        if baseline is not None:
            b = baseline.get(key)
            diff = None if m is None or b is None else float(m) - float(b)
            row += [_fmt(b, key), "-" if diff is None else f"{diff:+.{metric(key).decimals}f}"]
        body.append(row)
    body.append(["instances", _fmt(model.get("count"), "count")] + (["", ""] if baseline else []))
    return _markdown_table(headers, body)


def write_test_outputs(
    out_dir: str | os.PathLike,
    *,
    results: Mapping[str, Any],
    per_instance: Mapping[str, torch.Tensor],
    frames: Sequence[str] | None,
    class_names: Mapping[int, str],
    poses: torch.Tensor | None = None,
    baseline: Mapping[str, Any] | None = None,
    run_info: Mapping[str, Any] | None = None,
    figure: Any = None,
    bop: BopExport | None = None,
) -> dict[str, Path]:
    """Write the test-stage files into ``out_dir`` and return their paths by kind.

    ``poses (n, 12)``: each instance's predicted ``R`` (row-major) and ``t`` (m), in the order of
    ``per_instance`` (None: no ``poses.csv``). ``bop``: the same poses with their BOP ids, scores
    and times (None: no ``bop/``). A ``per_instance`` without a column (``mspd``, ``vsd_recall``)
    leaves that column empty."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    paths: dict[str, Path] = {}

    metrics = dict(to_builtin(results))
    if baseline is not None:
        metrics["baseline"] = {
            "description": "centroid of the observed points, identity rotation",
            "all": to_builtin(baseline["all"]),
            "mean_of_objects": to_builtin(baseline.get("mean_of_objects", {})),
            "per_object": to_builtin(baseline.get("per_object", {})),
        }
    metrics["run"] = to_builtin(dict(run_info or {}))
    paths["metrics"] = out / "metrics.json"
    atomic_write_text(paths["metrics"], json.dumps(metrics, indent=2, allow_nan=False) + "\n")

    rows = per_object_rows(results)
    paths["per_object_json"] = out / "per_object.json"
    atomic_write_text(paths["per_object_json"], json.dumps(rows, indent=2) + "\n")
    paths["per_object_md"] = out / "per_object.md"
    atomic_write_text(paths["per_object_md"], per_object_markdown(rows))
    paths["per_object_csv"] = out / "per_object.csv"
    with open(paths["per_object_csv"], "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=["object", *(k for k, _ in COLUMNS)])
        writer.writeheader()
        writer.writerows(rows)

    inst = {k: v.detach().cpu().tolist() for k, v in per_instance.items()}
    n = len(inst["obj_id"])
    if frames is not None and len(frames) != n:
        raise ValueError(f"{len(frames)} frame ids for {n} per-instance results")
    paths["per_instance"] = out / "per_instance.csv"
    with open(paths["per_instance"], "w", newline="", encoding="utf-8") as f:
        row_writer = csv.writer(f)
        row_writer.writerow(["frame", "obj_id", "name", *(h for _, h, _ in PER_INSTANCE_COLUMNS)])
        for i in range(n):
            cls = int(inst["obj_id"][i])
            row_writer.writerow(
                [
                    frames[i] if frames is not None else "",
                    cls,
                    class_names.get(cls, str(cls)),
                    *(
                        f"{float(inst[k][i]):.{d}f}" if k in inst else ""
                        for k, _, d in PER_INSTANCE_COLUMNS
                    ),
                ]
            )

    if poses is not None:
        if len(poses) != n:
            raise ValueError(f"{len(poses)} poses for {n} per-instance results")
        paths["poses"] = out / "poses.csv"
        pose_header = [f"r{i}{j}" for i in range(1, 4) for j in range(1, 4)] + ["tx", "ty", "tz"]
        with open(paths["poses"], "w", newline="", encoding="utf-8") as f:
            row_writer = csv.writer(f)
            row_writer.writerow(["frame", "obj_id", "name", *pose_header])
            for i, row in enumerate(poses.float().tolist()):
                cls = int(inst["obj_id"][i])
                # 9 significant digits give a float32 back exactly
                row_writer.writerow(
                    [frames[i] if frames is not None else "", cls,
                     class_names.get(cls, str(cls)), *(f"{v:.9g}" for v in row)]
                )  # fmt: skip

    if bop is not None:
        paths.update(bop.write(out))
    if baseline is not None:
        paths["comparison"] = out / "comparison.md"
        atomic_write_text(paths["comparison"], comparison_markdown(results["all"], baseline["all"]))
    if figure is not None:
        paths["accuracy_curve"] = out / "accuracy_curve.png"
        figure.savefig(paths["accuracy_curve"], dpi=120, bbox_inches="tight")
    return paths


def log_media(
    loggers: Sequence[Any], results: Mapping[str, Any], paths: Mapping[str, Path], key: str = "test"
) -> None:
    """The per-object table and the accuracy curve to the W&B loggers among ``loggers`` (the
    rows just written)."""
    from lightning.pytorch.loggers import WandbLogger

    rows = per_object_rows(results)
    for logger in loggers:
        if not isinstance(logger, WandbLogger):
            continue
        columns = list(rows[0].keys()) if rows else []
        logger.log_table(
            key=f"{key}/per_object", columns=columns, data=[list(r.values()) for r in rows]
        )
        if "accuracy_curve" in paths:
            logger.log_image(key=f"{key}/accuracy_curve", images=[str(paths["accuracy_curve"])])
