"""The symmetry head: a canonical regression target, a copy classifier, and their composition."""

from __future__ import annotations

import math

import pytest
import torch

from dttd.geometry import random_rotation
from dttd.models import DTTDNet, PoseLoss
from dttd.models.losses import canonical_symmetric_target
from dttd.symmetry import ContinuousSymmetry, Symmetries, axis_angle_matrix, symmetry_transforms

BOX = Symmetries(discrete=(
    [[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]],
    [[-1, 0, 0, 0], [0, 1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]],
))  # fmt: skip
CAN = Symmetries(continuous=(ContinuousSymmetry((0.0, 0.0, 1.0), (0.0, 0.0, 0.01)),))

TINY_NET = dict(
    rgb_base_width=8, psp_channels=16, up_channels=(8, 8, 8), d_rgb=8, point_widths=(8, 8),
    point_global_width=16, point_code_dim=8, decoder=False, modality_d_model=8,
    modality_heads=2, modality_ffn=16, pointwise_d_model=16, pointwise_heads=2, pointwise_ffn=16,
    head_widths=(16, 8, 8), dropout=0.0, rgb_dropout=(0.0, 0.0, 0.0), rotation_repr="6d",
)  # fmt: skip


def _table(*sets: Symmetries, steps: int = 12):
    Ts = [torch.as_tensor(symmetry_transforms(s, steps), dtype=torch.float32) for s in sets]
    K = max(len(T) for T in Ts)
    table = torch.eye(4).expand(len(Ts), K, 4, 4).clone()
    for c, T in enumerate(Ts):
        table[c, : len(T)] = T
    return table, torch.tensor([len(T) for T in Ts])


#: the object-frame extent (m) of the box that :func:`box_print_vote` prints
BOX_EXTENT = (0.1, 0.06, 0.03)


def box_print_vote(clf, gen: torch.Generator, B: int = 64, N: int = 48):
    """One batch of a box coloured by the signs of x y and x z in its object frame, each view
    with a brightness offset and its raw pose at a random one of the box's 4 copies, through
    the copy classifier ``clf``: ``(logits (B, 4), fit (B, 4), the true copy (B,))``."""
    table, _ = _table(BOX)
    x = (torch.rand(B, N, 3, generator=gen) - 0.5) * torch.tensor(BOX_EXTENT)
    s = x.sign()
    colour = torch.stack([s[..., 0] * s[..., 1], s[..., 0] * s[..., 2], 0 * s[..., 0]], -1)
    colour = colour + 0.5 * torch.randn(B, 1, 3, generator=gen)  # lighting shifts a view
    R_gt = random_rotation(B, generator=gen)
    t_gt = torch.randn(B, 3, generator=gen) * 0.1 + torch.tensor([0.0, 0.0, 0.8])
    points = x @ R_gt.transpose(1, 2) + t_gt[:, None]
    k = torch.randint(0, 4, (B,), generator=gen)
    S = table[0, k]
    R_raw, t_raw = R_gt @ S[:, :3, :3], t_gt + (R_gt @ S[:, :3, 3:]).squeeze(-1)
    copies = table[0].expand(B, -1, -1, -1)
    logits, fit = clf(colour, points, R_raw, t_raw, copies, torch.zeros(B, dtype=torch.long))
    return logits, fit, k


@pytest.mark.parametrize("sym", [BOX, CAN], ids=["box", "can"])
def test_canonical_target_is_the_same_for_every_symmetric_copy(sym):
    """The point of the canonical target: poses that look alike get one regression target."""
    table, counts = _table(sym)
    S = table[0, : counts[0]]
    R = random_rotation(5, generator=torch.Generator().manual_seed(3))
    t = torch.tensor([0.1, -0.05, 0.8]).expand(5, 3)
    R0, t0, _ = canonical_symmetric_target(R, t, S.expand(5, -1, -1, -1), None)
    for Sk in S:
        Rk = R @ Sk[:3, :3]
        tk = t + (R @ Sk[:3, 3:]).squeeze(-1)
        R1, t1, _ = canonical_symmetric_target(Rk, tk, S.expand(5, -1, -1, -1), None)
        torch.testing.assert_close(R1, R0, atol=1e-5, rtol=0)
        torch.testing.assert_close(t1, t0, atol=1e-5, rtol=0)
    # ...and it is the copy closest to the camera axes.
    trace = torch.einsum("bij,bji->b", R0, torch.eye(3).expand(5, 3, 3))
    for Sk in S:
        assert (torch.einsum("bij,ji->b", R @ Sk[:3, :3], torch.eye(3)) <= trace + 1e-5).all()


