"""PoseLoss, ADD / ADD-S per pose and the Chamfer distance, against brute force."""

from __future__ import annotations

import math

import pytest
import torch

from dttd.geometry import (
    matrix_to_quaternion,
    quaternion_to_matrix,
    random_rotation,
    transform_points,
)
from dttd.models import PoseLoss, add_per_pose, adds_per_pose, chamfer_distance


def _brute_chamfer(a, b):
    d = ((a[:, :, None] - b[:, None]) ** 2).sum(-1)  # (B, N, M)
    return d.min(2).values.mean(1) + d.min(1).values.mean(1)


def _out_from_poses(R, t, conf, recon=None):
    """A network output whose every point predicts the given pose ``R (B,3,3), t (B,3)``."""
    B = R.shape[0]
    N = conf.shape[1]
    quat = matrix_to_quaternion(R)[:, None].expand(B, N, 4)
    out = {"quat": quat, "trans": t[:, None].expand(B, N, 3), "conf": conf}
    if recon is not None:
        out["recon"] = recon
    return out


def test_chamfer_against_brute_force_and_properties():
    g = torch.Generator().manual_seed(1)
    a, b = torch.randn(3, 50, 3, generator=g), torch.randn(3, 70, 3, generator=g)
    torch.testing.assert_close(chamfer_distance(a, b), _brute_chamfer(a, b))
    torch.testing.assert_close(chamfer_distance(a, b), chamfer_distance(b, a))
    assert chamfer_distance(a, a).abs().max() < 1e-12
    a.requires_grad_()
    chamfer_distance(a, b).sum().backward()
    assert torch.isfinite(a.grad).all() and a.grad.abs().sum() > 0


def test_add_per_pose_against_brute_force(make_batch):
    b = make_batch(B=2, M=30)
    R = random_rotation(2 * 7).view(2, 7, 3, 3)
    t = b["t"][:, None] + 0.02 * torch.randn(2, 7, 3)
    got = add_per_pose(R, t, b["R"], b["t"], b["model_points"])
    pred = transform_points(R, t, b["model_points"][:, None])
    expected = (pred - b["target"][:, None]).norm(dim=-1).mean(-1)
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=1e-5)


def test_adds_per_pose_against_brute_force(make_batch):
    b = make_batch(B=2, M=30)
    R = random_rotation(2 * 5).view(2, 5, 3, 3)
    t = b["t"][:, None] + 0.02 * torch.randn(2, 5, 3)
    pred = transform_points(R, t, b["model_points"][:, None])  # (B, N, M, 3)
    d = (b["target"][:, None, :, None] - pred[:, :, None]).norm(dim=-1)  # (B, N, M_gt, M_pred)
    expected = d.min(-1).values.mean(-1)
    got = adds_per_pose(R, t, b["target"], b["model_points"])
    torch.testing.assert_close(got, expected, atol=1e-6, rtol=1e-5)
    assert (got <= add_per_pose(R, t, b["R"], b["t"], b["model_points"]) + 1e-7).all()


def test_ground_truth_pose_gives_zero_distance_and_finite_gradients(make_batch):
    b = make_batch(B=3)
    conf = torch.full((3, 48), 0.5, requires_grad=True)
    out = _out_from_poses(b["R"], b["t"], conf)
    out["quat"] = out["quat"].clone().requires_grad_()
    out["trans"] = out["trans"].clone().requires_grad_()
    parts = PoseLoss(cdl_reference="none")(out, b, torch.tensor([False, True, False]))
    assert parts["dis"].item() < 1e-6
    parts["loss"].backward()
    for x in (conf, out["quat"], out["trans"]):
        assert torch.isfinite(x.grad).all()
    # With dis = 0 the loss is the confidence regulariser alone.
    torch.testing.assert_close(parts["add"], torch.tensor(-0.015 * math.log(0.5)))


def test_adds_invariant_to_the_symmetry_of_a_cylinder():
    K, rings = 24, 5  # points on rings: symmetric under spins of 2 pi / K about z
    ang = torch.arange(K) * 2 * math.pi / K
    z = torch.linspace(-0.05, 0.05, rings)
    ring = torch.stack([0.03 * ang.cos(), 0.03 * ang.sin()], -1)
    pts = torch.cat([torch.cat([ring, zz.expand(K, 1)], -1) for zz in z])[None]  # (1, M, 3)
    R_gt = random_rotation(1)
    t_gt = torch.tensor([[0.1, -0.05, 0.8]])
    spin = quaternion_to_matrix(
        torch.tensor([[math.cos(math.pi / K * 5), 0, 0, math.sin(math.pi / K * 5)]])
    )
    batch = {"model_points": pts, "target": transform_points(R_gt, t_gt, pts), "R": R_gt, "t": t_gt}
    out = _out_from_poses(R_gt @ spin, t_gt, torch.full((1, 8), 0.9))
    loss = PoseLoss(cdl_reference="none")
    assert loss(out, batch, torch.tensor([True]))["dis"] < 1e-6
    assert loss(out, batch, torch.tensor([False]))["dis"] > 0.01  # plain ADD sees the spin


