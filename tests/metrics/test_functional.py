"""dttd.metrics.functional against brute-force NumPy and hand-computed cases."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from dttd.geometry import random_rotation
from dttd.metrics.functional import (
    accuracy_curve,
    add,
    add_or_adds,
    adds,
    auc,
    median,
    rate,
    rotation_error_deg,
    translation_error,
)

BACKENDS = ("kdtree", "torch")


# ----------------------------------------------------------------------------- references
def posed_np(R, t, points):
    """(B, M, 3) = R p + t for shared (M, 3) or per-instance (B, M, 3) points, float64."""
    P = np.broadcast_to(points, (len(R), *points.shape[-2:]))
    return np.einsum("bij,bmj->bmi", R, P) + t[:, None, :]


def add_bruteforce(R_pred, t_pred, R_gt, t_gt, points):
    diff = posed_np(R_pred, t_pred, points) - posed_np(R_gt, t_gt, points)
    return np.linalg.norm(diff, axis=-1).mean(-1)


def adds_bruteforce(R_pred, t_pred, R_gt, t_gt, points):
    """Full (M x M) distance matrix per instance, min over predicted points, mean over gt."""
    gt, pred = posed_np(R_gt, t_gt, points), posed_np(R_pred, t_pred, points)
    d = np.linalg.norm(gt[:, :, None, :] - pred[:, None, :, :], axis=-1)
    return d.min(axis=2).mean(axis=1)


def voc_auc_loop(distances, max_threshold=0.1):
    """Plain-loop port of the YCB-Video toolbox's VOCap as docs/REFERENCE.md section 3 describes it."""
    d = np.array(distances, dtype=np.float64).reshape(-1)
    n = d.size
    d = np.where(np.isfinite(d) & (d <= max_threshold), d, np.inf)
    d = np.sort(d)
    accuracy = np.arange(1, n + 1) / n
    keep = np.isfinite(d)
    rec, prec = d[keep], accuracy[keep]
    if rec.size == 0:
        return 0.0
    mrec = [0.0, *rec.tolist(), max_threshold]
    mpre = [0.0, *prec.tolist(), prec[-1]]
    for i in range(1, len(mpre)):
        mpre[i] = max(mpre[i], mpre[i - 1])
    area = 0.0
    for i in range(1, len(mrec)):
        if mrec[i] != mrec[i - 1]:
            area += (mrec[i] - mrec[i - 1]) * mpre[i]
    return area / max_threshold * 100.0


def random_case(B, M, dtype, seed=0, per_instance_points=False, noise=0.02):
    """Random poses (predictions near the ground truth) and model points, as torch tensors."""
    g = torch.Generator().manual_seed(seed)
    shape = (B, M, 3) if per_instance_points else (M, 3)
    points = (torch.rand(shape, generator=g, dtype=torch.float64) - 0.5) * 0.15
    R_gt = random_rotation(B, g, torch.float64)
    t_gt = torch.randn(B, 3, generator=g, dtype=torch.float64) * 0.2 + torch.tensor([0, 0, 0.8])
    R_noise = random_rotation(B, g, torch.float64)
    # Pull the random rotations towards the identity: rotation errors of a few degrees.
    R_pred = (
        torch.linalg.matrix_exp(0.1 * (R_noise - R_noise.transpose(1, 2)) / 2) @ R_gt
    )  # exp of a small skew-symmetric matrix is a small rotation
    t_pred = t_gt + noise * torch.randn(B, 3, generator=g, dtype=torch.float64)
    return [x.to(dtype) for x in (R_pred, t_pred, R_gt, t_gt, points)]


def as_np(xs):
    return [x.double().numpy() for x in xs]


# ----------------------------------------------------------------------------- ADD / ADD-S
@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-12), (torch.float32, 2e-6)])
@pytest.mark.parametrize("per_instance_points", [False, True])
def test_add_matches_bruteforce(dtype, tol, per_instance_points):
    case = random_case(7, 123, dtype, per_instance_points=per_instance_points)
    out = add(*case)
    assert out.shape == (7,) and out.dtype == dtype
    np.testing.assert_allclose(out.double().numpy(), add_bruteforce(*as_np(case)), atol=tol)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-12), (torch.float32, 2e-6)])