def test_padding_is_never_the_canonical_copy():
    table, _ = _table(BOX)
    valid = torch.zeros(1, 6, dtype=torch.bool)
    valid[0, :4] = True
    padded = torch.eye(4).expand(1, 6, 4, 4).clone()
    padded[0, :4] = table[0]
    # A pose whose best real copy is not the identity: the identity padding must not win either.
    R = (torch.as_tensor(axis_angle_matrix([1, 0, 0], math.pi), dtype=torch.float32) @
         torch.as_tensor(axis_angle_matrix([0, 0, 1], 0.2), dtype=torch.float32))[None]  # fmt: skip
    _, _, k = canonical_symmetric_target(R, torch.zeros(1, 3), padded, valid)
    assert int(k) < 4 and int(k) != 0


def _net(num_classes=2, copies=24):
    torch.manual_seed(0)
    return DTTDNet(num_classes, num_points=16, modality_layers=1, pointwise_layers=1,
                   symmetry_copies=copies, **TINY_NET)  # fmt: skip


def _inputs(B=2, N=16, S=16):
    g = torch.Generator().manual_seed(0)
    pts = torch.tensor([0.0, 0.0, 0.7]) + 0.03 * torch.randn(B, N, 3, generator=g)
    return torch.randn(B, 3, S, S, generator=g), pts, torch.randint(0, S * S, (B, N), generator=g)


def test_the_output_undoes_the_classified_copy():
    net = _net().eval()
    table, counts = _table(BOX, CAN)
    net.set_symmetries(table, counts)
    rgb, pts, choose = _inputs()
    obj = torch.tensor([0, 1])
    with torch.no_grad():
        out = net(rgb, pts, choose, obj)
    assert out["sym_logits"].shape == (2, 24)
    k = out["sym_logits"].argmax(-1)
    assert int(k[0]) < 4  # padding of the box's 4 copies is never chosen
    for b in range(2):
        S = table[obj[b], k[b]]
        # Composing the output with the chosen copy gives back the raw prediction.
        torch.testing.assert_close(out["rot"][b] @ S[:3, :3], out["rot_raw"][b], atol=1e-5, rtol=0)
        t_back = out["trans"][b] + (out["rot"][b] @ S[:3, 3:]).squeeze(-1)
        torch.testing.assert_close(t_back, out["trans_raw"][b], atol=1e-6, rtol=0)
    R, t, _ = net.select_pose(out)
    assert R.shape == (2, 3, 3) and t.shape == (2, 3)


def test_the_copies_travel_with_the_weights():
    net = _net()
    table, counts = _table(BOX, CAN)
    net.set_symmetries(table, counts)
    other = _net()
    other.load_state_dict(net.state_dict())
    torch.testing.assert_close(other.symmetry_table, net.symmetry_table)
    assert torch.equal(other.symmetry_valid, net.symmetry_valid)


MARKER = Symmetries(
    discrete=([[1, 0, 0, 0], [0, -1, 0, 0], [0, 0, -1, 0], [0, 0, 0, 1]],),
    continuous=(ContinuousSymmetry((0.0, 0.0, 1.0)),),
)  # a thin rod along z: its roll is nearly invisible, its flip (which end is the cap) is not


def _rod(n=200):
    g = torch.Generator().manual_seed(1)
    z = torch.rand(n, generator=g) * 0.14 - 0.07
    a = torch.rand(n, generator=g) * 2 * math.pi
    return torch.stack([0.008 * a.cos(), 0.008 * a.sin(), z], dim=1)


