"""BOP's MSPD and VSD, their recalls and the average recall: hand-computed cases, the batched
torch functions against NumPy references written from bop_toolkit, the point-splat renderer
against the synthetic objects' mesh ray caster, and PoseMetrics reporting the new figures."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dttd.data.synthetic.objects import OBJECTS, sample_cad_points, shape_symmetries
from dttd.data.synthetic.render import _object_bvh, _pixel_rays
from dttd.geometry import random_rotation
from dttd.metrics import PoseMetrics
from dttd.metrics.functional import MSPD_THRESHOLDS_PX, mspd, mspd_recall
from dttd.metrics.render import point_normals, render_depth, splat_radius, splat_windows
from dttd.metrics.vsd import (
    VSD_DELTA_M,
    VSD_TAUS,
    instance_vsd_recall,
    sphere_projections_overlap,
    vsd,
    vsd_from_depth,
    vsd_recall,
)
from dttd.symmetry import symmetry_transforms

from .bop_reference import mspd_np, vsd_np

F = 500.0
H, W = 96, 128
K_NP = np.array([[F, 0.0, 63.5], [0.0, F, 47.5], [0.0, 0.0, 1.0]])
K = torch.tensor(K_NP)
FULL = [(0, 0, H, W)]
TEN = len(VSD_TAUS)


def _eye(B=1):
    return torch.eye(3, dtype=torch.float64).expand(B, 3, 3).clone()


# --------------------------------------------------------------------------------------------
# MSPD
# --------------------------------------------------------------------------------------------
def test_mspd_of_a_pure_translation_is_the_pixel_shift():
    """A flat object facing the camera at z = 0.5 m moved 4 mm sideways and 2 mm down: every
    point moves by f * (4, 2) / z = (4, 2) px, so the largest projection distance is
    sqrt(16 + 4) px."""
    g = torch.Generator().manual_seed(0)
    pts = torch.cat([(torch.rand(50, 2, generator=g) - 0.5) * 0.1, torch.zeros(50, 1)], 1).double()
    t_gt = torch.tensor([[0.01, -0.02, 0.5]], dtype=torch.float64)
    t_pred = t_gt + torch.tensor([[0.004, 0.002, 0.0]], dtype=torch.float64)
    got = mspd(_eye(), t_pred, _eye(), t_gt, K, pts, torch.eye(4, dtype=torch.float64)[None])
    assert float(got) == pytest.approx(math.sqrt(4.0**2 + 2.0**2), abs=1e-9)


def test_mspd_forgives_a_declared_symmetry():
    obj = next(k for k, o in OBJECTS.items() if o.family == "box")
    pts = torch.as_tensor(sample_cad_points(obj, 300))
    S = torch.as_tensor(symmetry_transforms(shape_symmetries(obj)))
    assert S.shape[0] > 1, "a box has symmetries"
    g = torch.Generator().manual_seed(1)
    R_gt = random_rotation(len(S), generator=g, dtype=torch.float64)
    t_gt = torch.tensor([0.0, 0.0, 0.7], dtype=torch.float64).expand(len(S), 3)
    R_pred = R_gt @ S[:, :3, :3]  # the ground truth seen through each symmetry
    t_pred = t_gt + (R_gt @ S[:, :3, 3:]).squeeze(-1)
    assert mspd(R_pred, t_pred, R_gt, t_gt, K, pts, S).max() < 1e-6
    no_sym = torch.eye(4, dtype=torch.float64)[None]
    assert mspd(R_pred, t_pred, R_gt, t_gt, K, pts, no_sym)[1:].min() > 1.0


def test_mspd_matches_the_numpy_reference():
    g = torch.Generator().manual_seed(2)
    B = 7
    pts = (torch.rand(120, 3, generator=g, dtype=torch.float64) - 0.5) * 0.12
    R_gt = random_rotation(B, generator=g, dtype=torch.float64)
    R_pred = random_rotation(B, generator=g, dtype=torch.float64)
    t_gt = torch.randn(B, 3, generator=g, dtype=torch.float64) * 0.05 + torch.tensor([0, 0, 0.8])
    t_pred = t_gt + torch.randn(B, 3, generator=g, dtype=torch.float64) * 0.02
    S = torch.eye(4, dtype=torch.float64).repeat(3, 1, 1)
    S[1, :3, :3] = torch.diag(torch.tensor([-1.0, -1.0, 1.0]))  # half turn about z
    S[1, :3, 3] = torch.tensor([0.002, 0.0, 0.0])  # with an offset
    S[2, :3, :3] = torch.diag(torch.tensor([1.0, -1.0, -1.0]))
    Ks = torch.tensor(K_NP).repeat(B, 1, 1)
    Ks[:, 0, 0] += torch.arange(B) * 10.0  # one camera per instance
    got = mspd(R_pred, t_pred, R_gt, t_gt, Ks, pts, S, chunk_size=500)  # several chunks
    ref = [mspd_np(R_pred[i].numpy(), t_pred[i].numpy(), R_gt[i].numpy(), t_gt[i].numpy(),
                   Ks[i].numpy(), pts.numpy(), S.numpy()) for i in range(B)]  # fmt: skip
    np.testing.assert_allclose(got.numpy(), ref, rtol=1e-10)
    bad = t_pred.clone()
    bad[3] = math.nan
    assert math.isnan(float(mspd(R_pred, bad, R_gt, t_gt, Ks, pts, S)[3]))


def test_mspd_recall_at_the_bop_thresholds():
    # 7 px on a 640-px image passes 10..50 (9 of 10); on a 1280-px image it counts as 3.5 px
    # (10 of 10); 12 px passes 15..50 (8); a failure none. The mean is the average recall.
    got = mspd_recall([7.0, 7.0, 12.0, math.inf], [640, 1280, 640, 640])
    assert got == pytest.approx(100 * (0.9 + 1.0 + 0.8 + 0.0) / 4)
    assert MSPD_THRESHOLDS_PX == (5.0, 10.0, 15.0, 20.0, 25.0, 30.0, 35.0, 40.0, 45.0, 50.0)
    assert mspd_recall([10.0], [640]) == pytest.approx(80.0)  # strictly below: 10 fails 5, 10
    assert math.isnan(mspd_recall([], []))
    with pytest.raises(ValueError, match="image widths"):
        mspd_recall([1.0, 2.0], [640])


# --------------------------------------------------------------------------------------------
# VSD from depth images, by hand
# --------------------------------------------------------------------------------------------
def _square(left: int, depth: float = 1.0, top: int = 30, size: int = 20) -> np.ndarray:
    """A flat square object at ``depth`` m: rows top..top+size, columns left..left+size."""
    d = np.zeros((H, W))
    d[top : top + size, left : left + size] = depth
    return d


def _vsd(test, est, gt, diameter=0.1):
    """VSD of full-image depth arrays, torch and NumPy reference (they must agree)."""
    as_t = [torch.tensor(x)[None] for x in (test, est, gt)]
    got = vsd_from_depth(*as_t, K[None], FULL, torch.tensor([diameter], dtype=torch.float64))
    ref = vsd_np(test, est, gt, K_NP, VSD_DELTA_M, VSD_TAUS, diameter)
    np.testing.assert_allclose(got[0].numpy(), ref, rtol=0, atol=1e-12)
    return got[0].numpy()


GT = _square(40)
SCENE = np.where(GT > 0, GT, 2.0)  # the object in front of a wall 2 m away


def test_vsd_of_the_ground_truth_is_zero():
    np.testing.assert_array_equal(_vsd(SCENE, GT, GT), np.zeros(TEN))


def test_vsd_of_a_shifted_square_is_its_non_overlapping_share():
    """Shifted 5 px sideways at the same depth: both squares are visible, their overlap has no
    depth difference, so e = 1 - IoU = (20 * 10) / (20 * 25) = 0.4 at every tau."""
    np.testing.assert_allclose(_vsd(SCENE, _square(45), GT), np.full(TEN, 0.4), atol=1e-12)


def test_vsd_with_an_occluder_counts_only_the_visible_surface():
    """An occluder 0.5 m from the camera hides columns 40..50, the left half of the object:
    the visible ground truth is columns 50..60 (200 px)."""
    scene = SCENE.copy()
    scene[:, 40:50] = 0.5
    np.testing.assert_array_equal(_vsd(scene, GT, GT), np.zeros(TEN))  # hidden half ignored
    # Shifted 5 px left (columns 35..55): 35..40 visible (background behind), 40..50 hidden,
    # 50..55 visible and on the ground truth. Union 200 + 100 px, overlap 100 px: e = 2 / 3.
    np.testing.assert_allclose(_vsd(scene, _square(35), GT), np.full(TEN, 2 / 3), atol=1e-12)
    # Wholly behind the occluder and off the visible half: no overlap, e = 1.
    np.testing.assert_array_equal(_vsd(scene, _square(40, size=10), GT)[:1], [1.0])


def test_vsd_of_a_pose_behind_the_ground_truth_depends_on_tau():
    """The same silhouette 32 mm farther: hidden by the observed surface (32 > 15 mm) yet
    counted where it overlaps the visible ground truth; every pixel differs by 32 mm = 0.32 of
    a 0.1 m diameter (a hair more off-axis), so it fails at tau <= 0.30 and passes from 0.35."""
    got = _vsd(SCENE, GT + 0.032 * (GT > 0), GT)
    np.testing.assert_array_equal(got, [1, 1, 1, 1, 1, 1, 0, 0, 0, 0])


def test_vsd_counts_missing_depth_as_visible_and_an_empty_union_as_wrong():
    no_depth = np.zeros((H, W))
    np.testing.assert_allclose(_vsd(no_depth, _square(45), GT), np.full(TEN, 0.4), atol=1e-12)
    nothing = np.zeros((H, W))
    np.testing.assert_array_equal(_vsd(SCENE, nothing, nothing), np.ones(TEN))


def test_vsd_torch_matches_the_reference_on_random_scenes_and_windows():
    rng = np.random.default_rng(0)
    B = 5
    tests, ests, gts, windows = [], [], [], []
    refs = []
    for _ in range(B):
        scene = rng.uniform(0.6, 1.4, (H, W)) * (rng.random((H, W)) > 0.1)  # 10 % no depth
        gt = np.where(rng.random((H, W)) > 0.6, rng.uniform(0.8, 1.1, (H, W)), 0.0)
        est = np.where(rng.random((H, W)) > 0.6, rng.uniform(0.8, 1.1, (H, W)), 0.0)
        # both renders inside a window; the window's depth is what the torch function sees
        top, left = rng.integers(0, 20), rng.integers(0, 30)
        bottom, right = top + rng.integers(30, H - top), left + rng.integers(30, W - left)
        mask = np.zeros((H, W), bool)
        mask[top:bottom, left:right] = True
        gt, est = gt * mask, est * mask
        refs.append(vsd_np(scene, est, gt, K_NP, VSD_DELTA_M, VSD_TAUS, 0.15))
        windows.append((int(top), int(left), int(bottom), int(right)))
        tests.append(scene)
        ests.append(est)
        gts.append(gt)
    h = max(w[2] - w[0] for w in windows)
    w_ = max(w[3] - w[1] for w in windows)

    def crop(images):
        out = torch.zeros(B, h, w_, dtype=torch.float64)
        for b, (t, left, bo, r) in enumerate(windows):
            out[b, : bo - t, : r - left] = torch.tensor(images[b][t:bo, left:r])
        return out

    got = vsd_from_depth(crop(tests), crop(ests), crop(gts), K.repeat(B, 1, 1), windows,
                         torch.full((B,), 0.15, dtype=torch.float64))  # fmt: skip
    np.testing.assert_allclose(got.numpy(), refs, rtol=0, atol=1e-12)


def test_vsd_recall_and_each_instances_share():
    """Errors 0.07 pass theta 0.10..0.50 (9 of 10 at every tau), 0.30 passes 0.35..0.50 (4),
    a failure none: AR_VSD = (0.9 + 0.4 + 0) / 3."""
    e = torch.tensor([[0.07] * TEN, [0.30] * TEN, [math.inf] * TEN])
    assert vsd_recall(e) == pytest.approx(100 * (0.9 + 0.4) / 3)
    torch.testing.assert_close(instance_vsd_recall(e), torch.tensor([0.9, 0.4, 0.0]).double())
    mixed = torch.tensor([[0.02] * 5 + [0.6] * 5])  # passes every theta at 5 taus, none at 5
    assert vsd_recall(mixed) == pytest.approx(50.0)
    assert math.isnan(vsd_recall(torch.zeros(0, TEN)))
    assert math.isnan(float(instance_vsd_recall(torch.full((1, TEN), math.nan))[0]))


# --------------------------------------------------------------------------------------------
# The renderer and the VSD of rendered poses
# --------------------------------------------------------------------------------------------
def _mesh_depth(obj_id: int, R: np.ndarray, t: np.ndarray, K_: np.ndarray, size) -> np.ndarray:
    """Depth of the object's mesh through every pixel centre (the generator's ray caster)."""
    w, h = size
    dirs = _pixel_rays(tuple(K_.ravel()), (w, h))
    origins = np.broadcast_to(-t @ R, (len(dirs), 3)).astype(np.float32)
    hits = _object_bvh(obj_id).run(origins, (dirs @ R).astype(np.float32), output=1)
    return np.where(hits["primID"] >= 0, hits["tfar"], 0.0).reshape(h, w)


def test_a_plane_renders_at_its_depth():
    """A dense square of points at z = 0.8 m facing the camera: surfels in its plane give its
    depth exactly, and the silhouette exceeds the square by at most the splat radius."""
    grid = torch.stack(torch.meshgrid(torch.linspace(-0.04, 0.04, 41),
                                      torch.linspace(-0.04, 0.04, 41), indexing="ij"), -1)  # fmt: skip
    pts = torch.cat([grid.reshape(-1, 2), torch.zeros(41 * 41, 1)], 1).double()
    normals = torch.tensor(point_normals(pts))
    radius = splat_radius(pts)
    t = torch.tensor([[0.0, 0.0, 0.8]], dtype=torch.float64)
    depth = render_depth(pts, _eye(), t, K[None], radius, FULL, normals=normals)[0]
    drawn = depth > 0
    np.testing.assert_allclose(depth[drawn].numpy(), 0.8, rtol=1e-12)
    half = F * 0.04 / 0.8  # 25 px
    inner = (slice(round(47.5 - half + 2), round(47.5 + half - 2)),
             slice(round(63.5 - half + 2), round(63.5 + half - 2)))  # fmt: skip
    assert bool(drawn[inner].all())
    rows, cols = drawn.nonzero(as_tuple=True)
    reach = half + F * radius / 0.8 + 1
    assert float((cols.double() - 63.5).abs().max()) <= reach
    assert float((rows.double() - 47.5).abs().max()) <= reach


@pytest.mark.parametrize("family", ["box", "can", "marker"])
def test_splat_renders_match_the_mesh_ray_caster(family):
    """The synthetic objects' 2,600 surface samples rendered as surfels against their meshes:
    silhouettes agree to IoU > 0.9 and depths to a median of 0.5 mm."""
    obj = next(k for k, o in OBJECTS.items() if o.family == family)
    pts = torch.as_tensor(sample_cad_points(obj, 2600))
    normals = torch.as_tensor(point_normals(pts))
    radius = splat_radius(pts)
    size = (320, 240)
    K_ = np.array([[265.0, 0.0, 159.5], [0.0, 265.0, 119.5], [0.0, 0.0, 1.0]])
    g = torch.Generator().manual_seed(obj)
    for R in random_rotation(3, generator=g, dtype=torch.float64):
        t = np.array([0.02, -0.01, 0.6])
        mesh = _mesh_depth(obj, R.numpy(), t, K_, size)
        splat = render_depth(pts, R[None], torch.tensor(t)[None], torch.tensor(K_)[None],
                             radius, [(0, 0, 240, 320)], normals=normals)[0].numpy()  # fmt: skip
        a, b = mesh > 0, splat > 0
        assert (a & b).sum() / (a | b).sum() > 0.9
        assert np.median(np.abs(mesh[a & b] - splat[a & b])) < 5e-4


def _scene_of(obj: int, R, t, K_, size=(320, 240)):
    """The object's points and normals, and an observed depth: its mesh in front of a wall."""
    mesh = _mesh_depth(obj, R.numpy(), t.numpy(), K_.numpy(), size)
    return torch.as_tensor(np.where(mesh > 0, mesh, 1.5))


