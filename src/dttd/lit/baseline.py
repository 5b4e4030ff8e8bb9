"""The trivial reference the model must beat: the observed points' centroid, identity rotation."""

from __future__ import annotations

import torch

__all__ = ["centroid_baseline"]


def centroid_baseline(points: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose guess from the observed points alone.

    Args:
        points: (B, N, 3) observed points, camera frame, metres.

    Returns:
        R (B, 3, 3) identity rotations and t (B, 3) the mean of each instance's points.
    """
    if points.ndim != 3 or points.shape[-1] != 3:
        raise ValueError(f"points must be (B, N, 3), got {tuple(points.shape)}")
    points = points.float()
    R = torch.eye(3, dtype=points.dtype, device=points.device).expand(points.shape[0], 3, 3)
    return R.contiguous(), points.mean(dim=1)
