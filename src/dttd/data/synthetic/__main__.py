"""CLI: ``python -m dttd.data.synthetic --root DIR [--train N --val N --test N --strength S ...]
[--bop-root DIR]``."""

from __future__ import annotations

import argparse
import time

from .generate import SyntheticConfig, config_hash, generate_dataset
from .lidar_noise import LidarNoiseConfig


def build_parser() -> argparse.ArgumentParser:
    d = SyntheticConfig()
    p = argparse.ArgumentParser(
        prog="python -m dttd.data.synthetic",
        description="Generate a synthetic iPhone-LiDAR RGB-D dataset in the DTTD-Mobile layout. "
        "Re-running with the same settings resumes an interrupted run.",
    )
    p.add_argument("--root", required=True, help="output dataset root")
    p.add_argument("--train", type=int, default=d.num_train_frames, help="training frames")
    p.add_argument("--val", type=int, default=d.num_val_frames, help="validation frames")
    p.add_argument("--test", type=int, default=d.num_test_frames, help="test frames")
    p.add_argument("--width", type=int, default=d.width, help="image width (px)")
    p.add_argument("--height", type=int, default=d.height, help="image height (px)")
    p.add_argument("--min-objects", type=int, default=d.objects_per_frame[0])
    p.add_argument("--max-objects", type=int, default=d.objects_per_frame[1])
    p.add_argument("--strength", type=float, default=LidarNoiseConfig().strength,
                   help="LiDAR noise strength: 0 clean, 1 DTTD-Mobile-like")  # fmt: skip
    p.add_argument("--seed", type=int, default=d.seed)
    p.add_argument("--workers", type=int, default=2, help="parallel processes")
    p.add_argument("--no-progress", action="store_true", help="hide the progress bar")
    p.add_argument("--bop-root", default=None, metavar="DIR",
                   help="also write the dataset in the BOP layout under DIR (docs/BOP.md)")  # fmt: skip
    return p


def main(argv: list[str] | None = None) -> None:
    a = build_parser().parse_args(argv)
    cfg = SyntheticConfig(
        num_train_frames=a.train, num_val_frames=a.val, num_test_frames=a.test,
        width=a.width, height=a.height, objects_per_frame=(a.min_objects, a.max_objects),
        seed=a.seed, lidar=LidarNoiseConfig(strength=a.strength),
    )  # fmt: skip
    t0 = time.perf_counter()
    root = generate_dataset(a.root, cfg, workers=a.workers, progress=not a.no_progress)
    print(f"{root}: config {config_hash(cfg)} done in {time.perf_counter() - t0:.1f} s")
    if a.bop_root:
        from .bop_export import export_bop

        t0 = time.perf_counter()
        bop_root = export_bop(root, a.bop_root, progress=not a.no_progress)
        print(f"{bop_root}: BOP layout written in {time.perf_counter() - t0:.1f} s")


if __name__ == "__main__":
    main()
