import numpy as np
import torch

from dttd.geometry import (
    backproject,
    backproject_np,
    is_rotation_np,
    matrix_to_quaternion,
    quaternion_to_matrix,
    random_rotation,
    transform_points,
)


def test_quaternion_roundtrip_and_orthonormal():
    R = random_rotation(256, dtype=torch.float64)
    eye = torch.eye(3, dtype=torch.float64).expand_as(R)
    assert torch.allclose(R @ R.transpose(-1, -2), eye, atol=1e-12)
    assert torch.allclose(torch.linalg.det(R), torch.ones(256, dtype=torch.float64))
    q = matrix_to_quaternion(R)
    assert torch.all(q[:, 0] >= 0)
    assert torch.allclose(quaternion_to_matrix(q), R, atol=1e-10)


def test_quaternion_convention_is_wxyz():
    # 90 degrees about z: (w, x, y, z) = (cos 45, 0, 0, sin 45) maps x to y.
    q = torch.tensor([np.cos(np.pi / 4), 0.0, 0.0, np.sin(np.pi / 4)], dtype=torch.float64)
    R = quaternion_to_matrix(q)
    assert torch.allclose(
        R @ torch.tensor([1.0, 0, 0], dtype=torch.float64),
        torch.tensor([0.0, 1, 0], dtype=torch.float64),
        atol=1e-12,
    )


def test_matrix_to_quaternion_near_pi_rotations():
    # Rotations by ~180 degrees have trace ~ -1: the non-trace branches must be used.
    for axis in torch.eye(3, dtype=torch.float64):
        q = torch.cat([torch.zeros(1, dtype=torch.float64), axis])
        R = quaternion_to_matrix(q)
        assert torch.allclose(quaternion_to_matrix(matrix_to_quaternion(R)), R, atol=1e-12)


def test_transform_points_shared_and_batched():
    R = random_rotation(4)
    t = torch.randn(4, 3)
    p = torch.randn(10, 3)
    shared = transform_points(R, t, p)
    batched = transform_points(R, t, p.expand(4, 10, 3))
    ref = torch.einsum("bij,mj->bmi", R, p) + t[:, None]
    assert shared.shape == (4, 10, 3)
    assert torch.allclose(shared, ref, atol=1e-6) and torch.allclose(batched, ref, atol=1e-6)


def test_backproject_inverts_projection(rng):
    K = np.array([[600.0, 0, 320], [0, 610.0, 240], [0, 0, 1]])
    pts = rng.uniform([-0.2, -0.2, 0.4], [0.2, 0.2, 1.5], size=(50, 3))
    uvw = pts @ K.T
    u, v = uvw[:, 0] / uvw[:, 2], uvw[:, 1] / uvw[:, 2]
    back = backproject_np(pts[:, 2], K, v, u)
    assert np.allclose(back, pts)
    back_t = backproject(
        torch.from_numpy(pts[:, 2]), torch.from_numpy(K), torch.from_numpy(v), torch.from_numpy(u)
    )
    assert np.allclose(back_t.numpy(), pts)


def test_is_rotation_np():
    assert is_rotation_np(np.eye(3))
    assert not is_rotation_np(np.diag([1.0, 1.0, -1.0]))
    assert not is_rotation_np(2 * np.eye(3))
    assert not is_rotation_np(np.full((3, 3), np.nan))
