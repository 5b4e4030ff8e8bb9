"""One rank of the PoseMetrics DDP test (run by test_pose_ddp.py through runpy in a spawned
process; not a test module itself).

``make_data`` builds the same evaluation on every process; ``run_rank`` feeds this rank's share
and saves what ``compute`` and ``per_instance`` return, after the cross-rank sync.
"""

from __future__ import annotations

import math
import os

import torch
import torch.distributed as dist

from dttd.geometry import random_rotation
from dttd.metrics import PoseMetrics

NUM_INSTANCES = 36
# Uneven shares, each rank in several updates of unequal size: (rank 0 batches, rank 1 batches).
SHARES = {"uneven": ([3, 4], [10, 1, 18]), "rank1_empty": ([20, 16], [])}


def make_data(seed: int = 0):
    """Model points of three classes (one symmetric) and a batch of poses, float64."""
    g = torch.Generator().manual_seed(seed)
    model_points = {
        0: (torch.rand(50, 3, generator=g, dtype=torch.float64) - 0.5) * 0.1,
        2: (torch.rand(35, 3, generator=g, dtype=torch.float64) - 0.5) * 0.2,
        4: (torch.rand(70, 3, generator=g, dtype=torch.float64) - 0.5) * 0.06,
    }
    n = NUM_INSTANCES
    obj_id = torch.tensor([0, 2, 4, 0, 4])[torch.arange(n) % 5]
    R_gt = random_rotation(n, g, torch.float64)
    t_gt = torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.1 + torch.tensor([0, 0, 0.8])
    R_pred = R_gt.clone()
    far = torch.arange(n) % 3 == 0
    R_pred[far] = random_rotation(int(far.sum()), g, torch.float64)
    t_pred = t_gt + torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.012
    t_pred[5] = math.nan  # a failed prediction
    valid = torch.ones(n, dtype=torch.bool)
    valid[7] = False  # a lost detection
    depth_add = torch.rand(n, generator=g, dtype=torch.float64) * 0.3
    depth_add[obj_id == 4] = math.nan
    batch = dict(
        R_pred=R_pred,
        t_pred=t_pred,
        R_gt=R_gt,
        t_gt=t_gt,
        obj_id=obj_id,
        depth_add=depth_add,
        valid=valid,
    )
    return model_points, batch


def new_metric(model_points) -> PoseMetrics:
    return PoseMetrics(model_points, symmetric_classes=[2], class_names={0: "a", 2: "b", 4: "c"})


def feed(metric: PoseMetrics, batch: dict, sizes: list[int], start: int) -> None:
    for size in sizes:
        metric.update(**{k: v[start : start + size] for k, v in batch.items()})
        start += size


def run_rank(rank: int, world_size: int, port: int, out_dir: str) -> None:
    os.environ["MASTER_ADDR"] = "127.0.0.1"
    os.environ["MASTER_PORT"] = str(port)
    torch.set_num_threads(1)
    dist.init_process_group("gloo", rank=rank, world_size=world_size)
    try:
        model_points, batch = make_data()
        results = {}
        for scenario, (sizes0, sizes1) in SHARES.items():
            metric = new_metric(model_points)
            if rank == 0:
                feed(metric, batch, sizes0, 0)
            else:
                feed(metric, batch, sizes1, sum(sizes0))
            results[scenario] = {"compute": metric.compute(), "per_instance": metric.per_instance()}
        torch.save(results, os.path.join(out_dir, f"rank{rank}.pt"))
    finally:
        dist.destroy_process_group()


if __name__ == "__ddp_worker__":
    run_rank(RANK, WORLD_SIZE, PORT, OUT_DIR)  # noqa: F821  (globals given by runpy)