def test_expected_add_decision_counts_copies_that_agree_together():
    net = _net(num_classes=1, copies=24).eval()
    table, counts = _table(MARKER)
    assert int(counts[0]) == 24
    rod = _rod()
    net.set_symmetries(table, counts, model_points={0: rod})
    cost = net.symmetry_cost[0]
    torch.testing.assert_close(cost, cost.T)
    assert float(cost.diagonal().abs().max()) == 0.0
    T = table[0]
    flipped = T[:, 2, 2] < 0  # the copies that swap the rod's ends
    assert float(cost[0, flipped].min()) > 4 * float(cost[0, ~flipped].max())  # 7 cm against 1.6
    # The classifier is sure of the end, not of the roll: the upright copies share 80 % of the
    # probability, one flipped copy alone is the most probable.
    logits = torch.where(flipped, -10.0, math.log(0.8 / int((~flipped).sum())))
    logits[int(torch.nonzero(flipped)[0])] = math.log(0.2)
    raw = {"rot": torch.eye(3).expand(1, 4, 3, 3), "trans": torch.zeros(1, 4, 3)}
    obj = torch.zeros(1, dtype=torch.long)
    net.copy_decision = "argmax"
    by_argmax = net._classify_copy(logits[None], raw, obj)["rot"][0, 0]
    net.copy_decision = "expected_add"
    by_expected = net._classify_copy(logits[None], raw, obj)["rot"][0, 0]
    assert float(by_argmax[2, 2]) < 0 < float(by_expected[2, 2])  # only the latter keeps the end


def test_a_class_without_points_keeps_the_argmax_and_old_checkpoints_load():
    net = _net().eval()
    table, counts = _table(BOX, CAN)
    net.set_symmetries(table, counts, model_points={0: _rod()})  # class 1 has no points
    assert float(net.symmetry_cost[1].abs().max()) == 0.0
    net.copy_decision = "expected_add"
    logits = torch.randn(2, 24, generator=torch.Generator().manual_seed(2))
    raw = {"rot": torch.eye(3).expand(2, 4, 3, 3), "trans": torch.zeros(2, 4, 3)}
    out = net._classify_copy(logits.clone(), raw, torch.tensor([1, 1]))
    k = logits.argmax(-1)
    torch.testing.assert_close(out["rot"][:, 0], table[1, k, :3, :3].transpose(-1, -2))
    state = {k: v for k, v in net.state_dict().items() if k != "symmetry_cost"}
    other = _net()
    other.set_symmetries(table, counts, model_points={0: _rod()})
    other.load_state_dict(state)  # a checkpoint from before the cost table: keeps its own
    torch.testing.assert_close(other.symmetry_cost, net.symmetry_cost)
    # Refilling from the net's own buffers (what tools/copy_decision.py does) keeps the copies.
    before = net.symmetry_table.clone()
    net.set_symmetries(net.symmetry_table, net.symmetry_valid.sum(1), model_points={1: _rod()})
    torch.testing.assert_close(net.symmetry_table, before)
    assert float(net.symmetry_cost[1].abs().max()) > 0.0


def test_too_many_copies_is_a_clear_error():
    net = _net(copies=8)
    table, counts = _table(BOX, CAN)  # the can needs 12 (12 steps of its revolution)
    with pytest.raises(ValueError, match="symmetry_copies to 12"):
        net.set_symmetries(table, counts)
    with pytest.raises(ValueError, match="6d"):
        DTTDNet(2, num_points=16, modality_layers=1, pointwise_layers=1, symmetry_copies=4,
                **{**TINY_NET, "rotation_repr": "quat"})  # fmt: skip


def test_loss_teaches_the_copy_and_regresses_the_canonical_pose():
    net = _net(num_classes=1, copies=4)
    table, counts = _table(BOX)
    net.set_symmetries(table, counts)
    rgb, pts, choose = _inputs(B=4)
    R_gt = random_rotation(4, generator=torch.Generator().manual_seed(1))
    t_gt = pts.mean(1)
    mp = 0.03 * torch.randn(4, 20, 3, generator=torch.Generator().manual_seed(2))
    batch = {"model_points": mp, "target": mp @ R_gt.transpose(1, 2) + t_gt[:, None],
             "R": R_gt, "t": t_gt, "points": pts, "obj_id": torch.zeros(4, dtype=torch.long)}  # fmt: skip
    out = net(rgb, pts, choose, batch["obj_id"])
    syms = table[batch["obj_id"]]
    loss = PoseLoss(cdl_reference="none", symmetry_target="canonical", symmetry_weight=0.5)
    parts = loss(out, batch, symmetries=syms, symmetry_valid=torch.ones(4, 4, dtype=torch.bool))
    assert parts["symmetry"] > 0 and torch.isfinite(parts["loss"])
    parts["loss"].backward()
    head = net.symmetry_head
    assert any(p.grad is not None and p.grad.abs().sum() > 0 for p in head.parameters())
    with pytest.raises(ValueError, match="canonical"):
        PoseLoss(cdl_reference="none")(out, batch, symmetries=syms)


