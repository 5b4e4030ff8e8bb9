"""DenseFusion's iterative refiner: the release's size, the pose composition, the hand-over from
the estimator, and that it learns to correct a pose."""

from __future__ import annotations

import math

import pytest
import torch

from dttd.geometry import quaternion_to_matrix, random_rotation
from dttd.lit.callbacks import RefineStart
from dttd.models import DenseFusion, PoseLoss
from dttd.models.refiner import PoseRefiner

SMALL = dict(point_widths=(8, 16), fusion_widths=(32, 64), head_widths=(32, 16))
TINY_DF = dict(
    rgb_base_width=8, psp_channels=16, up_channels=(8, 8, 8), d_rgb=8, point_widths=(8, 16),
    fusion_widths=(16, 32), head_widths=(16, 8, 8), rgb_dropout=(0.0, 0.0, 0.0),
    refine_point_widths=(8, 16), refine_fusion_widths=(16, 32), refine_head_widths=(16, 8),
)  # fmt: skip


def test_the_refiner_has_the_releases_parameter_count():
    assert sum(p.numel() for p in PoseRefiner(21).parameters()) == 1_941_331


def test_a_zero_residual_keeps_the_pose_and_a_translation_residual_is_in_the_object_frame():
    ref = PoseRefiner(2, d_rgb=4, **SMALL)
    with torch.no_grad():
        for layer in (ref.rot_out, ref.trans_out):
            layer.weight.zero_()
        ref.trans_out.bias.zero_()
        ref.trans_out.bias.view(2, 3)[1] = torch.tensor([0.01, 0.0, 0.0])
    gen = torch.Generator().manual_seed(0)
    R = random_rotation(2, generator=gen)
    t = torch.tensor([[0.0, 0.0, 0.8], [0.1, 0.0, 0.7]])
    points = torch.randn(2, 16, 3, generator=gen) * 0.03 + t[:, None]
    Rs, ts = ref(points, torch.randn(2, 16, 4), torch.tensor([0, 1]), R, t, iterations=3)
    assert Rs.shape == (2, 3, 3, 3) and ts.shape == (2, 3, 3)
    torch.testing.assert_close(Rs[:, -1], R, atol=1e-6, rtol=0)
    torch.testing.assert_close(ts[0, -1], t[0])  # class 0: no residual
    # Class 1 moves 1 cm along its object x per iteration: 3 cm along R's first column.
    torch.testing.assert_close(ts[1, -1], t[1] + 0.03 * R[1, :, 0], atol=1e-6, rtol=0)
    with pytest.raises(ValueError, match="iterations"):
        ref(points, torch.randn(2, 16, 4), torch.tensor([0, 1]), R, t, iterations=0)


def _inputs(B=2, N=16, S=16, seed=0):
    gen = torch.Generator().manual_seed(seed)
    rgb = torch.randn(B, 3, S, S, generator=gen)
    pts = torch.randn(B, N, 3, generator=gen) * 0.03 + torch.tensor([0.0, 0.0, 0.8])
    choose = torch.randint(0, S * S, (B, N), generator=gen)
    return rgb, pts, choose


def test_densefusion_hands_over_to_the_refiner_and_freezes_the_estimator():
    torch.manual_seed(0)
    net = DenseFusion(3, num_points=16, refine_iterations=2, **TINY_DF)
    rgb, pts, choose = _inputs()
    obj = torch.tensor([0, 2])
    out = net(rgb, pts, choose, obj)
    assert "refine_rot" not in out  # before the start the refiner is not run
    net.start_refinement()
    net.train()
    assert not net.rgb.training and net.refiner.training
    assert not any(
        p.requires_grad for n, p in net.named_parameters() if not n.startswith("refiner")
    )
    out = net(rgb, pts, choose, obj)
    assert out["refine_rot"].shape == (2, 2, 3, 3) and out["refine_trans"].shape == (2, 2, 3)
    R, t, _ = net.select_pose(out)
    torch.testing.assert_close(R, out["refine_rot"][:, -1])
    torch.testing.assert_close(t, out["refine_trans"][:, -1])
    torch.testing.assert_close(out["rot"][:, 0], out["rot"][:, -1])  # one pose per instance
    gen = torch.Generator().manual_seed(1)
    R_gt = random_rotation(2, generator=gen)
    mp = 0.03 * torch.randn(2, 20, 3, generator=gen)
    t_gt = pts.mean(1)
    batch = {"model_points": mp, "target": mp @ R_gt.transpose(1, 2) + t_gt[:, None],
             "R": R_gt, "t": t_gt, "points": pts, "obj_id": obj}  # fmt: skip
    parts = PoseLoss(cdl_reference="none")(out, batch)
    assert parts["refine"] > 0 and parts["loss"] is parts["refine"]
    parts["loss"].backward()
    assert net.refiner.rot_out.weight.grad.abs().sum() > 0
    # Whether it refines travels with the weights.
    fresh = DenseFusion(3, num_points=16, refine_iterations=2, **TINY_DF)
    fresh.load_state_dict(net.state_dict())
    assert bool(fresh.refine_active)
    old = {k: v for k, v in net.state_dict().items() if k != "refine_active"}
    fresh.load_state_dict(old)  # a checkpoint from before the refiner's flag: not refining
    assert not bool(fresh.refine_active)
    with pytest.raises(RuntimeError, match="refine_iterations"):
        DenseFusion(3, num_points=16, **TINY_DF).start_refinement()


