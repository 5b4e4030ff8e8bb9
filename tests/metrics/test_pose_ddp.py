"""PoseMetrics under DDP: two gloo processes on the CPU must reproduce the single-process result.

The worker code lives in ``ddp_worker.py`` and is run with ``runpy`` in spawned processes (the
test module itself is imported by pytest under a name a child process cannot re-import).
"""

from __future__ import annotations

import math
import runpy
import socket
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp

WORKER = Path(__file__).with_name("ddp_worker.py")
WORLD_SIZE = 2


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def assert_same(a, b, path="result"):
    """Exact equality of nested dicts of floats (NaN equals NaN)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and list(a) == list(b), f"{path}: keys {list(a)} != {list(b)}"
        for key in a:
            assert_same(a[key], b[key], f"{path}/{key}")
    elif isinstance(a, float) and math.isnan(a):
        assert isinstance(b, float) and math.isnan(b), f"{path}: {a} != {b}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def sorted_instances(inst: dict) -> dict:
    """Per-instance tensors in a canonical order (by obj_id, then the distances)."""
    keys = torch.stack([inst["obj_id"].double(), inst["add"], inst["adds"], inst["depth_add"]], 1)
    order = sorted(range(len(keys)), key=lambda i: tuple(keys[i].nan_to_num(-1.0).tolist()))
    return {name: value[order] for name, value in inst.items()}


@pytest.mark.ddp
def test_ddp_two_ranks_match_single_process(tmp_path):
    ctx = mp.get_context("spawn")
    port = free_port()
    procs = [
        ctx.Process(
            target=runpy.run_path,
            args=(str(WORKER),),
            kwargs={
                "run_name": "__ddp_worker__",
                "init_globals": {
                    "RANK": rank,
                    "WORLD_SIZE": WORLD_SIZE,
                    "PORT": port,
                    "OUT_DIR": str(tmp_path),
                },
            },
        )
        for rank in range(WORLD_SIZE)
    ]
    for p in procs:
        p.start()
    for p in procs:
        p.join(timeout=180)
    for p in procs:
        if p.is_alive():
            p.kill()
    assert [p.exitcode for p in procs] == [0] * WORLD_SIZE

    worker = runpy.run_path(str(WORKER), run_name="ddp_worker_lib")
    model_points, batch = worker["make_data"]()
    single = worker["new_metric"](model_points)
    single.update(**batch)
    expected_compute = single.compute()
    expected_inst = sorted_instances(single.per_instance())
    assert expected_compute["all"]["count"] == worker["NUM_INSTANCES"]

    for rank in range(WORLD_SIZE):
        results = torch.load(tmp_path / f"rank{rank}.pt", weights_only=False)
        for scenario, got in results.items():
            assert_same(got["compute"], expected_compute, f"rank{rank}/{scenario}")
            inst = sorted_instances(got["per_instance"])
            for name, value in expected_inst.items():
                assert torch.equal(inst[name].nan_to_num(-1.0), value.nan_to_num(-1.0)), name