def test_vsd_of_rendered_poses():
    obj = next(k for k, o in OBJECTS.items() if o.family == "can")
    pts = torch.as_tensor(sample_cad_points(obj, 2600))
    normals = torch.as_tensor(point_normals(pts))
    radius, diameter = splat_radius(pts), 0.15
    K_ = torch.tensor([[265.0, 0.0, 159.5], [0.0, 265.0, 119.5], [0.0, 0.0, 1.0]]).double()
    g = torch.Generator().manual_seed(3)
    R_gt = random_rotation(1, generator=g, dtype=torch.float64).expand(5, 3, 3).clone()
    t_gt = torch.tensor([[0.02, -0.01, 0.6]], dtype=torch.float64).expand(5, 3).clone()
    R_est, t_est = R_gt.clone(), t_gt.clone()
    t_est[1, 0] += 0.01  # 1 cm sideways
    t_est[2, 2] = -0.6  # behind the camera
    t_est[3, 0] += 0.5  # far off to the side: the spheres' projections do not overlap
    t_est[4] = math.nan  # a failed prediction
    depth = _scene_of(obj, R_gt[0], t_gt[0], K_)
    (errors,) = vsd([(R_est, t_est)], R_gt, t_gt, K_.expand(5, 3, 3), [depth] * 5, pts,
                    diameter, radius, normals=normals)  # fmt: skip
    assert errors.shape == (5, TEN)
    assert float(errors[0].max()) < 0.05  # the ground truth against the mesh's observation
    assert 0.1 < float(errors[1].min()) and float(errors[1].max()) < 1.0
    torch.testing.assert_close(errors[2:], torch.ones(3, TEN, dtype=torch.float64))
    # the splat ground truth as the observation: the ground truth scores exactly 0
    splat = render_depth(pts, R_gt[:1], t_gt[:1], K_[None], radius, [(0, 0, 240, 320)],
                         normals=normals)[0]  # fmt: skip
    observed = torch.where(splat > 0, splat, torch.full_like(splat, 1.5))
    (exact,) = vsd([(R_gt[:1], t_gt[:1])], R_gt[:1], t_gt[:1], K_[None], [observed], pts,
                   diameter, radius, normals=normals)  # fmt: skip
    assert float(exact.abs().max()) == 0.0
    assert not bool(sphere_projections_overlap(t_est[3:4], t_gt[3:4], torch.tensor([0.075])))