def test_appearance_copy_classifier_learns_the_copy_from_the_colour_fit_alone():
    """A box coloured by the signs of x y and x z in its object frame (each half turn flips a
    different pair; no linear field tells them), with a brightness offset per view: fitting the field to the pixels at the ground truth's copy (no cross-entropy at all)
    is enough for the argmax to tell the copy."""
    from dttd.models.heads import AppearanceCopyClassifier

    gen = torch.Generator().manual_seed(0)
    clf = AppearanceCopyClassifier(num_classes=1, width=32, points=48)
    opt = torch.optim.Adam(clf.parameters(), lr=3e-3)

    def batch(B=64, N=48):
        return box_print_vote(clf, gen, B, N)

    with torch.no_grad():
        logits, fit, k = batch(B=256)
    assert logits.shape == fit.shape == (256, 4)
    assert (logits.argmax(-1) == k).float().mean() < 0.5  # untrained: no better than a guess
    for _ in range(200):
        _, fit, k = batch()
        loss = fit.gather(1, k[:, None]).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        logits, fit, k = batch(B=256)
    assert (logits.argmax(-1) == k).float().mean() > 0.9
    # The fit is least at the true copy once learnt.
    assert (fit.argmin(-1) == k).float().mean() > 0.6


def test_appearance_copy_classifier_in_the_network_and_the_loss():
    torch.manual_seed(0)
    net = DTTDNet(2, num_points=16, modality_layers=1, pointwise_layers=1, symmetry_copies=24,
                  copy_classifier="appearance", **TINY_NET)  # fmt: skip
    table, counts = _table(BOX, CAN)
    net.set_symmetries(table, counts)
    rgb, pts, choose = _inputs()
    obj = torch.tensor([0, 1])
    out = net(rgb, pts, choose, obj)
    assert out["sym_logits"].shape == out["copy_fit"].shape == (2, 24)
    R_gt = random_rotation(2, generator=torch.Generator().manual_seed(1))
    mp = 0.03 * torch.randn(2, 20, 3, generator=torch.Generator().manual_seed(2))
    t_gt = pts.mean(1)
    batch = {"model_points": mp, "target": mp @ R_gt.transpose(1, 2) + t_gt[:, None],
             "R": R_gt, "t": t_gt, "points": pts, "obj_id": obj}  # fmt: skip
    valid = torch.arange(table.shape[1])[None] < counts[:, None]
    loss = PoseLoss(cdl_reference="none", symmetry_target="canonical", appearance_weight=2.0)
    parts = loss(out, batch, symmetries=table[obj], symmetry_valid=valid)
    copy = canonical_symmetric_target(R_gt, t_gt, table[obj], valid)[2]
    assert torch.allclose(parts["appearance"], out["copy_fit"].gather(1, copy[:, None]).mean())
    without = PoseLoss(cdl_reference="none", symmetry_target="canonical", appearance_weight=0.0)
    rest = without(out, batch, symmetries=table[obj], symmetry_valid=valid)["loss"]
    assert torch.allclose(parts["loss"], rest + 2.0 * parts["appearance"])
    parts["loss"].backward()
    # The field learns; the pose it maps with does not (the raw pose is detached there).
    assert net.symmetry_head.field.out.weight.grad.abs().sum() > 0
    net.zero_grad()
    out = net(rgb, pts, choose, obj)
    out["copy_fit"].sum().backward()
    assert (
        net.heads.conv_r.out.weight.grad is None
        or net.heads.conv_r.out.weight.grad.abs().sum() == 0
    )


def test_copy_points_sets_how_many_points_vote_for_the_copy():
    """With ``copy_points=P`` only the first P observed points enter the copy decision: changing
    a later point's colour leaves the logits alone, changing one of the first P moves them."""
    torch.manual_seed(0)
    net = DTTDNet(2, num_points=16, modality_layers=1, pointwise_layers=1, symmetry_copies=24,
                  copy_classifier="appearance", copy_points=4, **TINY_NET).eval()  # fmt: skip
    assert net.symmetry_head.points == 4
    net.set_symmetries(*_table(BOX, CAN))
    head = net.symmetry_head
    gen = torch.Generator().manual_seed(3)
    colours, points = torch.randn(2, 16, 3, generator=gen), torch.randn(2, 16, 3, generator=gen)
    R = random_rotation(2, generator=gen)
    t, obj = torch.zeros(2, 3), torch.tensor([0, 1])
    copies = net.symmetry_table[obj]
    logits = head(colours, points, R, t, copies, obj)[0]
    later, first = colours.clone(), colours.clone()
    later[:, 10] += 1.0
    first[:, 1] += 1.0
    assert torch.equal(head(later, points, R, t, copies, obj)[0], logits)
    assert not torch.allclose(head(first, points, R, t, copies, obj)[0], logits)
    with pytest.raises(ValueError, match="copy_points"):
        DTTDNet(2, num_points=16, modality_layers=1, pointwise_layers=1, symmetry_copies=24,
                copy_classifier="appearance", copy_points=0, **TINY_NET)  # fmt: skip


