"""Calibration of the LiDAR noise model: mean depth-ADD per object family over a strength sweep.

Renders a fixed set of random scenes once and applies the noise model at each strength, so the
table isolates the effect of ``strength``. ``python -m dttd.data.synthetic.calibrate`` prints it.
"""

from __future__ import annotations

import argparse
import dataclasses
from collections import defaultdict

import numpy as np

from .lidar_noise import LidarNoiseConfig, apply_lidar_noise, depth_add
from .objects import OBJECTS
from .render import RESTING_POSES, camera_intrinsics, render_scene, sample_scene

__all__ = ["FAMILIES", "calibration_table", "format_calibration_table"]

FAMILIES = ("box", "can", "bottle", "fruit", "marker")


def calibration_table(
    strengths: list[float],
    *,
    num_frames: int = 20,
    size: tuple[int, int] = (640, 480),
    seed: int = 0,
    noise: LidarNoiseConfig | None = None,
    table_probability: float = 0.6,
    resting_pose: str = "any_face",
) -> dict[float, dict[str, float]]:
    """strength -> {family: mean depth-ADD (m), "all": mean over instances, "non_marker": ...}.

    Per instance depth-ADD as in docs/REFERENCE.md; families as in ``objects.OBJECTS``. The scenes are
    ``sample_scene``'s with ``table_probability`` and ``resting_pose`` (SyntheticConfig's fields).
    """
    noise = noise or LidarNoiseConfig()
    K = camera_intrinsics(*size)
    frames = []
    for i in range(num_frames):
        rng = np.random.default_rng([seed, i])
        scene = sample_scene(rng, K, size, sorted(OBJECTS), (3, 6), table_probability, resting_pose)
        frames.append(render_scene(scene, K, size, rng))
    table = {}
    for s in strengths:
        cfg = dataclasses.replace(noise, strength=float(s))
        per_family: dict[str, list[float]] = defaultdict(list)
        for i, r in enumerate(frames):
            noisy = apply_lidar_noise(
                r.depth, cfg, np.random.default_rng([seed, i, 1]),
                albedo=r.albedo, cos_incidence=r.cos_incidence,
            )  # fmt: skip
            for obj_id in np.unique(r.label[r.label > 0]):
                mask = r.label == obj_id
                if mask.sum() < 20:
                    continue
                value = depth_add(noisy.depth, r.depth, mask)
                if np.isfinite(value):
                    per_family[OBJECTS[int(obj_id)].family].append(value)
        row = {fam: float(np.mean(v)) for fam, v in per_family.items()}
        every = [x for v in per_family.values() for x in v]
        others = [x for fam, v in per_family.items() if fam != "marker" for x in v]
        row["all"] = float(np.mean(every)) if every else float("nan")
        row["non_marker"] = float(np.mean(others)) if others else float("nan")
        table[float(s)] = row
    return table


def format_calibration_table(table: dict[float, dict[str, float]]) -> str:
    """Markdown table: one row per strength, mean depth-ADD in metres."""
    cols = ["all", "non_marker", *FAMILIES]
    lines = ["| strength | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
    for s, row in table.items():
        cells = [f"{row.get(c, float('nan')):.4f}" for c in cols]
        lines.append(f"| {s:g} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--strengths", type=float, nargs="+", default=[0, 0.05, 0.1, 0.25, 0.5, 1, 2])
    p.add_argument("--frames", type=int, default=20)
    p.add_argument("--width", type=int, default=640)
    p.add_argument("--height", type=int, default=480)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--table-probability",
        type=float,
        default=0.6,
        help="share of tabletop scenes (data=synthetic_tabletop: 1.0)",
    )
    p.add_argument(
        "--resting-pose",
        choices=RESTING_POSES,
        default="any_face",
        help="how objects rest on tables (data=synthetic_tabletop: upright)",
    )
    a = p.parse_args(argv)
    if not 0.0 <= a.table_probability <= 1.0:
        p.error(f"--table-probability must be in [0, 1], got {a.table_probability}")
    table = calibration_table(a.strengths, num_frames=a.frames, size=(a.width, a.height),
                              seed=a.seed, table_probability=a.table_probability,
                              resting_pose=a.resting_pose)  # fmt: skip
    print(format_calibration_table(table))


if __name__ == "__main__":
    main()