def test_splat_windows_clip_to_the_image_and_skip_points_behind():
    pts = torch.tensor([[0.0, 0.0, 0.0], [0.01, 0.0, 0.0]], dtype=torch.float64)
    inside = splat_windows(pts, _eye(), torch.tensor([[0.0, 0.0, 1.0]]).double(), K[None],
                           0.002, (H, W))[0]  # fmt: skip
    assert inside[0] < 47 < inside[2] and inside[1] < 63 < inside[3]
    behind = splat_windows(pts, _eye(), torch.tensor([[0.0, 0.0, -1.0]]).double(), K[None],
                           0.002, (H, W))[0]  # fmt: skip
    assert behind == (0, 0, 0, 0)


# --------------------------------------------------------------------------------------------
# PoseMetrics
# --------------------------------------------------------------------------------------------
def _metric_inputs(n=12, seed=0):
    g = torch.Generator().manual_seed(seed)
    pts = {0: (torch.rand(80, 3, generator=g, dtype=torch.float64) - 0.5) * 0.1}
    R_gt = random_rotation(n, generator=g, dtype=torch.float64)
    t_gt = torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.05 + torch.tensor([0, 0, 0.7])
    t_pred = t_gt + torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.004
    batch = dict(R_pred=R_gt.clone(), t_pred=t_pred, R_gt=R_gt, t_gt=t_gt,
                 obj_id=torch.zeros(n, dtype=torch.long))  # fmt: skip
    camera = dict(K=K.expand(n, 3, 3), image_width=torch.full((n,), 640.0),
                  vsd=torch.rand(n, TEN, generator=g, dtype=torch.float64) * 0.5)  # fmt: skip
    return pts, batch, camera


