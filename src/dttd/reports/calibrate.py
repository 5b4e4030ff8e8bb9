"""Calibration of the LiDAR noise model: mean depth-ADD per object and family over strengths.

Renders a fixed set of random scenes of one generator config once and applies the noise model at
each strength, so the table isolates the effect of ``strength``. The scenes matter as much as
the noise: an object's border error is the depth step to whatever lies behind it (the table a
few centimetres away, or a wall metres away).

CLI (composes ``conf/data/<name>.yaml``, so it measures exactly what a run of that data gets)::

    python -m dttd.reports.calibrate --data synthetic_tabletop_dttd --frames 60 \\
        --out docs/results/cpu/noise_calibration
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import io
import subprocess
import sys
from collections import defaultdict
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from dttd.data.synthetic.generate import SyntheticConfig
from dttd.data.synthetic.lidar_noise import apply_lidar_noise, depth_add
from dttd.data.synthetic.objects import OBJECTS
from dttd.data.synthetic.render import camera_intrinsics, render_scene, sample_scene

__all__ = [
    "FAMILIES",
    "calibration_figure",
    "calibration_table",
    "format_calibration_table",
    "format_object_table",
    "synthetic_config_of",
]

FAMILIES = ("box", "can", "bottle", "fruit", "marker")
#: Instances with fewer mask pixels are left out (their depth-ADD is a handful of pixels).
MIN_MASK_PIXELS = 20


def calibration_table(
    strengths: Sequence[float],
    config: SyntheticConfig | None = None,
    *,
    num_frames: int = 20,
) -> dict[float, dict[str, float]]:
    """strength -> mean depth-ADD (m): per family (``FAMILIES``), per object (its name),
    ``"all"`` (over instances) and ``"non_marker"``; ``"instances"`` counts them.

    Per instance depth-ADD as in docs/REFERENCE.md. The scenes are ``config``'s (its size,
    scene fields, seed and noise settings; the default ``SyntheticConfig()`` when None); only
    ``strength`` changes between rows. Frames are seeded from ``(config.seed, i)``.
    """
    cfg = config or SyntheticConfig()
    size = (cfg.width, cfg.height)
    K = camera_intrinsics(cfg.width, cfg.height, cfg.focal_ratio)
    frames = []
    for i in range(num_frames):
        rng = np.random.default_rng([cfg.seed, i])
        scene = sample_scene(rng, K, size, list(cfg.object_ids), cfg.objects_per_frame,
                             cfg.table_probability, cfg.resting_pose, cfg.camera_roll_deg,
                             cfg.table_layout())  # fmt: skip
        frames.append(render_scene(scene, K, size, rng, texture_style=cfg.texture_style))
    table = {}
    for s in strengths:
        noise = dataclasses.replace(cfg.lidar, strength=float(s))
        per_object: dict[int, list[float]] = defaultdict(list)
        for i, r in enumerate(frames):
            noisy = apply_lidar_noise(
                r.depth, noise, np.random.default_rng([cfg.seed, i, 1]),
                albedo=r.albedo, cos_incidence=r.cos_incidence, gloss=r.gloss,
            )  # fmt: skip
            for obj_id in np.unique(r.label[r.label > 0]):
                mask = r.label == obj_id
                if mask.sum() < MIN_MASK_PIXELS:
                    continue
                value = depth_add(noisy.depth, r.depth, mask)
                if np.isfinite(value):
                    per_object[int(obj_id)].append(value)
        row: dict[str, float] = {}
        for fam in FAMILIES:
            values = [x for k, v in per_object.items() if OBJECTS[k].family == fam for x in v]
            row[fam] = float(np.mean(values)) if values else float("nan")
        for k, v in sorted(per_object.items()):
            row[OBJECTS[k].name] = float(np.mean(v))
        every = [x for v in per_object.values() for x in v]
        others = [x for k, v in per_object.items() if OBJECTS[k].family != "marker" for x in v]
        row["all"] = float(np.mean(every)) if every else float("nan")
        row["non_marker"] = float(np.mean(others)) if others else float("nan")
        row["instances"] = float(len(every))
        table[float(s)] = row
    return table


def format_calibration_table(table: dict[float, dict[str, float]]) -> str:
    """Markdown table: one row per strength, mean depth-ADD (m) over instances and families."""
    cols = ["all", "non_marker", *FAMILIES]
    lines = ["| strength | instances | " + " | ".join(cols) + " |", "|---" * (len(cols) + 2) + "|"]
    for s, row in table.items():
        cells = [f"{row.get(c, float('nan')):.4f}" for c in cols]
        lines.append(f"| {s:g} | {int(row.get('instances', 0))} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def _object_rows(table: dict[float, dict[str, float]]) -> list[tuple[str, str]]:
    """(family, name) of every object in the table, by family then id."""
    names = {n for row in table.values() for n in row}
    order = sorted(OBJECTS.values(), key=lambda o: (FAMILIES.index(o.family), o.id))
    return [(o.family, o.name) for o in order if o.name in names]


def format_object_table(table: dict[float, dict[str, float]]) -> str:
    """Markdown table: one row per object, one column per strength, mean depth-ADD (m); the
    paper's figures where it gives them (DTTD-Mobile: markers 0.37-0.77 m, mean 0.239 m)."""
    from dttd.reports.published import PUBLISHED_DEPTH_ADD, PUBLISHED_MARKER_DEPTH_ADD

    strengths = list(table)
    head = "| object | family | " + " | ".join(f"strength {s:g}" for s in strengths)
    lines = [head + " | DTTD-Mobile (paper) |", "|---" * (len(strengths) + 3) + "|"]
    lo, hi = PUBLISHED_MARKER_DEPTH_ADD
    for fam, name in _object_rows(table):
        cells = [f"{table[s].get(name, float('nan')):.3f}" for s in strengths]
        paper = f"{lo:.2f}-{hi:.2f} (the three markers)" if fam == "marker" else ""
        lines.append(f"| {name} | {fam} | " + " | ".join(cells) + f" | {paper} |")
    mean = [f"**{table[s]['all']:.3f}**" for s in strengths]
    dttd = PUBLISHED_DEPTH_ADD["DTTD-Mobile"]
    lines.append("| **mean over instances** | | " + " | ".join(mean) + f" | **{dttd:.3f}** |")
    return "\n".join(lines)


