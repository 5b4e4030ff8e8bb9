"""bfloat16 autocast leaves poses and the loss within the noise of float32.

"Noise of float32" is measured, not assumed: the spread of the fp32 results over training seeds.
Reduced precision is acceptable where its deviation from the fp32 run of the same seed is smaller
than the difference between two fp32 runs of different seeds (and, for evaluation, far below the
metrics' 1 cm threshold). bf16 is emulated on CPUs without AVX512-BF16/AMX, so this test checks
correctness only; its speed is measured by benchmarks/bench_model.py.
"""

from __future__ import annotations

import pytest
import torch

from dttd.geometry import quaternion_to_matrix
from dttd.models import DTTDNet, PoseLoss

STEPS = 20


@pytest.fixture
def one_thread():
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def _train(tiny, batch, seed: int, bf16: bool) -> tuple[DTTDNet, list[float]]:
    """``STEPS`` Adam steps on one fixed batch; returns the net and the per-step fp32 losses."""
    torch.manual_seed(seed)
    net = DTTDNet(5, num_points=48, modality_layers=1, pointwise_layers=1, gff=True, **tiny)
    loss_fn = PoseLoss(cdl_reference="cad")
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    symmetric = torch.zeros(len(batch["obj_id"]), dtype=torch.bool)
    losses = []
    for _ in range(STEPS):
        opt.zero_grad()
        with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = net(batch["rgb"], batch["points"], batch["choose"], batch["obj_id"])
        # The loss (norms of small differences) is computed in fp32, as Lightning's bf16-mixed
        # precision does for the ops autocast keeps in fp32.
        out = {k: v.float() for k, v in out.items()}
        loss = loss_fn(out, batch, symmetric)["loss"]
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    return net, losses


def _rotation_angle_deg(Ra: torch.Tensor, Rb: torch.Tensor) -> torch.Tensor:
    cos = ((Ra.transpose(-1, -2) @ Rb).diagonal(dim1=-2, dim2=-1).sum(-1) - 1) / 2
    return torch.rad2deg(torch.arccos(cos.clamp(-1, 1)))


def test_bf16_training_loss_within_fp32_seed_noise(tiny, make_batch, one_thread):
    batch = make_batch(B=4, S=32, N=48, M=40)
    _, fp32_a = _train(tiny, batch, seed=0, bf16=False)
    _, fp32_b = _train(tiny, batch, seed=1, bf16=False)
    _, bf16_a = _train(tiny, batch, seed=0, bf16=True)
    tail = slice(STEPS - 5, STEPS)  # the end of the run, averaged over steps

    def mean(x):
        return sum(x[tail]) / len(x[tail])

    seed_noise = abs(mean(fp32_a) - mean(fp32_b))
    assert abs(mean(bf16_a) - mean(fp32_a)) <= max(seed_noise, 0.02 * mean(fp32_a)), (
        mean(fp32_a),
        mean(fp32_b),
        mean(bf16_a),
    )
    assert mean(bf16_a) < 0.8 * bf16_a[0], "bf16 training did not reduce the loss"


def test_bf16_inference_poses_match_fp32(tiny, make_batch, one_thread):
    batch = make_batch(B=16, S=32, N=48, M=40)
    net, _ = _train(tiny, batch, seed=0, bf16=False)
    net.eval()
    with torch.inference_mode():
        out32 = net(batch["rgb"], batch["points"], batch["choose"], batch["obj_id"])
        with torch.autocast("cpu", dtype=torch.bfloat16):
            out16 = net(batch["rgb"], batch["points"], batch["choose"], batch["obj_id"])
    out16 = {k: v.float() for k, v in out16.items()}
    # Compare per point too: the selected point may differ when two confidences nearly tie.
    Rp32 = quaternion_to_matrix(out32["quat"])
    Rp16 = quaternion_to_matrix(out16["quat"])
    per_point_deg = _rotation_angle_deg(Rp32, Rp16)
    per_point_mm = 1000 * (out32["trans"] - out16["trans"]).norm(dim=-1)
    assert per_point_deg.median() < 1.0 and per_point_mm.median() < 2.0, (
        per_point_deg.median(),
        per_point_mm.median(),
    )
    # Selected poses: bf16 may pick another point only where fp32 confidences nearly tie (an
    # undertrained net's confidences are almost flat), so the point bf16 picks must be within
    # 1% of the best fp32 confidence, and at the fp32-selected point the poses must agree.
    best32 = out32["conf"].argmax(1)
    best16 = out16["conf"].argmax(1)
    conf32 = out32["conf"]
    picked = conf32.gather(1, best16[:, None]).squeeze(1)
    assert (picked >= 0.99 * conf32.max(1).values).all(), (picked, conf32.max(1).values)
    rows = torch.arange(len(best32))
    same_point_mm = 1000 * (out32["trans"][rows, best32] - out16["trans"][rows, best32]).norm(
        dim=-1
    )
    same_point_deg = _rotation_angle_deg(Rp32[rows, best32], Rp16[rows, best32])
    assert same_point_mm.max() < 5.0 and same_point_deg.max() < 3.0, (
        same_point_mm.max(),
        same_point_deg.max(),
    )
