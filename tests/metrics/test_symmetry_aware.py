"""Symmetry-aware errors (rotation error over a symmetry set, BOP's MSSD and its recall) against
plain NumPy references, and the property that defines them: a prediction that differs from the
ground truth by a declared symmetry has no error."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dttd.data.synthetic.objects import (
    OBJECTS,
    appearance_symmetries,
    sample_cad_points,
    shape_symmetries,
)
from dttd.geometry import random_rotation
from dttd.metrics import PoseMetrics
from dttd.metrics.functional import (
    MSSD_THRESHOLDS,
    mssd,
    mssd_recall,
    rotation_error_deg,
    rotation_error_sym_deg,
)
from dttd.symmetry import ObjectInfo, Symmetries, symmetry_transforms


def _rot_err_np(R_pred, R_gt, S):
    """Loop reference: min over k of the geodesic angle between R_pred and R_gt S_k."""
    out = []
    for Rp, Rg in zip(R_pred, R_gt):
        best = 180.0
        for T in S:
            c = (np.trace(Rp.T @ Rg @ T[:3, :3]) - 1) / 2
            best = min(best, math.degrees(math.acos(np.clip(c, -1, 1))))
        out.append(best)
    return np.array(out)


def _mssd_np(R_pred, t_pred, R_gt, t_gt, pts, S):
    """bop_toolkit's definition, written out: min over S of max over points."""
    out = []
    for Rp, tp, Rg, tg in zip(R_pred, t_pred, R_gt, t_gt):
        est = pts @ Rp.T + tp
        best = np.inf
        for T in S:
            gt = (pts @ T[:3, :3].T + T[:3, 3]) @ Rg.T + tg
            best = min(best, np.linalg.norm(est - gt, axis=1).max())
        out.append(best)
    return np.array(out)


def _random_poses(B, seed=0):
    g = torch.Generator().manual_seed(seed)
    R = random_rotation(B, generator=g, dtype=torch.float64)
    t = torch.randn(B, 3, generator=g, dtype=torch.float64) * 0.1 + torch.tensor([0, 0, 0.7])
    return R, t


@pytest.mark.parametrize("obj_id", [1, 2, 8, 13])  # box, can, mustard, tea bottle
def test_rotation_error_sym_matches_loop_reference(obj_id):
    S = symmetry_transforms(shape_symmetries(obj_id), steps=24)
    R_pred, _ = _random_poses(6, 1)
    R_gt, _ = _random_poses(6, 2)
    got = rotation_error_sym_deg(R_pred, R_gt, torch.as_tensor(S))
    np.testing.assert_allclose(got.numpy(), _rot_err_np(R_pred.numpy(), R_gt.numpy(), S),
                               atol=1e-6)  # fmt: skip
    assert (got <= rotation_error_deg(R_pred, R_gt) + 1e-9).all()


def test_rotation_error_sym_identity_only_is_the_plain_error():
    R_pred, _ = _random_poses(5, 3)
    R_gt, _ = _random_poses(5, 4)
    got = rotation_error_sym_deg(R_pred, R_gt, torch.eye(4, dtype=torch.float64)[None])
    torch.testing.assert_close(got, rotation_error_deg(R_pred, R_gt))


@pytest.mark.parametrize("obj_id", [1, 2, 10, 15])
def test_mssd_matches_bop_definition(obj_id):
    pts = sample_cad_points(obj_id, 300)
    S = symmetry_transforms(shape_symmetries(obj_id), steps=12)
    R_pred, t_pred = _random_poses(4, 5)
    R_gt, t_gt = _random_poses(4, 6)
    got = mssd(R_pred, t_pred, R_gt, t_gt, torch.as_tensor(pts), torch.as_tensor(S),
               chunk_size=5000)  # fmt: skip
    ref = _mssd_np(R_pred.numpy(), t_pred.numpy(), R_gt.numpy(), t_gt.numpy(), pts, S)
    np.testing.assert_allclose(got.numpy(), ref, rtol=1e-9, atol=1e-12)