def table_csv(table: dict[float, dict[str, float]]) -> str:
    """CSV: one row per (strength, key), key a family, an object name, all or non_marker."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(["strength", "key", "mean_depth_add_m"])
    for s, row in table.items():
        for key, value in row.items():
            w.writerow([f"{s:g}", key, f"{value:.6g}"])
    return out.getvalue()


def calibration_figure(table: dict[float, dict[str, float]], strength: float):
    """Bar chart of the mean depth-ADD per object at ``strength`` against the paper's figures
    (DTTD-Mobile's mean as a line, its markers' range as a band); returns the figure."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from dttd.reports.published import PUBLISHED_DEPTH_ADD, PUBLISHED_MARKER_DEPTH_ADD

    rows = _object_rows({strength: table[strength]})
    values = [table[strength][name] for _, name in rows]
    colours = {f: plt.get_cmap("tab10")(i) for i, f in enumerate(FAMILIES)}
    fig, ax = plt.subplots(figsize=(9, 3.8))
    x = np.arange(len(rows))
    ax.bar(x, values, color=[colours[f] for f, _ in rows])
    markers = [i for i, (f, _) in enumerate(rows) if f == "marker"]
    if markers:
        lo, hi = PUBLISHED_MARKER_DEPTH_ADD
        ax.fill_between([min(markers) - 0.45, max(markers) + 0.45], lo, hi, color="0.3",
                        alpha=0.25, label="DTTD-Mobile markers (paper)")  # fmt: skip
    ax.axhline(PUBLISHED_DEPTH_ADD["DTTD-Mobile"], color="k", ls="--",
               label=f"DTTD-Mobile mean (paper) {PUBLISHED_DEPTH_ADD['DTTD-Mobile']:.3f} m")  # fmt: skip
    ax.axhline(table[strength]["all"], color="tab:red", ls=":",
               label=f"synthetic mean {table[strength]['all']:.3f} m")  # fmt: skip
    ax.set_xticks(x, [n.replace("_modified", "") for _, n in rows], rotation=60, ha="right",
                  fontsize=8)  # fmt: skip
    ax.set_ylabel("mean depth-ADD (m)")
    ax.set_title(f"depth-ADD per object, LiDAR strength {strength:g}")
    handles = [plt.Rectangle((0, 0), 1, 1, color=colours[f]) for f in FAMILIES]
    first = ax.legend(handles, FAMILIES, loc="upper left", fontsize=8, ncol=5)
    ax.add_artist(first)
    ax.legend(loc="upper right", fontsize=8)
    fig.tight_layout()
    return fig