def test_appearance_classifier_evaluates_only_the_copies_that_exist():
    """Given ``valid``, the field is evaluated at the existing copies only: their logits and
    fits equal the dense evaluation's, the others are 0, and the gradients agree."""
    from dttd.models.heads import AppearanceCopyClassifier

    gen = torch.Generator().manual_seed(5)
    B, N, K = 3, 10, 6
    clf = AppearanceCopyClassifier(num_classes=2, points=8)
    colours, points = torch.randn(B, N, 3, generator=gen), torch.randn(B, N, 3, generator=gen)
    R, t = random_rotation(B, generator=gen), torch.randn(B, 3, generator=gen)
    copies = torch.eye(4).repeat(B, K, 1, 1)
    copies[..., :3, :3] = random_rotation(B * K, generator=gen).view(B, K, 3, 3)
    obj = torch.tensor([0, 1, 1])
    valid = torch.tensor([[1, 1, 0, 0, 0, 0], [1, 1, 1, 1, 1, 1], [1, 0, 0, 0, 0, 0]]).bool()
    dense = clf(colours, points, R, t, copies, obj)
    dense_grad = torch.autograd.grad(dense[0][valid].sum() + dense[1][valid].sum(),
                                     clf.field.out.weight)[0]  # fmt: skip
    sparse = clf(colours, points, R, t, copies, obj, valid)
    sparse_grad = torch.autograd.grad(sparse[0][valid].sum() + sparse[1][valid].sum(),
                                      clf.field.out.weight)[0]  # fmt: skip
    for d, s in zip(dense, sparse):
        assert torch.allclose(d[valid], s[valid], atol=1e-6)
        assert torch.equal(s[~valid], torch.zeros_like(s[~valid]))
    assert torch.allclose(dense_grad, sparse_grad, atol=1e-5)


def test_class_head_extra_features_equal_concatenating_them():
    from dttd.models.heads import ClassHead

    torch.manual_seed(0)
    head = ClassHead(5 + 3, num_classes=4, k=2, widths=(6, 6))
    x, extra, obj = torch.randn(2, 7, 5), torch.randn(2, 3), torch.tensor([3, 1])
    cat = torch.cat([x, extra[:, None].expand(-1, 7, -1)], -1)
    assert torch.allclose(head(x, obj, extra=extra), head(cat, obj), atol=1e-6)


def test_the_colour_field_can_be_fitted_under_the_ground_truth_pose():
    """``copy_fit_pose="gt"``: the module passes the batch's pose, the network returns the
    field's fit there, the loss uses it, and the predictions do not depend on it."""
    torch.manual_seed(0)
    kw = dict(num_points=16, modality_layers=1, pointwise_layers=1, symmetry_copies=24,
              copy_classifier="appearance", **TINY_NET)  # fmt: skip
    net = DTTDNet(2, copy_fit_pose="gt", **kw).eval()
    assert net.wants_fit_pose and not DTTDNet(2, **kw).wants_fit_pose
    table, counts = _table(BOX, CAN)
    net.set_symmetries(table, counts)
    rgb, pts, choose = _inputs()
    obj = torch.tensor([0, 1])
    R_gt = random_rotation(2, generator=torch.Generator().manual_seed(1))
    t_gt = pts.mean(1)
    plain = net(rgb, pts, choose, obj)
    out = net(rgb, pts, choose, obj, fit_pose=(R_gt, t_gt))
    assert "appearance_fit" not in plain and out["appearance_fit"].shape == (2,)
    assert torch.equal(out["rot"], plain["rot"]) and torch.equal(out["trans"], plain["trans"])
    pixel = torch.gather(rgb.flatten(2), 2, choose[:, None].expand(-1, 3, -1)).transpose(1, 2)
    head = net.symmetry_head
    local = (pts[:, : head.points] - t_gt[:, None]) @ R_gt
    expected = (head.colour_at(local, obj) - pixel[:, : head.points]).square().mean((-1, -2))
    assert torch.allclose(out["appearance_fit"], expected, atol=1e-6)
    mp = 0.03 * torch.randn(2, 20, 3, generator=torch.Generator().manual_seed(2))
    batch = {"model_points": mp, "target": mp @ R_gt.transpose(1, 2) + t_gt[:, None],
             "R": R_gt, "t": t_gt, "points": pts, "obj_id": obj}  # fmt: skip
    valid = torch.arange(table.shape[1])[None] < counts[:, None]
    loss = PoseLoss(cdl_reference="none", symmetry_target="canonical", appearance_weight=1.0)
    parts = loss(out, batch, symmetries=table[obj], symmetry_valid=valid)
    assert torch.allclose(parts["appearance"], out["appearance_fit"].mean())
    with pytest.raises(ValueError, match="copy_fit_pose"):
        DTTDNet(2, copy_fit_pose="pred", **kw)