@pytest.mark.parametrize("per_instance_points", [False, True])
def test_adds_matches_bruteforce(backend, dtype, tol, per_instance_points):
    case = random_case(6, 150, dtype, seed=1, per_instance_points=per_instance_points)
    out = adds(*case, backend=backend)
    assert out.shape == (6,) and out.dtype == dtype
    expected = adds_bruteforce(*as_np(case))
    np.testing.assert_allclose(out.double().numpy(), expected, atol=tol)
    # ADD-S never exceeds ADD (the corresponding point is one candidate).
    assert bool((out <= add(*case) + tol).all())


def test_adds_equals_per_pose_kdtree_reference():
    """Exactness of the shared object-frame tree against the bop_toolkit-style per-pose tree."""
    R_pred, t_pred, R_gt, t_gt, points = as_np(random_case(20, 400, torch.float64, seed=2))
    reference = [
        cKDTree(posed_np(R_pred[i : i + 1], t_pred[i : i + 1], points)[0])
        .query(posed_np(R_gt[i : i + 1], t_gt[i : i + 1], points)[0])[0]
        .mean()
        for i in range(20)
    ]
    ours = adds(*(torch.from_numpy(x) for x in (R_pred, t_pred, R_gt, t_gt, points)))
    np.testing.assert_allclose(ours.numpy(), reference, rtol=0, atol=1e-15)


def test_backends_agree():
    case = random_case(10, 300, torch.float64, seed=3, noise=0.05)
    kd, brute = adds(*case, backend="kdtree"), adds(*case, backend="torch")
    np.testing.assert_allclose(kd.numpy(), brute.numpy(), rtol=0, atol=1e-15)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("chunk_size", [1, 37, 5000])
def test_chunking_gives_identical_values(backend, chunk_size):
    case = random_case(9, 101, torch.float64, seed=4)
    whole = adds(*case, backend=backend, chunk_size=2**40)
    chunked = adds(*case, backend=backend, chunk_size=chunk_size)
    assert torch.equal(whole, chunked)
    assert torch.equal(add(*case, chunk_size=2**40), add(*case, chunk_size=chunk_size))


@pytest.mark.parametrize("backend", BACKENDS)
def test_order_of_instances_does_not_matter(backend):
    case = random_case(12, 80, torch.float64, seed=5)
    perm = torch.randperm(12, generator=torch.Generator().manual_seed(0))
    permuted = [x[perm] for x in case[:4]] + [case[4]]
    assert torch.equal(adds(*case, backend=backend)[perm], adds(*permuted, backend=backend))
    assert torch.equal(add(*case)[perm], add(*permuted))


def cylinder_points(n_theta=36, n_z=8, radius=0.03, height=0.1):
    """(n_theta * n_z, 3) points on a cylinder about z, evenly spaced in angle."""
    theta = torch.arange(n_theta, dtype=torch.float64) * (2 * math.pi / n_theta)
    z = torch.linspace(-height / 2, height / 2, n_z, dtype=torch.float64)
    th, zz = torch.meshgrid(theta, z, indexing="ij")
    return torch.stack([radius * th.cos(), radius * th.sin(), zz], dim=-1).reshape(-1, 3)


