"""Synthetic generator throughput (frames per second) at 640x480 and at the default size.

Rows: render only (scene sampling + ray casting + shading), LiDAR noise only, and full frames
including writing, with 1 and 2 worker processes. Run: ``python benchmarks/bench_synthetic.py``.
"""

from __future__ import annotations

import shutil
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))

from common import PeakMemory, Row, format_table
from dttd.data.synthetic import LidarNoiseConfig, SyntheticConfig, generate_dataset
from dttd.data.synthetic.lidar_noise import apply_lidar_noise
from dttd.data.synthetic.objects import OBJECTS, build_object_mesh
from dttd.data.synthetic.render import camera_intrinsics, render_scene, sample_scene

NAME = "synthetic"


def _fps_row(case: str, seconds_per_frame: list[float], note: str = "", **kw) -> Row:
    fps = [1.0 / s for s in seconds_per_frame]
    q = statistics.quantiles(fps, n=4) if len(fps) >= 4 else [min(fps), 0, max(fps)]
    return Row(NAME, case, statistics.median(fps), q[2] - q[0], "frame/s", len(fps),
               note=note, **kw)  # fmt: skip


def _render_and_noise(size: tuple[int, int], n: int) -> tuple[list[float], list[float]]:
    K = camera_intrinsics(*size)
    cfg = LidarNoiseConfig(strength=1.0)
    render_t, noise_t = [], []
    for i in range(n):
        rng = np.random.default_rng([0, i])
        t0 = time.perf_counter()
        r = render_scene(sample_scene(rng, K, size, sorted(OBJECTS), (3, 6)), K, size, rng)
        t1 = time.perf_counter()
        apply_lidar_noise(r.depth, cfg, rng, albedo=r.albedo, cos_incidence=r.cos_incidence)
        noise_t.append(time.perf_counter() - t1)
        render_t.append(t1 - t0)
    return render_t, noise_t


def _generate_fps(size: tuple[int, int], frames: int, workers: int, repeats: int) -> list[float]:
    """Seconds per frame of ``generate_dataset`` (fresh root each repeat, objects pre-built)."""
    cfg = SyntheticConfig(num_train_frames=frames, num_val_frames=0, num_test_frames=0,
                          width=size[0], height=size[1])  # fmt: skip
    out = []
    for _ in range(repeats):
        root = Path(tempfile.mkdtemp(prefix="bench_synth_"))
        try:
            t0 = time.perf_counter()
            generate_dataset(root, cfg, workers=workers, progress=False)
            out.append((time.perf_counter() - t0) / frames)
        finally:
            shutil.rmtree(root, ignore_errors=True)
    return out


def run(quick: bool = False) -> list[Row]:
    for obj_id in OBJECTS:  # build every mesh once (process cache) so rows time frames only
        build_object_mesh(obj_id)
    n = 4 if quick else 12
    rows = []
    with PeakMemory() as mem:
        render_t, noise_t = _render_and_noise((640, 480), n)
    rows.append(_fps_row("640x480 render only", render_t, peak_mem_mb=mem.peak_mb))
    rows.append(_fps_row("640x480 LiDAR noise only (strength 1)", noise_t))
    frames, repeats = (4, 1) if quick else (8, 3)
    one = _generate_fps((640, 480), frames, 1, repeats)
    two = _generate_fps((640, 480), 2 * frames, 2, repeats)
    rows.append(_fps_row("640x480 full frame + write, 1 worker", one))
    rows.append(_fps_row("640x480 full frame + write, 2 workers", two,
                         note="ratio = speed-up over 1 worker",
                         ratio=statistics.median(one) / statistics.median(two)))  # fmt: skip
    d = SyntheticConfig()
    default = _generate_fps((d.width, d.height), 2 * (8 if quick else 24), 2, repeats)
    total = d.num_train_frames + d.num_val_frames + d.num_test_frames
    est = total * statistics.median(default)
    rows.append(_fps_row(f"{d.width}x{d.height} (default) full frame + write, 2 workers",
                         default, note=f"default dataset ({total} frames) ~{est:.0f} s"))  # fmt: skip
    return rows


if __name__ == "__main__":
    quick = "--quick" in sys.argv
    print(format_table(run(quick=quick)))