def test_points_off_the_surface_do_not_vote_with_an_inlier_radius():
    """``inlier_radius``: a point farther than it from the class's surface under the pose
    (a flying pixel, the background) changes neither the logits nor the fit; without a
    surface for the class, with no point near it, or with the radius 0, every point votes."""
    from dttd.models.heads import AppearanceCopyClassifier

    gen = torch.Generator().manual_seed(7)
    grid = torch.stack(
        torch.meshgrid(
            torch.linspace(-0.05, 0.05, 8), torch.linspace(-0.05, 0.05, 8), indexing="ij"
        ),
        -1,
    )
    plane = torch.cat([grid.reshape(-1, 2), torch.zeros(64, 1)], -1)  # z = 0, 64 points
    clf = AppearanceCopyClassifier(num_classes=2, points=8, inlier_radius=0.01, surface_points=32)
    clf.set_surface({0: plane})  # class 1 has no surface
    assert clf.surface_set.tolist() == [True, False]
    B, K = 2, 4
    points = torch.cat(
        [
            plane[torch.randperm(64, generator=gen)[:6]],
            torch.tensor([[0.0, 0.0, 0.1], [0.02, 0.0, -0.05]]),
        ]
    )  # two off it
    points = points.expand(B, -1, -1).clone()
    colours = torch.randn(B, 8, 3, generator=gen)
    R, t = torch.eye(3).expand(B, 3, 3), torch.zeros(B, 3)
    copies = torch.eye(4).repeat(B, K, 1, 1)
    copies[..., :3, :3] = random_rotation(B * K, generator=gen).view(B, K, 3, 3)
    obj = torch.tensor([0, 1])
    before = clf(colours, points, R, t, copies, obj)
    fit_before = clf.fit_at(colours, points, R, t, obj)
    moved = colours.clone()
    moved[:, 6:] += 2.0  # the off-surface points' colours
    after = clf(moved, points, R, t, copies, obj)
    for b, a in zip(before, after):
        assert torch.equal(a[0], b[0])  # class 0: the outliers do not vote
        assert not torch.allclose(a[1], b[1])  # class 1: no surface, every point votes
    fit_after = clf.fit_at(moved, points, R, t, obj)
    assert fit_after[0] == fit_before[0] and fit_after[1] != fit_before[1]
    far = points + torch.tensor([0.0, 0.0, 0.5])  # no point near the surface: all vote
    assert not torch.allclose(clf(moved, far, R, t, copies, obj)[0][0],
                              clf(colours, far, R, t, copies, obj)[0][0])  # fmt: skip
    plain = AppearanceCopyClassifier(num_classes=2, points=8)
    plain.set_surface({0: plane})  # radius 0: nothing to fill, every point votes
    assert plain.surface.shape == (2, 0, 3)
    assert not torch.allclose(plain(moved, points, R, t, copies, obj)[0][0],
                              plain(colours, points, R, t, copies, obj)[0][0])  # fmt: skip
    # A checkpoint from before the surface buffer loads (strictly), keeping every point.
    old = {k: v for k, v in plain.state_dict().items() if not k.startswith("surface")}
    AppearanceCopyClassifier(num_classes=2, points=8).load_state_dict(old)


