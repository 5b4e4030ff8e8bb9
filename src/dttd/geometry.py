"""Rigid-body geometry used everywhere in the project: the one place for these conventions.

Conventions
-----------
* Quaternions are ``(w, x, y, z)``, scalar first, not necessarily normalised on input.
* A pose ``(R, t)`` maps object-frame points to camera-frame points: ``x_cam = R @ x_obj + t``.
* Lengths are metres; intrinsics ``K`` are the usual 3x3 pinhole matrix in pixels.
* Every torch function accepts arbitrary leading batch dimensions.
"""

from __future__ import annotations

import numpy as np
import torch

__all__ = [
    "backproject",
    "backproject_np",
    "equivalent_poses",
    "is_rotation_np",
    "lower_median",
    "matrix_to_quaternion",
    "pose_matrix_np",
    "quaternion_to_matrix",
    "random_rotation",
    "random_rotation_np",
    "transform_points",
]


def quaternion_to_matrix(q: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Rotation matrices from quaternions.

    Args:
        q: ``(..., 4)`` quaternions ``(w, x, y, z)``; normalised here.
    Returns:
        ``(..., 3, 3)`` rotation matrices.
    """
    q = q / q.norm(dim=-1, keepdim=True).clamp_min(eps)
    w, x, y, z = q.unbind(-1)
    rows = (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip
    return torch.stack(rows, dim=-1).reshape(*q.shape[:-1], 3, 3)


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Unit quaternions ``(w, x, y, z)`` with ``w >= 0`` from rotation matrices ``(..., 3, 3)``.

    Uses the numerically stable branch (largest diagonal term) per element.
    """
    m = R
    m00, m11, m22 = m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]
    trace = m00 + m11 + m22
    # Four candidate solutions; pick per element the one with the largest denominator.
    cand = torch.stack(
        [
            torch.stack(
                [
                    1 + trace,
                    m[..., 2, 1] - m[..., 1, 2],
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 1, 0] - m[..., 0, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    1 + m00 - m11 - m22,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 0, 1] + m[..., 1, 0],
                    1 - m00 + m11 - m22,
                    m[..., 1, 2] + m[..., 2, 1],
                ],
                -1,
            ),
            torch.stack(
                [
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 - m00 - m11 + m22,
                ],
                -1,
            ),
        ],
        dim=-2,
    )  # (..., 4, 4)
    diag = torch.stack([trace, m00, m11, m22], dim=-1)
    best = diag.argmax(dim=-1)
    q = torch.gather(cand, -2, best[..., None, None].expand(*best.shape, 1, 4)).squeeze(-2)
    q = q / q.norm(dim=-1, keepdim=True)
    return torch.where(q[..., :1] < 0, -q, q)


def transform_points(R: torch.Tensor, t: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Apply poses to point sets.

    Args:
        R: ``(..., 3, 3)`` rotations.
        t: ``(..., 3)`` translations, metres.
        points: ``(..., M, 3)`` or ``(M, 3)`` (shared by every pose) object-frame points.
    Returns:
        ``(..., M, 3)`` transformed points ``R p + t``.
    """
    return points @ R.transpose(-1, -2) + t.unsqueeze(-2)


def equivalent_poses(
    R: torch.Tensor, t: torch.Tensor, transforms: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    """The poses that look like ``(R, t)`` under each object-frame transform ``S = [S_R | S_t]``
    (a symmetry): ``(R S_R, R S_t + t)``.

    Args:
        R: ``(..., 3, 3)``; t: ``(..., 3)`` metres.
        transforms: ``(..., K, 4, 4)`` metres.
    Returns:
        ``(..., K, 3, 3)`` rotations and ``(..., K, 3)`` translations.
    """
    R_k = R[..., None, :, :] @ transforms[..., :3, :3]
    t_k = t[..., None, :] + (R[..., None, :, :] @ transforms[..., :3, 3:]).squeeze(-1)
    return R_k, t_k


def lower_median(x: torch.Tensor, dim: int = 1) -> torch.Tensor:
    """``torch.median(x, dim, keepdim=True).values`` (the lower of the two middle values for an
    even count), computed by a sort so that it exports to ONNX, which has no median operator."""
    n = x.shape[dim]
    return x.sort(dim=dim).values.narrow(dim, (n - 1) // 2, 1)


def random_rotation(
    n: int, generator: torch.Generator | None = None, dtype=torch.float32
) -> torch.Tensor:
    """``(n, 3, 3)`` rotations uniformly distributed on SO(3) (normalised Gaussian quaternions)."""
    q = torch.randn(n, 4, generator=generator, dtype=dtype)
    return quaternion_to_matrix(q)


def random_rotation_np(rng: np.random.Generator) -> np.ndarray:
    """One ``(3, 3)`` float64 rotation uniformly distributed on SO(3)."""
    q = rng.normal(size=4)
    return quaternion_to_matrix(torch.from_numpy(q / np.linalg.norm(q))).numpy()


def backproject(
    depth: torch.Tensor, K: torch.Tensor, v: torch.Tensor, u: torch.Tensor
) -> torch.Tensor:
    """Camera-frame points of pixels.

    Args:
        depth: ``(..., N)`` depth of each pixel, metres (z along the optical axis).
        K: ``(..., 3, 3)`` intrinsics.
        v, u: ``(..., N)`` pixel rows and columns (pixel centres at integer coordinates,
            the convention of the DTTD-Mobile and YCB-Video releases).
    Returns:
        ``(..., N, 3)`` points, metres.
    """
    fx, fy = K[..., 0, 0, None], K[..., 1, 1, None]
    cx, cy = K[..., 0, 2, None], K[..., 1, 2, None]
    x = (u - cx) * depth / fx
    y = (v - cy) * depth / fy
    return torch.stack([x, y, depth], dim=-1)


def backproject_np(depth: np.ndarray, K: np.ndarray, v: np.ndarray, u: np.ndarray) -> np.ndarray:
    """NumPy twin of :func:`backproject` for one image: ``(N,)`` depths -> ``(N, 3)`` points."""
    x = (u - K[0, 2]) * depth / K[0, 0]
    y = (v - K[1, 2]) * depth / K[1, 1]
    return np.stack([x, y, depth], axis=-1)


def pose_matrix_np(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(4, 4)`` homogeneous matrix from ``R (3,3)`` and ``t (3,)``."""
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    return T


def is_rotation_np(R: np.ndarray, atol: float = 1e-3) -> bool:
    """True when ``R (3,3)`` is orthonormal with determinant +1 (within ``atol``)."""
    R = np.asarray(R, dtype=np.float64)
    return (
        R.shape == (3, 3)
        and bool(np.all(np.isfinite(R)))
        and np.allclose(R @ R.T, np.eye(3), atol=atol)
        and abs(np.linalg.det(R) - 1.0) < atol
    )