def synthetic_config_of(data: str, overrides: Sequence[str] = ()) -> SyntheticConfig:
    """The generator config of ``conf/data/<data>.yaml`` with Hydra ``overrides`` (e.g.
    ``data.synthetic.lidar.strength=0.5``), composed as a training run composes it."""
    from omegaconf import OmegaConf

    from dttd.reports.sweep import compose_job_config

    cfg = compose_job_config([f"data={data}", *overrides])
    synthetic = cfg.data.get("synthetic")
    if synthetic is None:
        raise ValueError(f"data={data} is not a synthetic data config (no data.synthetic)")
    plain = OmegaConf.to_container(synthetic, resolve=True)
    assert isinstance(plain, dict)
    return SyntheticConfig.from_dict({str(k): v for k, v in plain.items()})


def _commit() -> str:
    try:
        out = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True,
                             text=True, check=True, cwd=Path(__file__).parent)  # fmt: skip
        return out.stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def _floats(text: str) -> list[float]:
    try:
        return [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected comma-separated numbers, got {text!r}"
        ) from None


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(prog="python -m dttd.reports.calibrate",
                                description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)  # fmt: skip
    p.add_argument("--data", default="synthetic_tabletop_dttd",
                   help="conf/data/<name>.yaml to calibrate (default: %(default)s)")  # fmt: skip
    p.add_argument("--strengths", type=_floats, default=[0.03, 0.25, 0.5, 1.0, 1.5],
                   help="comma-separated LiDAR strengths (default 0.03,0.25,0.5,1,1.5)")  # fmt: skip
    p.add_argument("--frames", type=int, default=40, help="scenes rendered (default 40)")
    p.add_argument("--figure-strength", type=float, default=1.0,
                   help="the strength of the per-object figure (default 1)")  # fmt: skip
    p.add_argument("--out", type=Path, default=None,
                   help="write <out>.md, <out>.csv and <out>.png (default: print only)")  # fmt: skip
    p.add_argument("overrides", nargs="*", help="Hydra overrides, e.g. data.synthetic.seed=1")
    a = p.parse_args(argv)
    if a.frames < 1:
        p.error(f"--frames must be >= 1, got {a.frames}")
    if a.figure_strength not in a.strengths:
        p.error(f"--figure-strength {a.figure_strength:g} is not among --strengths {a.strengths}")
    cfg = synthetic_config_of(a.data, a.overrides)
    table = calibration_table(a.strengths, cfg, num_frames=a.frames)
    text = format_calibration_table(table) + "\n\n" + format_object_table(table)
    print(text)
    if a.out is None:
        return
    import matplotlib.pyplot as plt

    from dttd.utils.io import atomic_path, atomic_write_text

    command = " ".join(["python -m dttd.reports.calibrate", *(argv or sys.argv[1:])])
    header = (
        f"# Depth-ADD calibration of `data={a.data}`\n\n"
        f"Commit {_commit()}; command: `{command}`. {a.frames} rendered scenes of the data "
        f"config ({cfg.width}x{cfg.height}), the noise model at each strength; mean depth-ADD "
        f"(m) over instances with at least {MIN_MASK_PIXELS} mask pixels.\n\n"
    )
    atomic_write_text(a.out.with_suffix(".md"), header + text + "\n")
    atomic_write_text(a.out.with_suffix(".csv"), table_csv(table))
    fig = calibration_figure(table, a.figure_strength)
    with atomic_path(a.out.with_suffix(".png")) as tmp:
        fig.savefig(tmp, dpi=150, bbox_inches="tight", format="png")
    plt.close(fig)
    print(f"wrote {a.out}.md, .csv, .png")


if __name__ == "__main__":
    main()
