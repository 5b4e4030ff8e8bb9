"""A checkpoint's robustness curve: its test figures at several depth-noise strengths.

``robustness_curve(cfg)`` (``src/robustness.py``, ``conf/robustness.yaml``) evaluates one
checkpoint the way ``src/eval.py`` does, once per LiDAR noise strength of the synthetic test
scenes (``data.synthetic.lidar.strength``), and writes into the run's output directory:

    robustness.csv / robustness.md   one row per strength: mean depth-ADD (m), the model's and the
                                     centroid + identity baseline's ADD AUC, ADD < 2 cm, median
                                     rotation errors, AR MSSD
    robustness.png                   ADD AUC and the appearance-aware median against depth-ADD
    strength_<s>/                    each evaluation's own outputs (test/metrics.json, tables)

Only the test split is generated at each strength (no training or validation frames), once:
the dataset is cached under ``paths.data_dir`` like any synthetic data.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from dttd.lit.config import ConfigError, RobustnessConfig, validate_config
from dttd.utils.io import atomic_path, atomic_write_text

__all__ = ["CURVE_KEYS", "robustness_curve", "robustness_rows"]

#: The pooled figures of each row: (key in the metric table, column name).
CURVE_KEYS = (
    ("add_auc", "ADD AUC"),
    ("add_lt_2cm", "ADD < 2 cm (%)"),
    ("rot_err_sym_median", "R appearance-aware median (deg)"),
    ("rot_err_shape_median", "R shape-aware median (deg)"),
    ("trans_err_median", "t median (m)"),
    ("mssd_ar", "AR MSSD"),
)


def _strength_config(cfg: DictConfig, strength: float) -> DictConfig:
    """The evaluation config of one strength: test frames only, no extra sets."""
    sub = cfg.copy()
    with open_dict(sub):
        sub.pop("strengths", None)
        sub.paths.output_dir = str(Path(cfg.paths.output_dir) / f"strength_{strength:g}")
        sub.data.extra_sets = {}
        sub.data.synthetic.lidar.strength = float(strength)
        sub.data.synthetic.num_train_frames = 0
        sub.data.synthetic.num_val_frames = 0
        sub.extras.print_config = False
    return sub


def robustness_rows(results: list[tuple[float, dict[str, Any]]]) -> list[dict[str, float]]:
    """One row per ``(strength, evaluate() result)``: depth-ADD and the model's and the
    baseline's figures (``model/<key>``, ``baseline/<key>``)."""
    rows = []
    for strength, result in results:
        summary = result["test"] or {}
        model = summary["results"]["all"]
        baseline = (summary.get("baseline") or {}).get("all", {})
        row: dict[str, float] = {
            "strength": float(strength),
            "depth_add_m": float(model.get("depth_add", math.nan)),
            "instances": float(model.get("count", 0)),
        }
        for key, _ in CURVE_KEYS:
            row[f"model/{key}"] = float(model.get(key, math.nan))
            row[f"baseline/{key}"] = float(baseline.get(key, math.nan))
        rows.append(row)
    return rows


def _markdown(rows: list[dict[str, float]], ckpt: str) -> str:
    head = ["strength", "mean depth-ADD (m)", "instances"]
    for _, name in CURVE_KEYS:
        head += [name, f"{name}, baseline"]
    lines = [f"Robustness curve of `{ckpt}`: pooled test figures per LiDAR noise strength.", "",
             "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]  # fmt: skip
    for r in rows:
        cells = [f"{r['strength']:g}", f"{r['depth_add_m']:.3f}", f"{r['instances']:.0f}"]
        for key, _ in CURVE_KEYS:
            digits = 4 if key == "trans_err_median" else 2
            cells += [f"{r[f'model/{key}']:.{digits}f}", f"{r[f'baseline/{key}']:.{digits}f}"]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


def robustness_curve(cfg: DictConfig) -> dict[str, Any]:
    """Evaluate ``cfg.ckpt_path`` at every ``cfg.strengths``; write the curve; return its rows."""
    from dttd.jobs.run import evaluate

    validate_config(cfg, RobustnessConfig)
    strengths = [float(s) for s in cfg.strengths]
    if not strengths or any(not math.isfinite(s) or s < 0 for s in strengths):
        raise ConfigError(f"strengths must be a non-empty list of numbers >= 0, got {strengths}")
    if len(set(strengths)) != len(strengths):
        raise ConfigError(f"strengths lists a strength twice: {strengths}")
    if cfg.data.get("source") != "synthetic":
        raise ConfigError(
            f"a robustness curve needs synthetic test scenes (data.source=synthetic), not "
            f"{cfg.data.get('source')!r}: the noise strength is the generator's"
        )
    out_dir = Path(cfg.paths.output_dir)
    results = []
    for s in sorted(strengths):
        print(f"== noise strength {s:g}", flush=True)
        # "data=..." makes the evaluation take this config's data, not the training run's.
        results.append((s, evaluate(_strength_config(cfg, s), overrides=["data=curve"])))
    rows = robustness_rows(results)
    buf = io.StringIO()
    writer = csv.DictWriter(buf, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    out_dir.mkdir(parents=True, exist_ok=True)
    atomic_write_text(out_dir / "robustness.csv", buf.getvalue())
    atomic_write_text(out_dir / "robustness.md", _markdown(rows, str(cfg.ckpt_path)))
    paths = {"csv": out_dir / "robustness.csv", "md": out_dir / "robustness.md"}
    try:
        from dttd.metrics.plot import plot_robustness_curve

        fig = plot_robustness_curve(rows, title=OmegaConf.select(cfg, "task_name") or "")
        with atomic_path(out_dir / "robustness.png") as tmp:
            fig.savefig(tmp, dpi=110, bbox_inches="tight")
        paths["png"] = out_dir / "robustness.png"
    except Exception as err:  # the figure is a convenience; the CSV holds the data
        print(f"robustness figure failed: {err}")
    print(_markdown(rows, str(cfg.ckpt_path)))
    for name, path in paths.items():
        print(f"{name:<4} {path}")
    return {"rows": rows, "paths": {k: str(v) for k, v in paths.items()}}