def test_the_network_fills_the_classifiers_surface_from_the_model_points():
    net = DTTDNet(2, num_points=16, modality_layers=1, pointwise_layers=1, symmetry_copies=24,
                  copy_classifier="appearance", copy_inlier_radius=0.01, **TINY_NET)  # fmt: skip
    points = {0: 0.03 * torch.randn(50, 3), 1: 0.02 * torch.randn(70, 3)}
    net.set_symmetries(*_table(BOX, CAN), model_points=points)
    head = net.symmetry_head
    assert head.surface_set.all() and head.surface.shape == (2, 1024, 3)
    for c, pts in points.items():  # every stored point is one of the class's own
        assert (head.surface[c][:, None] == pts[None]).all(-1).any(-1).all()


def test_copy_points_eval_sets_how_many_points_vote_in_eval_mode():
    """``copy_points_eval``: in eval mode the first ``copy_points_eval`` points vote (a later
    point's colour moves the logits there), in training the first ``copy_points`` only."""
    net = DTTDNet(2, num_points=16, modality_layers=1, pointwise_layers=1, symmetry_copies=24,
                  copy_classifier="appearance", copy_points=4, copy_points_eval=12,
                  **TINY_NET)  # fmt: skip
    net.set_symmetries(*_table(BOX, CAN))
    head = net.symmetry_head
    gen = torch.Generator().manual_seed(4)
    colours, points = torch.randn(2, 16, 3, generator=gen), torch.randn(2, 16, 3, generator=gen)
    R, t, obj = random_rotation(2, generator=gen), torch.zeros(2, 3), torch.tensor([0, 1])
    copies = net.symmetry_table[obj]
    later = colours.clone()
    later[:, 10] += 1.0
    for training, moves in ((True, False), (False, True)):
        head.train(training)
        a, b = (
            head(colours, points, R, t, copies, obj)[0],
            head(later, points, R, t, copies, obj)[0],
        )
        assert torch.allclose(a, b) is not moves
        fit_a, fit_b = (head.fit_at(c, points, R, t, obj) for c in (colours, later))
        assert torch.allclose(fit_a, fit_b) is not moves
    default = DTTDNet(2, num_points=16, modality_layers=1, pointwise_layers=1, symmetry_copies=24,
                      copy_classifier="appearance", copy_points=4, **TINY_NET)  # fmt: skip
    assert default.symmetry_head.eval_points == 4


def test_search_offset_scores_each_copy_by_its_best_shifted_vote_in_eval_mode():
    from dttd.models.heads import AppearanceCopyClassifier

    gen = torch.Generator().manual_seed(1)
    table, _ = _table(BOX)
    B, N = 5, 8
    clf = AppearanceCopyClassifier(num_classes=1, points=N, search_offset=0.01)
    colours, points = (
        torch.randn(B, N, 3, generator=gen),
        torch.randn(B, N, 3, generator=gen) * 0.03,
    )
    R, t = random_rotation(B, generator=gen), torch.randn(B, 3, generator=gen) * 0.01
    copies, obj = table[0].expand(B, -1, -1, -1), torch.zeros(B, dtype=torch.long)
    trained, trained_fit = clf(colours, points, R, t, copies, obj)  # training mode: no search
    clf.eval()
    with torch.no_grad():
        searched, fit = clf(colours, points, R, t, copies, obj)
        clf.search_offset = 0.0
        plain, _ = clf(colours, points, R, t, copies, obj)
        shifts = torch.cat([torch.eye(3), -torch.eye(3)]) * 0.01  # object frame, metres
        # A pose shifted by s in its own frame: R^T (x - t') = R^T (x - t) - s, t' = t + R s.
        votes = [plain] + [clf(colours, points, R, t + R @ s, copies, obj)[0] for s in shifts]
        by_hand = torch.stack(votes).amax(0)
    torch.testing.assert_close(trained.detach(), plain)
    torch.testing.assert_close(fit, trained_fit.detach())
    assert (searched >= plain - 1e-6).all() and (searched > plain + 1e-6).any()
    torch.testing.assert_close(searched, by_hand)
    valid = torch.ones(B, 4, dtype=torch.bool)
    valid[:, 3] = False
    clf.search_offset, clf.search_copies = 0.01, 1  # only each instance's best raw copy
    with torch.no_grad():
        clf.search_offset = 0.0
        raw, _ = clf(colours, points, R, t, copies, obj, valid)
        clf.search_offset = 0.01
        top1, _ = clf(colours, points, R, t, copies, obj, valid)
    best = raw.masked_fill(~valid, float("-inf")).argmax(1)
    rows = torch.arange(B)
    others = torch.ones_like(valid)
    others[rows, best] = False
    torch.testing.assert_close(top1[others], raw[others])  # not searched: the raw vote
    torch.testing.assert_close(top1[rows, best], by_hand.masked_fill(~valid, 0)[rows, best])
    with pytest.raises(ValueError, match="search_offset"):
        AppearanceCopyClassifier(num_classes=1, search_offset=-0.01)


