"""Rotation must come from the input: one object, many poses.

The older overfit test (``test_overfit.py``) has one instance per class, so per-class output
weights can memorise each pose without looking at the input. Here every instance is the same
object, rendered by the synthetic renderer at a different yaw and tilt and turned into samples by
the training pipeline itself (crop rule, point sampling, ``choose``): a network that ignores its
input can only predict one rotation for all of them and stays near chance.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from dttd.data.synthetic.objects import build_object_mesh, sample_cad_points, shape_symmetries
from dttd.data.synthetic.render import Background, Scene, camera_intrinsics, render_scene
from dttd.data.transforms import CropData, build_sample, crop_box, mask_bbox
from dttd.geometry import pose_matrix_np
from dttd.metrics.functional import rotation_error_deg, rotation_error_sym_deg
from dttd.models import DTTDNet, PoseLoss
from dttd.symmetry import axis_angle_matrix, symmetry_transforms

OBJ = 1  # mac_cheese: a box, its print differs on every side ("distinct")
W, H = 160, 120
N_POINTS, CROP = 96, 48


def _pose(yaw: float, tilt: float) -> np.ndarray:
    """Object -> camera: the box stands on its base, turned by ``yaw`` about its own z, seen from
    above at ``tilt`` (radians) elevation, 0.55 m away."""
    R_obj = axis_angle_matrix([0, 0, 1], yaw)
    # camera looks along +z; the object's up (z) axis points up in the image (-y), tilted.
    R_view = axis_angle_matrix([1, 0, 0], math.pi / 2 + tilt)
    return pose_matrix_np(R_view @ R_obj, np.array([0.0, 0.0, 0.55]))


def _samples(poses: list[np.ndarray], seed: int) -> dict:
    K = camera_intrinsics(W, H, 1.4)
    wall = Background(
        np.array([0.0, 0.0, 1.2]),
        np.array([1.0, 0, 0]),
        np.array([0, 1.0, 0]),
        (2.0, 2.0),
        np.array([[90.0, 100, 110], [120, 120, 130]]),
        "plain",
        0.3,
    )
    pts_model = sample_cad_points(OBJ, 400).astype(np.float32)
    out = []
    for i, T in enumerate(poses):
        rng = np.random.default_rng([seed, i])
        scene = Scene({OBJ: T}, [wall], np.array([0.3, -0.6, -0.74]), np.ones(3), 0.45)
        r = render_scene(scene, K, (W, H), rng, image_noise_std=2.0, blur_probability=0.0,
                         texture_style="distinct")  # fmt: skip
        mask = r.label == OBJ
        r0, r1, c0, c1 = crop_box(mask_bbox(mask), H, W)
        crop = CropData(r.rgb[r0:r1, c0:c1], r.depth[r0:r1, c0:c1], mask[r0:r1, c0:c1],
                        (r0, r1, c0, c1))  # fmt: skip
        out.append(build_sample(crop, K=K, R=T[:3, :3], t=T[:3, 3], obj_id=0,
                                model_points=pts_model, frame=f"pose{i}", num_points=N_POINTS,
                                crop_size=CROP, rng=rng))  # fmt: skip
    return {k: torch.stack([s[k] for s in out]) for k in ("rgb", "points", "choose",
            "model_points", "target", "R", "t", "obj_id")}  # fmt: skip


@pytest.fixture(scope="module")
def poses():
    # 24 training poses: yaw every 15 degrees, tilt alternating 30 / 45 degrees; held out: 8
    # yaws halfway between training ones.
    train = [_pose(math.radians(15 * k), math.radians(30 if k % 2 else 45)) for k in range(24)]
    held = [_pose(math.radians(15 * k + 22.5), math.radians(38)) for k in range(0, 24, 3)]
    return _samples(train, 0), _samples(held, 1)


NET = dict(
    rgb_base_width=8, psp_channels=32, up_channels=(16, 16, 16), d_rgb=32, point_widths=(16, 32),
    point_global_width=64, point_code_dim=32, decoder=False, modality_d_model=32,
    modality_heads=2, modality_ffn=64, pointwise_d_model=64, pointwise_heads=4, pointwise_ffn=64,
    head_widths=(64, 32, 32), dropout=0.0, attention_dropout=0.0, rgb_dropout=(0.0, 0.0, 0.0),
)  # fmt: skip


def _fit(batch, steps: int, seed: int = 0, **extra) -> DTTDNet:
    torch.manual_seed(seed)
    net = DTTDNet(1, num_points=N_POINTS, modality_layers=1, pointwise_layers=1, **NET, **extra)
    loss_fn = PoseLoss(cdl_reference="none")
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    for _ in range(steps):
        opt.zero_grad()
        out = net(batch["rgb"], batch["points"], batch["choose"], batch["obj_id"])
        loss_fn(out, batch)["loss"].backward()
        opt.step()
    return net.eval()


def _errors(net: DTTDNet, batch) -> torch.Tensor:
    with torch.no_grad():
        out = net(batch["rgb"], batch["points"], batch["choose"], batch["obj_id"])
    R, _, _ = net.select_pose(out)
    return rotation_error_deg(R.double(), batch["R"].double())


@pytest.fixture
def two_threads():
    before = torch.get_num_threads()
    torch.set_num_threads(min(2, before))
    yield
    torch.set_num_threads(before)


# About a minute on 2 free cores; the limit is for a loaded machine, not the expected time.
@pytest.mark.slow
@pytest.mark.timeout(1500)
def test_rotation_is_learnt_from_the_input(poses, two_threads):
    train, held = poses
    net = _fit(train, steps=400, center_points=True, rotation_repr="6d")
    err_train, err_held = _errors(net, train), _errors(net, held)
    assert float(err_train.median()) < 5.0, err_train
    # Chance for these poses (uniform yaw, same up axis) is a 90 degree median; a network that
    # predicts one rotation for all of them cannot get both numbers.
    assert float(err_held.median()) < 45.0, err_held
    # The box's shape-symmetric copy (a half turn) is no excuse: the print tells them apart.
    shape = torch.as_tensor(symmetry_transforms(shape_symmetries(OBJ)))
    assert (
        float(rotation_error_sym_deg(_pose_R(net, held), held["R"].double(), shape).median()) < 45
    )


def _pose_R(net, batch):
    with torch.no_grad():
        out = net(batch["rgb"], batch["points"], batch["choose"], batch["obj_id"])
    return net.select_pose(out)[0].double()


def test_no_single_rotation_fits_the_poses(poses):
    """The control that makes the test above meaningful: a network that ignores its input
    predicts one rotation for every pose, and no single rotation (each training pose's own
    tried, the best case for such a network) gets the median error below chance."""
    train, _ = poses
    R = train["R"].double()
    for R0 in R:
        err = rotation_error_deg(R0.expand_as(R), R)
        assert float(err.median()) > 45.0, err


def test_box_mesh_is_what_the_test_renders():
    assert build_object_mesh(OBJ).extents.max() == pytest.approx(0.185, abs=1e-6)