def test_loss_combines_add_and_chamfer(make_batch):
    b = make_batch(B=2)
    out = _out_from_poses(
        b["R"], b["t"] + 0.01, torch.rand(2, 48) * 0.8 + 0.1, recon=torch.randn(2, 48, 3) * 0.05
    )
    for ref, key in (("cad", "model_points"), ("cad_posed", "target"), ("depth", "points")):
        parts = PoseLoss(cdl_reference=ref)(out, b)
        torch.testing.assert_close(parts["chamfer"], chamfer_distance(out["recon"], b[key]).mean())
        torch.testing.assert_close(parts["loss"], parts["add"] + 0.3 * parts["chamfer"])
    none = PoseLoss(cdl_reference="none")(out, b)
    assert none["chamfer"] == 0 and none["loss"] == none["add"]
    torch.testing.assert_close(none["dis"], torch.tensor(0.01 * math.sqrt(3)), atol=1e-6, rtol=1e-5)
    with pytest.raises(ValueError, match="cdl_reference"):
        PoseLoss(cdl_reference="lidar")


def test_dis_is_the_most_confident_points_distance(make_batch):
    b = make_batch(B=1)
    conf = torch.full((1, 48), 0.1)
    conf[0, 7] = 0.9
    out = _out_from_poses(b["R"], b["t"], conf)
    trans = out["trans"].clone()
    trans[0, :] += 0.05
    trans[0, 7] = b["t"][0] + torch.tensor([0.0, 0.02, 0.0])
    out["trans"] = trans
    parts = PoseLoss(cdl_reference="none", w=0.0)(out, b)
    torch.testing.assert_close(parts["dis"], torch.tensor(0.02), atol=1e-6, rtol=1e-5)
    expected_add = (conf[0] * torch.where(torch.arange(48) == 7, 0.02, 0.05 * math.sqrt(3))).mean()
    torch.testing.assert_close(parts["add"], expected_add, atol=1e-6, rtol=1e-5)


def test_symmetric_loss_is_the_minimum_over_the_copies(make_batch):
    """With the shape symmetries of a box, a prediction a half turn off the ground truth costs
    nothing; the plain loss charges it; and the symmetric loss never exceeds the plain one."""
    from dttd.data.synthetic.objects import shape_symmetries
    from dttd.symmetry import symmetry_transforms

    b = make_batch(B=2, M=30)
    S = torch.as_tensor(symmetry_transforms(shape_symmetries(1)), dtype=torch.float32)
    sym = S[None].expand(2, -1, -1, -1)
    half = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))
    conf = torch.full((2, 5), 0.9)
    loss = PoseLoss(cdl_reference="none")
    flipped = _out_from_poses(b["R"] @ half, b["t"], conf)
    assert float(loss(flipped, b, symmetries=sym)["dis"]) < 1e-6
    assert float(loss(flipped, b)["dis"]) > 0.01
    R = random_rotation(2)
    other = _out_from_poses(R, b["t"] + 0.01, conf)
    assert float(loss(other, b, symmetries=sym)["add"]) <= float(loss(other, b)["add"]) + 1e-7


def test_nearest_symmetric_target_against_brute_force(make_batch):
    from dttd.data.synthetic.objects import shape_symmetries
    from dttd.models.losses import nearest_symmetric_target
    from dttd.symmetry import symmetry_transforms

    b = make_batch(B=3, M=40)
    S = torch.as_tensor(symmetry_transforms(shape_symmetries(2), 12), dtype=torch.float32)
    S = S[None].expand(3, -1, -1, -1)
    R = random_rotation(3 * 4).view(3, 4, 3, 3)
    t = b["t"][:, None] + 0.01 * torch.randn(3, 4, 3)
    R_t, t_t, _ = nearest_symmetric_target(R, t, b["R"], b["t"], b["model_points"], S)
    R_k = b["R"][:, None] @ S[..., :3, :3]
    t_k = b["t"][:, None] + (b["R"][:, None] @ S[..., :3, 3:]).squeeze(-1)
    pred = transform_points(R, t, b["model_points"][:, None])  # (B, N, M, 3)
    copies = transform_points(R_k, t_k, b["model_points"][:, None])  # (B, K, M, 3)
    msd = ((pred[:, :, None] - copies[:, None]) ** 2).sum(-1).mean(-1)  # (B, N, K)
    best = msd.argmin(-1)
    idx = torch.arange(3)[:, None]
    torch.testing.assert_close(R_t, R_k[idx, best])
    torch.testing.assert_close(t_t, t_k[idx, best])


def test_six_d_head_outputs_rotations():
    from dttd.models.heads import rotation_from_6d

    x = torch.randn(7, 6, dtype=torch.float64)
    R = rotation_from_6d(x)
    eye = torch.eye(3, dtype=torch.float64).expand(7, 3, 3)
    torch.testing.assert_close(R.transpose(-1, -2) @ R, eye)
    torch.testing.assert_close(torch.linalg.det(R), torch.ones(7, dtype=torch.float64))
    torch.testing.assert_close(rotation_from_6d(torch.tensor([1.0, 0, 0, 0, 1, 0])), torch.eye(3))