def test_a_pixel_whose_depth_is_off_the_object_votes_where_its_ray_meets_it():
    """``ray_tolerance``: a point whose depth puts it farther than the tolerance from the posed
    surface (the room behind a thin object) is read where its camera ray meets the surface, the
    face nearest the camera where the ray crosses two; a point on the surface, a class without
    a surface and a tolerance of 0 keep where the depth puts them."""
    from dttd.models.heads import AppearanceCopyClassifier

    side = torch.linspace(-0.05, 0.05, 21)  # 5 mm apart
    u, v = torch.meshgrid(side, side, indexing="ij")
    face = torch.stack([u.flatten(), v.flatten(), torch.zeros(441)], -1)
    slab = torch.cat([face, face + torch.tensor([0.0, 0.0, 0.03])])  # two faces, 3 cm apart
    clf = AppearanceCopyClassifier(num_classes=2, points=4, ray_tolerance=0.01,
                                   surface_points=len(slab))  # fmt: skip
    clf.set_surface({0: slab})
    R, t = torch.eye(3)[None], torch.tensor([[0.0, 0.0, 0.5]])  # the z = 0 face nearest
    on = torch.tensor([[0.02, -0.01, 0.0], [0.0, 0.04, 0.0], [-0.03, 0.0, 0.03], [0.01, 0.01, 0.0]])
    true = on + t  # camera frame
    depth_off = true.clone()
    depth_off[:2] *= 2.0  # the same rays, a metre away: the room behind
    obj = torch.tensor([0])
    read = clf.read_along_rays(depth_off[None], R, t, obj)[0]
    assert torch.allclose(read[:2], on[:2], atol=1e-6)  # the nearer face's point on the ray
    assert torch.equal(read[2:], clf.local_coordinates(true[None], R, t)[0][2:])  # kept
    none = clf.read_along_rays(depth_off[None], R, t, torch.tensor([1]))[0]  # no surface
    assert torch.equal(none, clf.local_coordinates(depth_off[None], R, t)[0])
    # In eval mode the vote, and in both modes the fit, read the off-depth pixels as if their
    # depth were right; the training vote reads them where the depth puts them.
    gen = torch.Generator().manual_seed(3)
    colours = torch.randn(1, 4, 3, generator=gen)
    copies = torch.eye(4).repeat(1, 3, 1, 1)
    copies[0, 1:, :3, :3] = random_rotation(2, generator=gen)
    training = [clf(colours, p[None], R, t, copies, obj)[0] for p in (true, depth_off)]
    assert not torch.allclose(training[0], training[1])
    fits = [clf.fit_at(colours, p[None], R, t, obj) for p in (true, depth_off)]
    assert torch.allclose(fits[0], fits[1])
    clf.eval()
    with_ray = [clf(colours, p[None], R, t, copies, obj)[0] for p in (true, depth_off)]
    assert torch.allclose(with_ray[0], with_ray[1])
    clf.ray_tolerance = 0.0
    assert not torch.allclose(clf(colours, depth_off[None], R, t, copies, obj)[0], with_ray[0])
    # Under a rotated pose too: the ray's hit, in the object frame.
    clf.ray_tolerance = 0.01
    axis, angle = torch.tensor([1.0, 1.0, 0.0]) / 2**0.5, torch.tensor(0.7)  # 40 deg
    cross = torch.linalg.cross(torch.eye(3), axis.expand(3, 3))  # rows: e_i x axis
    R2 = (torch.eye(3) * angle.cos() - cross * angle.sin()
          + (1 - angle.cos()) * torch.outer(axis, axis))[None]  # fmt: skip
    assert R2[0, 2, 2] > 0.7  # the slab's +z points away: the z = 0 face is the nearer one
    on2 = face[[30, 200, 321]]
    seen = on2 @ R2[0].T + t
    read2 = clf.read_along_rays(seen[None] * 1.8, R2, t, obj)[0]
    assert torch.allclose(read2, on2, atol=1e-5)
