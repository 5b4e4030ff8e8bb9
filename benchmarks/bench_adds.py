"""ADD-S at the size of the DTTD-Mobile test set: 1,239 instances, 2,620 model points each.

Reference: the usual implementation (bop_toolkit's ``adi``): per pose, transform the model points
by both poses, build a SciPy KD-tree on the predicted-posed points and query it with the
ground-truth-posed points, single-threaded. Compared with ``dttd.metrics.functional.adds``:

* ``kdtree`` (the CPU default): one KD-tree over the model points in the object frame, queried with
  the ground-truth points mapped into each predicted pose's object frame, on torch's threads;
* the same with one thread (how much comes from the algorithm and how much from the threads);
* ``torch`` (the CUDA default, here on the CPU) on a subset, against the reference on that subset.

The methods run interleaved, repeat by repeat, so that load from other processes hits them alike.
Each method's values must equal the reference's (float64; the max abs difference is printed and
asserted below 1e-12 m). Poses: ground truth uniform on SO(3) at 0.4-1.2 m, predictions with
DTTD-Mobile-like errors (about 5 degrees, 1 cm) and 3% gross failures (a random rotation).
"""

from __future__ import annotations

import gc
import os
import statistics
import sys
import time
from pathlib import Path

import numpy as np
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import PeakMemory, Row, format_table, iqr
from dttd.metrics.functional import adds

NUM_INSTANCES = 1239
NUM_POINTS = 2620
TOLERANCE_M = 1e-12


def box_surface_points(n: int, size_m: tuple[float, float, float], rng) -> np.ndarray:
    """``(n, 3)`` points uniform on the surface of a centred box (a cereal-box-like model), m."""
    sx, sy, sz = size_m
    face_areas = np.array([sy * sz, sy * sz, sx * sz, sx * sz, sx * sy, sx * sy])
    face = rng.choice(6, size=n, p=face_areas / face_areas.sum())
    pts = rng.uniform(-0.5, 0.5, size=(n, 3)) * np.array(size_m)
    axis = face // 2
    sign = np.where(face % 2 == 0, -0.5, 0.5)
    pts[np.arange(n), axis] = sign * np.array(size_m)[axis]
    return pts


def make_case(num_instances: int, num_points: int, seed: int = 0):
    """Model points ``(M, 3)`` and poses: R_pred, t_pred, R_gt, t_gt as float64 arrays."""
    rng = np.random.default_rng(seed)
    points = box_surface_points(num_points, (0.08, 0.16, 0.05), rng)
    R_gt = Rotation.random(num_instances, random_state=rng).as_matrix()
    t_gt = rng.uniform([-0.2, -0.2, 0.4], [0.2, 0.2, 1.2], size=(num_instances, 3))
    noise = Rotation.from_rotvec(rng.normal(scale=np.deg2rad(5.0), size=(num_instances, 3)))
    R_pred = noise.as_matrix() @ R_gt
    t_pred = t_gt + rng.normal(scale=0.01, size=(num_instances, 3))
    gross = rng.random(num_instances) < 0.03
    R_pred[gross] = Rotation.random(int(gross.sum()), random_state=rng).as_matrix()
    return points, R_pred, t_pred, R_gt, t_gt


def reference_adds(points, R_pred, t_pred, R_gt, t_gt) -> np.ndarray:
    """bop_toolkit-style ADD-S: one KD-tree per pose on the predicted-posed points, 1 thread."""
    out = np.empty(len(R_pred))
    for i in range(len(R_pred)):
        pred = points @ R_pred[i].T + t_pred[i]
        gt = points @ R_gt[i].T + t_gt[i]
        out[i] = cKDTree(pred).query(gt, k=1)[0].mean()
    return out


def _with_threads(fn, n: int):
    def call():
        before = torch.get_num_threads()
        torch.set_num_threads(n)
        try:
            return fn()
        finally:
            torch.set_num_threads(before)

    return call


def _interleaved(methods: dict, repeats: int) -> dict[str, list[float]]:
    """Time each method once per repeat, in turn (the value check served as the warm-up)."""
    times = {name: [] for name in methods}
    for _ in range(repeats):
        for name, fn in methods.items():
            gc.collect()
            t0 = time.perf_counter()
            fn()
            times[name].append(time.perf_counter() - t0)
    return times


def _first_calls(methods: dict) -> tuple[dict, dict]:
    """Each method's values and peak RSS growth (MiB), from its first call: later calls reuse
    memory the allocator kept, so their growth reads near zero."""
    values, peaks = {}, {}
    for name, fn in methods.items():
        with PeakMemory() as pm:
            values[name] = fn()
        peaks[name] = pm.peak_mb
    return values, peaks


def _rows(methods, reference_name, repeats, label, case_note) -> list[Row]:
    """Check values, then time; rows with ratio = reference / method."""
    values, peaks = _first_calls(methods)
    ref_values = values[reference_name]
    diffs = {name: float(np.max(np.abs(v - ref_values))) for name, v in values.items()}
    for name, diff in diffs.items():
        assert diff <= TOLERANCE_M, f"{name}: values differ from the reference by {diff:.3g} m"
    times = _interleaved(methods, repeats)
    ref_median = statistics.median(times[reference_name])
    load = os.getloadavg()[0]  # other processes on the 2 cores: context for the timings
    rows = []
    for name in methods:
        median = statistics.median(times[name])
        rows.append(
            Row(
                benchmark="adds",
                case=f"{name} [{label}]",
                median=median,
                spread=iqr(times[name]),
                repeats=repeats,
                peak_mem_mb=peaks[name],
                ratio=ref_median / median,
                note=f"max|diff| {diffs[name]:.1e} m; {case_note}; load {load:.1f}",
                extra={"max_abs_diff_m": diffs[name], "loadavg_1min": load},
            )
        )
    return rows


def run(quick: bool = False) -> list[Row]:
    n = 150 if quick else NUM_INSTANCES
    repeats = 3 if quick else 5
    points, R_pred, t_pred, R_gt, t_gt = make_case(n, NUM_POINTS)
    tensors = [torch.from_numpy(x) for x in (R_pred, t_pred, R_gt, t_gt, points)]
    threads = torch.get_num_threads()

    def ours(backend="kdtree", sl=slice(None)):
        Rp, tp, Rg, tg, P = tensors
        return adds(Rp[sl], tp[sl], Rg[sl], tg[sl], P, backend=backend).numpy()

    methods = {
        "per-pose KD-tree (reference)": lambda: reference_adds(points, R_pred, t_pred, R_gt, t_gt),
        f"adds kdtree, {threads} threads": ours,
        "adds kdtree, 1 thread": _with_threads(ours, 1),
    }
    note = f"{n} x {NUM_POINTS} points"
    rows = _rows(methods, "per-pose KD-tree (reference)", repeats, "full", note)

    # The torch backend does M^2 work per instance: fine on a GPU, slow on a CPU; use a subset.
    sub = slice(0, 3 if quick else 12)
    sub_methods = {
        "per-pose KD-tree (reference)": lambda: reference_adds(
            points, R_pred[sub], t_pred[sub], R_gt[sub], t_gt[sub]
        ),
        "adds torch cdist (CPU)": lambda: ours("torch", sub),
    }
    sub_note = f"{sub.stop} x {NUM_POINTS} points"
    rows += _rows(sub_methods, "per-pose KD-tree (reference)", 3, "subset", sub_note)
    return rows


if __name__ == "__main__":
    print(format_table(run(quick="--quick" in sys.argv)))
