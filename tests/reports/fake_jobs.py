"""Hand-made job directories in the layout every training run writes (docs/ARCHITECTURE.md)."""

from __future__ import annotations

import csv
import json
from collections.abc import Mapping, Sequence
from pathlib import Path

import yaml

from dttd.reports.sweep import Job, job_dir

BLOCK_KEYS = (
    "add_auc",
    "adds_auc",
    "add_or_adds_auc",
    "add_lt_1cm",
    "add_lt_2cm",
    "adds_lt_1cm",
    "adds_lt_2cm",
)


def block(
    add_auc: float, adds_auc: float, add_lt_1cm: float, adds_lt_1cm: float, depth_add=0.2, count=4
):
    return {"add_auc": add_auc, "adds_auc": adds_auc, "add_or_adds_auc": add_auc,
            "add_lt_1cm": add_lt_1cm, "add_lt_2cm": add_lt_1cm, "adds_lt_1cm": adds_lt_1cm,
            "adds_lt_2cm": adds_lt_1cm, "count": count, "depth_add": depth_add}  # fmt: skip


def write_done_job(root: Path, job: Job, figures: dict, per_object: dict | None = None,
                   instances: list[tuple[float, float, float]] | None = None,
                   strength: float = 1.0, preset: str = "ablation_cpu",
                   baseline: dict | None = None, source: str = "synthetic",
                   columns: Mapping[str, Sequence[float]] | None = None) -> Path:  # fmt: skip
    """A finished job: ``figures`` is the pooled block, ``per_object`` name -> block,
    ``instances`` (add, adds, depth_add) rows of per_instance.csv (no file when None),
    ``columns`` more per_instance.csv columns (name -> one value per instance, e.g.
    ``rot_err_sym_deg`` in degrees, ``mssd`` and ``diameter`` in metres)."""
    d = job_dir(root, job.key)
    (d / "test").mkdir(parents=True, exist_ok=True)
    per_object = per_object or {"mac_cheese_modified": figures}
    metrics = {"all": figures, "mean_of_objects": figures, "per_object": per_object,
               "run": {"preset": preset, "fit_seconds": 1.0}}  # fmt: skip
    if baseline is not None:  # the centroid + identity baseline's pooled block
        metrics["baseline"] = {"description": "centroid + identity", "all": baseline}
    (d / "test" / "metrics.json").write_text(json.dumps(metrics))
    rows = [{"object": k, **v} for k, v in per_object.items()]
    rows += [{"object": "all (pooled)", **figures}, {"object": "mean of objects", **figures}]
    (d / "test" / "per_object.json").write_text(json.dumps(rows))
    if instances is not None:
        with open(d / "test" / "per_instance.csv", "w", newline="") as f:
            w = csv.writer(f)
            extra = dict(columns or {})
            w.writerow(["frame", "obj_id", "name", "add", "adds", "add_or_adds", "depth_add",
                        *extra])  # fmt: skip
            for i, (add, adds, depth) in enumerate(instances):
                w.writerow(
                    [
                        f"synthetic_test/data/{i:05d}",
                        0,
                        "mac_cheese_modified",
                        add,
                        adds,
                        add,
                        depth,
                        *(values[i] for values in extra.values()),
                    ]
                )
    config = {"preset": preset, "preset_description": "test preset", "seed": int(job.seed or 0),
              "data": {"source": source, "num_points": 128, "crop_size": 64,
                       "synthetic": {"num_train_frames": 240, "num_val_frames": 30,
                                     "num_test_frames": 60, "width": 320, "height": 240,
                                     "lidar": {"strength": strength}}}}  # fmt: skip
    (d / "config_resolved.yaml").write_text(yaml.safe_dump(config))
    (d / "job.json").write_text(json.dumps({"key": job.key, "status": "done", "seconds": 42.0}))
    return d


def write_failed_job(root: Path, job: Job, returncode: int = 1) -> Path:
    d = job_dir(root, job.key)
    d.mkdir(parents=True, exist_ok=True)
    (d / "runner.log").write_text("Traceback (most recent call last):\nRuntimeError: boom\n")
    (d / "job.json").write_text(
        json.dumps({"key": job.key, "status": "failed", "returncode": returncode, "seconds": 3.0})
    )
    return d