def test_pose_metrics_reports_mspd_vsd_and_their_mean_with_mssd():
    pts, batch, camera = _metric_inputs()
    m = PoseMetrics(pts)
    m.update(**batch, **camera)
    block = m.compute()["all"]
    inst = m.per_instance()
    S = torch.eye(4, dtype=torch.float64)[None]
    expected_mspd = mspd(batch["R_pred"], batch["t_pred"], batch["R_gt"], batch["t_gt"], K,
                         pts[0], S)  # fmt: skip
    torch.testing.assert_close(inst["mspd"], expected_mspd)
    assert block["mspd_ar"] == pytest.approx(mspd_recall(expected_mspd, camera["image_width"]))
    assert block["vsd_ar"] == pytest.approx(vsd_recall(camera["vsd"]))
    assert block["bop_ar"] == pytest.approx(
        (block["vsd_ar"] + block["mssd_ar"] + block["mspd_ar"]) / 3
    )
    assert 0 < block["mspd_ar"] < 100 and 0 < block["vsd_ar"] < 100
    assert float(inst["vsd_recall"].mean()) * 100 == pytest.approx(block["vsd_ar"])


def test_pose_metrics_without_cameras_reports_no_mspd_vsd_nor_ar():
    pts, batch, camera = _metric_inputs()
    with_cam, plain, light = PoseMetrics(pts), PoseMetrics(pts), PoseMetrics(pts, with_mssd=False)
    with_cam.update(**batch, K=camera["K"], image_width=camera["image_width"])  # no VSD
    plain.update(**batch)
    light.update(**batch, **camera)  # with_mssd=False ignores the cameras
    a, b, c = (m.compute()["all"] for m in (with_cam, plain, light))
    assert "mspd_ar" in a and "vsd_ar" not in a and "bop_ar" not in a
    assert not {"mspd_ar", "vsd_ar", "bop_ar"} & set(b)
    assert not {"mssd_ar", "mspd_ar", "vsd_ar", "bop_ar"} & set(c)
    # one update without a camera: MSPD is not reported for the pooled set
    with_cam.update(**batch)
    assert "mspd_ar" not in with_cam.compute()["all"]


def test_pose_metrics_counts_lost_and_failed_instances_as_wrong():
    pts, batch, camera = _metric_inputs(n=4)
    batch["t_pred"] = batch["t_gt"].clone()  # perfect poses ...
    camera["vsd"] = torch.zeros(4, TEN, dtype=torch.float64)
    valid = torch.tensor([True, True, False, True])
    batch["t_pred"][3] = math.nan  # ... but one lost detection and one failed prediction
    m = PoseMetrics(pts)
    m.update(**batch, **camera, valid=valid)
    block, inst = m.compute()["all"], m.per_instance()
    for key in ("mssd_ar", "mspd_ar", "vsd_ar", "bop_ar"):
        assert block[key] == pytest.approx(50.0), key
    assert torch.isinf(inst["mspd"][2:]).all() and torch.isinf(inst["vsd"][2:]).all()
    with pytest.raises(ValueError, match="image_width"):
        m.update(**batch, K=camera["K"])
    with pytest.raises(ValueError, match="vsd must be"):
        m.update(**batch, vsd=torch.zeros(4, 3))