@pytest.mark.parametrize("obj_id", sorted(OBJECTS))
@pytest.mark.parametrize("kind", ["shape", "appearance_repeating"])
def test_a_prediction_off_by_a_declared_symmetry_has_zero_error(obj_id, kind):
    """Rotate the ground truth by each declared symmetry: the symmetry-aware rotation error and
    MSSD are 0 (to round-off), while the plain rotation error is not (for non-trivial ones)."""
    sym = shape_symmetries(obj_id) if kind == "shape" else appearance_symmetries(obj_id)
    S = torch.as_tensor(symmetry_transforms(sym, steps=8))
    pts = torch.as_tensor(sample_cad_points(obj_id, 200))
    R_gt, t_gt = _random_poses(1, obj_id)
    R_gt, t_gt = R_gt.expand(len(S), 3, 3), t_gt.expand(len(S), 3)
    R_pred = R_gt @ S[:, :3, :3]
    t_pred = t_gt + (R_gt @ S[:, :3, 3:]).squeeze(-1)
    err = rotation_error_sym_deg(R_pred, R_gt, S)
    assert err.max() < 1e-4, err
    assert mssd(R_pred, t_pred, R_gt, t_gt, pts, S).max() < 1e-9
    plain = rotation_error_deg(R_pred, R_gt)
    assert (plain[1:] > 1.0).all()  # the identity comes first; every other element is a turn


def test_mssd_recall_by_hand():
    # Diameters 1 m: thresholds 0.05 .. 0.5 m. Errors 0.07 (passes 9 of 10), 0.3 (passes 4:
    # 0.35, 0.4, 0.45, 0.5), inf (none).
    got = mssd_recall([0.07, 0.3, math.inf], [1.0, 1.0, 1.0])
    assert got == pytest.approx(100 * (9 / 3 + 4 / 3 + 0) / 10)
    assert len(MSSD_THRESHOLDS) == 10 and MSSD_THRESHOLDS[0] == 0.05
    assert math.isnan(mssd_recall([], []))


def test_pose_metrics_reports_symmetry_aware_figures_and_families():
    """A box predicted a half turn off: plain rotation error 180, shape-aware 0; appearance-aware
    180 (its print is not symmetric); MSSD large. A can predicted off about its axis: shape-aware
    0. Per-family blocks pool by family."""
    box, can = 1, 2
    infos = {
        0: ObjectInfo(0.2, Symmetries(), shape_symmetries(box), "box"),
        1: ObjectInfo(0.12, Symmetries(), shape_symmetries(can), "can"),
    }
    points = {0: torch.as_tensor(sample_cad_points(box, 300)),
              1: torch.as_tensor(sample_cad_points(can, 300))}  # fmt: skip
    m = PoseMetrics(points, class_names={0: "box", 1: "can"}, object_info=infos)
    R_gt, t_gt = _random_poses(2, 9)
    half_z = torch.diag(torch.tensor([-1.0, -1.0, 1.0], dtype=torch.float64))
    c, s = math.cos(1.0), math.sin(1.0)
    turn_z = torch.tensor([[c, -s, 0], [s, c, 0], [0, 0, 1]], dtype=torch.float64)
    R_pred = torch.stack([R_gt[0] @ half_z, R_gt[1] @ turn_z])
    m.update(R_pred, t_gt, R_gt, t_gt, torch.tensor([0, 1]))
    inst = m.per_instance()
    assert inst["rot_err"][0] == pytest.approx(180.0, abs=1e-4)
    assert inst["rot_err_shape"].max() < 0.6  # the can's revolution is sampled at BOP's steps
    assert inst["rot_err_sym"][0] == pytest.approx(180.0, abs=1e-4)
    assert inst["mssd"][0] > 0.1
    result = m.compute()
    assert set(result["per_family"]) == {"box", "can"}
    assert result["per_family"]["box"]["count"] == 1
    assert result["all"]["rot_err_shape_median"] < 0.6
