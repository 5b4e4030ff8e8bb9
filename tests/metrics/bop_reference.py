"""NumPy references of BOP's pose errors, one instance at a time, written from bop_toolkit's
definitions (``pose_error.mspd``, ``pose_error.vsd``, ``visibility._estimate_visib_mask`` in
``bop19`` mode, ``misc.depth_im_to_dist_im``) for the batched torch functions to be checked
against. Metres instead of the toolkit's millimetres."""

from __future__ import annotations

import numpy as np


def project_np(pts: np.ndarray, K: np.ndarray, R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """``(n, 2)`` pixel coordinates of ``pts (n, 3)`` under ``R, t`` (``misc.project_pts``)."""
    P = K @ np.hstack([R, t.reshape(3, 1)])
    h = P @ np.hstack([pts, np.ones((len(pts), 1))]).T
    return (h[:2] / h[2]).T


def mspd_np(R_e, t_e, R_g, t_g, K, pts, syms) -> float:
    """``syms``: ``(K, 4, 4)`` transforms. Max over points, min over symmetries (pixels)."""
    proj_e = project_np(pts, K, R_e, t_e)
    errors = []
    for S in syms:
        R_s, t_s = R_g @ S[:3, :3], R_g @ S[:3, 3] + t_g
        errors.append(np.linalg.norm(proj_e - project_np(pts, K, R_s, t_s), axis=1).max())
    return float(min(errors))


def dist_image_np(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """``misc.depth_im_to_dist_im``: distance from the camera centre of every pixel's point."""
    ys, xs = np.mgrid[0 : depth.shape[0], 0 : depth.shape[1]]
    X = (xs - K[0, 2]) * depth / K[0, 0]
    Y = (ys - K[1, 2]) * depth / K[1, 1]
    return np.sqrt(X**2 + Y**2 + depth**2)


def _visib(d_test: np.ndarray, d_model: np.ndarray, delta: float) -> np.ndarray:
    return np.logical_and(np.logical_or(d_model - d_test <= delta, d_test == 0), d_model > 0)


def vsd_np(depth_test, depth_est, depth_gt, K, delta, taus, diameter) -> list[float]:
    """``pose_error.vsd`` from the three full depth images (``step`` cost, normalised by the
    diameter), one error per tau."""
    dist_test = dist_image_np(depth_test, K)
    dist_gt = dist_image_np(depth_gt, K)
    dist_est = dist_image_np(depth_est, K)
    visib_gt = _visib(dist_test, dist_gt, delta)
    visib_est = np.logical_or(_visib(dist_test, dist_est, delta), visib_gt & (dist_est > 0))
    inter = visib_gt & visib_est
    union = visib_gt | visib_est
    union_count = union.sum()
    comp_count = union_count - inter.sum()
    dists = np.abs(dist_gt[inter] - dist_est[inter]) / diameter
    if union_count == 0:
        return [1.0] * len(taus)
    return [float(((dists >= tau).sum() + comp_count) / union_count) for tau in taus]