class _Trainer:
    sanity_checking = False
    is_global_zero = True

    def __init__(self, value):
        self.callback_metrics = {"val/add_mean": torch.tensor(value)}
        self.current_epoch = 3


def test_refine_start_waits_for_the_margin():
    module = torch.nn.Module()
    module.net = DenseFusion(3, num_points=16, refine_iterations=1, **TINY_DF)
    callback = RefineStart(margin=0.02)
    callback.on_validation_end(_Trainer(0.05), module)
    assert not bool(module.net.refine_active)
    callback.on_validation_end(_Trainer(0.01), module)
    assert bool(module.net.refine_active)
    module.net = DenseFusion(3, num_points=16, **TINY_DF)  # no refiner: left alone
    callback.on_validation_end(_Trainer(0.01), module)
    assert not bool(module.net.refine_active)
    with pytest.raises(ValueError, match="margin"):
        RefineStart(margin=0.0)


def test_the_refiner_learns_to_correct_a_perturbed_pose():
    """One object seen from many poses; the estimate is the truth turned by up to 10 deg and
    moved by up to 2 cm. After training, two iterations must cut the ADD by 40 %."""
    torch.manual_seed(0)
    gen = torch.Generator().manual_seed(0)
    model = (torch.rand(1, 64, 3, generator=gen) - 0.5) * torch.tensor([0.12, 0.06, 0.03])
    ref = PoseRefiner(1, d_rgb=4, point_widths=(32, 64), fusion_widths=(64, 128),
                      head_widths=(64, 32))  # fmt: skip
    opt = torch.optim.Adam(ref.parameters(), lr=3e-3)
    loss_fn = PoseLoss(cdl_reference="none")

    def batch(B=32):
        R_gt = random_rotation(B, generator=gen)
        t_gt = torch.tensor([0.0, 0.0, 0.8]) + 0.05 * torch.randn(B, 3, generator=gen)
        mp = model.expand(B, -1, -1)
        points = mp @ R_gt.transpose(1, 2) + t_gt[:, None]
        axis = torch.nn.functional.normalize(torch.randn(B, 3, generator=gen), dim=-1)
        angle = torch.rand(B, generator=gen) * math.radians(10)
        turn = torch.cat([(angle / 2).cos()[:, None], (angle / 2).sin()[:, None] * axis], -1)
        R0 = R_gt @ quaternion_to_matrix(turn)
        t0 = t_gt + 0.02 * (torch.rand(B, 3, generator=gen) * 2 - 1)
        b = {"model_points": mp, "target": points, "R": R_gt, "t": t_gt, "points": points}
        return b, R0, t0

    obj = torch.zeros(32, dtype=torch.long)
    colour = torch.zeros(32, 64, 4)
    for _ in range(400):
        b, R0, t0 = batch()
        Rs, ts = ref(b["points"], colour, obj, R0, t0, iterations=2)
        loss = loss_fn({"refine_rot": Rs, "refine_trans": ts}, b)["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    b, R0, t0 = batch()
    with torch.no_grad():
        Rs, ts = ref(b["points"], colour, obj, R0, t0, iterations=2)
        before = loss_fn({"refine_rot": R0[:, None], "refine_trans": t0[:, None]}, b)["dis"]
        after = loss_fn({"refine_rot": Rs, "refine_trans": ts}, b)["dis"]
    assert after < 0.6 * before, (float(before), float(after))