def rot_z(angle):
    c, s = math.cos(angle), math.sin(angle)
    return torch.tensor([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)


@pytest.mark.parametrize("backend", BACKENDS)
def test_symmetric_cylinder_spun_about_its_axis(backend):
    points = cylinder_points()
    B = 4
    R_gt = random_rotation(B, torch.Generator().manual_seed(6), torch.float64)
    t_gt = torch.tensor([[0.0, 0.0, 0.7]] * B, dtype=torch.float64)
    # Spin by multiples of the angular step: the point set maps onto itself.
    spins = torch.stack([rot_z(k * 2 * math.pi / 36) for k in (3, 7, 11, 18)])
    R_pred = R_gt @ spins
    d_adds = adds(R_pred, t_gt, R_gt, t_gt, points, backend=backend)
    d_add = add(R_pred, t_gt, R_gt, t_gt, points)
    assert float(d_adds.abs().max()) < 1e-12
    assert bool((d_add > 0.01).all())  # chord of >= 30 degrees on a 3 cm radius
    symmetric = torch.tensor([True, False, True, False])
    mixed = add_or_adds(R_pred, t_gt, R_gt, t_gt, points, symmetric, backend=backend)
    assert torch.equal(mixed[symmetric], d_adds[symmetric])
    assert torch.equal(mixed[~symmetric], d_add[~symmetric])


@pytest.mark.parametrize("backend", BACKENDS)
def test_non_finite_pose_gives_nan(backend):
    R_pred, t_pred, R_gt, t_gt, points = random_case(4, 50, torch.float64, seed=7)
    R_pred[1, 0, 0] = float("nan")
    t_pred[2, 1] = float("inf")
    expected_ok = adds(R_pred[[0, 3]], t_pred[[0, 3]], R_gt[[0, 3]], t_gt[[0, 3]], points)
    out = adds(R_pred, t_pred, R_gt, t_gt, points, backend=backend)
    assert out[1].isnan() and out[2].isnan()
    assert torch.equal(out[[0, 3]], expected_ok)
    assert add(R_pred, t_pred, R_gt, t_gt, points)[1:3].isnan().all()


def test_large_model_matches_reference_with_bounded_chunks():
    """M = 50,000: chunked (a few instances at a time), still exact."""
    R_pred, t_pred, R_gt, t_gt, points = random_case(3, 50_000, torch.float64, seed=8)
    out = adds(R_pred, t_pred, R_gt, t_gt, points, chunk_size=60_000)
    Rp, tp, Rg, tg, P = as_np([R_pred, t_pred, R_gt, t_gt, points])
    for i in range(3):
        pred = P @ Rp[i].T + tp[i]
        ref = cKDTree(pred).query(P @ Rg[i].T + tg[i])[0].mean()
        assert abs(float(out[i]) - ref) < 1e-15


def test_torch_backend_splits_one_instance_into_row_blocks():
    case = random_case(2, 64, torch.float64, seed=9)
    # chunk_size below M^2 forces the per-instance row split (and a ragged last block).
    assert torch.equal(
        adds(*case, backend="torch", chunk_size=64 * 10), adds(*case, backend="torch")
    )


def test_input_validation():
    R_pred, t_pred, R_gt, t_gt, points = random_case(3, 10, torch.float64)
    with pytest.raises(ValueError, match="t_gt"):
        add(R_pred, t_pred, R_gt, t_gt[:2], points)
    with pytest.raises(ValueError, match="points"):
        adds(R_pred, t_pred, R_gt, t_gt, points[None].expand(2, -1, -1))
    with pytest.raises(ValueError, match="backend"):
        adds(R_pred, t_pred, R_gt, t_gt, points, backend="faiss")
    with pytest.raises(ValueError, match="symmetric"):
        add_or_adds(R_pred, t_pred, R_gt, t_gt, points, torch.tensor([True]))


def test_empty_batch():
    R_pred, t_pred, R_gt, t_gt, points = random_case(0, 10, torch.float64)
    assert adds(R_pred, t_pred, R_gt, t_gt, points).shape == (0,)
    assert add(R_pred, t_pred, R_gt, t_gt, points).shape == (0,)


# ----------------------------------------------------------------------------- AUC
@pytest.mark.parametrize(
    "distances, expected",
    [
        ([0.05], 100.0),  # right-end rectangles: one success reads 100 whatever its distance
        ([0.02, 0.06], 90.0),  # 0.02 * 0.5 + 0.04 * 1 + 0.04 * 1
        ([0.02, math.inf, math.nan, 0.2], 25.0),  # failures stay in n = 4
        ([math.inf, 0.5, math.nan], 0.0),  # all failures
        ([0.1], 100.0),  # exactly at the threshold: kept
        ([0.1 + 1e-12], 0.0),  # just above: failure
        ([0.05, 0.1], 75.0),  # 0.05 * 0.5 + 0.05 * 1
        ([0.02, 0.02, 0.06, 0.08], 75.0),  # tie enters with the first's accuracy (VOCap)
        ([0.0, 0.05], 100.0),  # the zero-width interval at 0 is dropped
    ],
)
def test_auc_hand_computed(distances, expected):
    assert auc(torch.tensor(distances, dtype=torch.float64)) == pytest.approx(expected, abs=1e-10)
    assert voc_auc_loop(distances) == pytest.approx(expected, abs=1e-10)


def test_auc_empty_is_nan():
    assert math.isnan(auc(torch.zeros(0)))
    assert math.isnan(auc([]))


def test_auc_max_threshold():
    assert auc(torch.tensor([0.01]), max_threshold=0.02) == pytest.approx(100.0)
    # n = 2, kept [0.01]: 0.01 * 0.5 + 0.01 * 0.5, over 0.02
    assert auc(torch.tensor([0.01, 0.03]), max_threshold=0.02) == pytest.approx(50.0)
    with pytest.raises(ValueError):
        auc(torch.tensor([0.01]), max_threshold=0.0)


def test_auc_matches_toolbox_loop_and_closed_form(rng):
    for trial in range(20):
        n = int(rng.integers(1, 300))
        d = rng.exponential(0.04, size=n)
        d[rng.random(n) < 0.05] = np.nan
        d[rng.random(n) < 0.05] = np.inf
        if trial % 2:  # ties, exact zeros and values exactly at the threshold
            d = np.round(d, 2)
        ours = auc(torch.from_numpy(d))
        assert ours == pytest.approx(voc_auc_loop(d), abs=1e-9)
        if trial % 2 == 0:
            # Distinct distances: instance j (sorted) contributes 1/n from d_{j-1} (d_0 = 0) up to
            # the threshold: AUC = 100 / (n * 0.1) * sum_j (0.1 - d_{j-1}).
            kept = np.sort(d[np.isfinite(d) & (d <= 0.1)])
            left = np.concatenate([[0.0], kept[:-1]])
            closed = 100.0 / (n * 0.1) * np.sum(0.1 - left) if kept.size else 0.0
            assert ours == pytest.approx(closed, abs=1e-9)


def test_auc_is_order_invariant_and_float32_safe(rng):
    d = rng.uniform(0, 0.15, size=500)
    shuffled = rng.permutation(d)
    assert auc(torch.from_numpy(d)) == auc(torch.from_numpy(shuffled))
    assert auc(torch.from_numpy(d).float()) == pytest.approx(auc(torch.from_numpy(d)), abs=1e-4)


# ----------------------------------------------------------------------------- rates, curve
def test_rate_strict_and_inclusive():
    d = torch.tensor([0.01, 0.005, 0.02, math.nan, math.inf], dtype=torch.float64)
    assert rate(d, 0.01, strict=True) == pytest.approx(20.0)
    assert rate(d, 0.01, strict=False) == pytest.approx(40.0)
    assert rate(d, 0.02, strict=True) == pytest.approx(40.0)
    assert rate(d, 0.02, strict=False) == pytest.approx(60.0)
    assert math.isnan(rate(torch.zeros(0), 0.02))


def test_accuracy_curve():
    d = torch.tensor([0.0, 0.03, 0.05, math.nan], dtype=torch.float64)
    x, y = accuracy_curve(d, max_threshold=0.1, num=11)
    assert x.shape == y.shape == (11,)
    assert x[0] == 0 and x[-1] == pytest.approx(0.1)
    # d <= threshold: 1 at 0, 2 from 0.03, 3 from 0.05; never 100 (one failure)
    expected = [25, 25, 25, 50, 50, 75, 75, 75, 75, 75, 75]
    np.testing.assert_allclose(y.numpy(), expected)
    assert bool((y.diff() >= 0).all())
    _, empty = accuracy_curve(torch.zeros(0), num=5)
    assert empty.isnan().all()


# ---------------------------------------------------------------- rotation / translation errors
def rotation_error_np(R_pred, R_gt):
    """bop_toolkit-style reference, one pose at a time: the angle of R_pred^T R_gt, degrees."""
    out = []
    for Rp, Rg in zip(R_pred, R_gt, strict=True):
        cos = (np.trace(Rp.T @ Rg) - 1.0) / 2.0
        out.append(math.degrees(math.acos(min(1.0, max(-1.0, cos)))))
    return np.array(out)


def rot_axis_angle(axis, angle_deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    a = math.radians(angle_deg)
    return np.eye(3) + math.sin(a) * K + (1 - math.cos(a)) * K @ K


# Near 0 degrees arccos turns round-off e into sqrt(2 e) radians: ~1e-6 degrees in float64.
@pytest.mark.parametrize("dtype, tol", [(torch.float64, 1e-5), (torch.float32, 5e-2)])
def test_rotation_error_matches_numpy(dtype, tol):
    g = torch.Generator().manual_seed(11)
    R_gt = random_rotation(64, g, torch.float64)
    R_pred = random_rotation(64, g, torch.float64)
    R_pred[:8] = R_gt[:8]  # exact: round-off must not give NaN
    got = rotation_error_deg(R_pred.to(dtype), R_gt.to(dtype))
    assert got.dtype == dtype and got.shape == (64,)
    ref = rotation_error_np(R_pred.numpy(), R_gt.numpy())
    np.testing.assert_allclose(got.double().numpy(), ref, rtol=0, atol=tol)
    assert torch.isfinite(got).all()


@pytest.mark.parametrize("angle", [0.0, 1.0, 30.0, 90.0, 179.0, 180.0])
def test_rotation_error_of_known_angles(angle):
    R_gt = random_rotation(1, torch.Generator().manual_seed(12), torch.float64)[0].numpy()
    delta = rot_axis_angle([0.3, -1.0, 0.5], angle)
    got = rotation_error_deg(torch.from_numpy((R_gt @ delta)[None]), torch.from_numpy(R_gt[None]))
    assert float(got) == pytest.approx(angle, abs=1e-5)  # arccos at +-1: sqrt round-off


def test_median_of_uniform_random_rotation_errors_is_the_chance_level():
    """The chance level quoted in the docstring: the angle of a uniform random rotation has the
    CDF (a - sin a) / pi, whose median solves a - sin a = pi / 2: 132.35 degrees."""
    g = torch.Generator().manual_seed(13)
    err = rotation_error_deg(
        random_rotation(20000, g, torch.float64), random_rotation(20000, g, torch.float64)
    )
    assert median(err) == pytest.approx(132.35, abs=1.0)


def test_translation_error_and_median():
    t_pred = torch.tensor([[0.0, 0.0, 1.0], [0.03, 0.04, 1.0], [math.nan, 0.0, 0.0]])
    t_gt = torch.tensor([[0.0, 0.0, 1.0], [0.0, 0.0, 1.0], [0.0, 0.0, 0.0]])
    err = translation_error(t_pred, t_gt)
    assert err[:2].tolist() == pytest.approx([0.0, 0.05])
    assert math.isnan(err[2])
    assert median(err) == pytest.approx(0.05)  # NaN counts as a failure, above every value
    assert median(torch.tensor([1.0, 3.0])) == 2.0
    assert median(torch.tensor([1.0, math.inf])) == math.inf
    assert math.isnan(median(torch.zeros(0)))
    np.testing.assert_allclose(
        median(torch.tensor([5.0, 1.0, 4.0, 2.0])), np.median([5.0, 1.0, 4.0, 2.0])
    )
    with pytest.raises(ValueError, match="t_pred and t_gt"):
        translation_error(torch.zeros(2, 3), torch.zeros(3, 3))
    with pytest.raises(ValueError, match="R_pred and R_gt"):
        rotation_error_deg(torch.zeros(2, 3, 3), torch.zeros(2, 3))
