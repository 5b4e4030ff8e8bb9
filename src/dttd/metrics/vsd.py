"""BOP's Visible Surface Discrepancy (VSD) as batched torch functions (BOP 2019 settings).

VSD compares the parts of the object that are visible in the test image under the estimated
and under the ground-truth pose (Hodan et al., ECCV 2018; bop_toolkit ``pose_error.vsd`` with
``cost_type="step"``, ``visib_mode="bop19"``). With ``D_test`` the observed depth image and
``D_est``, ``D_gt`` depth renders of the model, all turned into distances from the camera
centre (:func:`distance_image`):

* ``V_gt = D_gt > 0 and (D_gt - D_test <= delta or D_test == 0)``: the rendered ground-truth
  surface that the observation does not hide (a pixel without a depth measurement counts as
  visible, the BOP 2019 rule for shiny objects);
* ``V_est`` = the same test for ``D_est``, plus every pixel of ``V_gt`` where ``D_est > 0``;
* ``e(tau) = (#{p in V_gt & V_est: |D_gt - D_est| / diameter >= tau} + #(V_gt xor V_est))
  / #(V_gt | V_est)``, and ``e = 1`` where the union is empty.

A pose is correct at ``(tau, theta)`` when ``e(tau) < theta``; BOP 2019 uses ``delta = 15 mm``,
``tau`` in 0.05..0.5 of the object diameter and ``theta`` in 0.05..0.5 (step 0.05), and
``AR_VSD`` = the mean recall over the 100 pairs (:func:`vsd_recall`). As in
``scripts/eval_calc_errors.py``, an estimate whose bounding sphere's projection misses the
ground truth's gets ``e = 1`` without rendering (:func:`sphere_projections_overlap`).

Units: metres (BOP's files are in millimetres; only the unit differs). Depth images are
``(B, h, w)`` windows of the full images: window ``(top, left, bottom, right)`` holds image
pixel ``(top + i, left + j)`` at ``[i, j]`` (:mod:`dttd.metrics.render`); every pixel outside
both renders contributes nothing, so a window that holds both renders gives the full image's
VSD.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import torch

from dttd.metrics.functional import MSSD_THRESHOLDS
from dttd.metrics.render import render_depth, splat_windows, union_windows

__all__ = [
    "VSD_DELTA_M",
    "VSD_TAUS",
    "VSD_THRESHOLDS",
    "distance_image",
    "instance_vsd_recall",
    "sphere_projections_overlap",
    "visible_masks",
    "vsd",
    "vsd_from_depth",
    "vsd_recall",
]

#: BOP 2019's visibility tolerance, metres (15 mm; 5 mm for ITODD).
VSD_DELTA_M = 0.015
#: Misalignment tolerances, fractions of the object diameter (0.05, ..., 0.50).
VSD_TAUS = MSSD_THRESHOLDS
#: Correctness thresholds on the VSD error (0.05, ..., 0.50).
VSD_THRESHOLDS = MSSD_THRESHOLDS


def distance_image(
    depth: torch.Tensor, K: torch.Tensor, windows: Sequence[tuple[int, int, int, int]]
) -> torch.Tensor:
    """Depth (z) -> distance from the camera centre (bop_toolkit ``depth_im_to_dist_im``).

    Args:
        depth: ``(B, h, w)`` metres, 0 = none; pixel ``[i, j]`` is image pixel
            ``(top + i, left + j)`` of its window.
        K: ``(B, 3, 3)``.
        windows: ``B`` windows ``(top, left, bottom, right)``.
    Returns:
        ``(B, h, w)`` metres: ``depth * sqrt(((u - cx) / fx)^2 + ((v - cy) / fy)^2 + 1)``.
    """
    _, h, w = depth.shape
    top = torch.tensor([win[0] for win in windows], device=depth.device, dtype=depth.dtype)
    left = torch.tensor([win[1] for win in windows], device=depth.device, dtype=depth.dtype)
    rows = (
        torch.arange(h, device=depth.device, dtype=depth.dtype)[None, :, None] + top[:, None, None]
    )
    cols = (
        torch.arange(w, device=depth.device, dtype=depth.dtype)[None, None, :] + left[:, None, None]
    )
    K = K.to(depth.dtype)
    x = (cols - K[:, 0, 2, None, None]) / K[:, 0, 0, None, None]
    y = (rows - K[:, 1, 2, None, None]) / K[:, 1, 1, None, None]
    return depth * torch.sqrt(x * x + y * y + 1.0)


def visible_masks(
    dist_test: torch.Tensor, dist_gt: torch.Tensor, dist_est: torch.Tensor, delta: float
) -> tuple[torch.Tensor, torch.Tensor]:
    """BOP 2019 visibility masks ``(V_gt, V_est)``, each ``(B, h, w)`` bool, from distance
    images (metres, 0 = none) and the tolerance ``delta`` (metres); see the module docstring."""
    missing = dist_test == 0
    visib_gt = (dist_gt > 0) & ((dist_gt - dist_test <= delta) | missing)
    visib_est = (dist_est > 0) & ((dist_est - dist_test <= delta) | missing)
    return visib_gt, visib_est | (visib_gt & (dist_est > 0))


def vsd_from_depth(
    depth_test: torch.Tensor,
    depth_est: torch.Tensor,
    depth_gt: torch.Tensor,
    K: torch.Tensor,
    windows: Sequence[tuple[int, int, int, int]],
    diameter: torch.Tensor,
    *,
    delta: float = VSD_DELTA_M,
    taus: Sequence[float] = VSD_TAUS,
) -> torch.Tensor:
    """VSD errors from the observed depth and the two renders, one per ``tau``.

    Args:
        depth_test, depth_est, depth_gt: ``(B, h, w)`` depth (z) windows, metres, 0 = none
            (non-finite observed depth counts as none).
        K: ``(B, 3, 3)``; windows: ``B`` windows ``(top, left, bottom, right)``.
        diameter: ``(B,)`` object diameters, metres (the pixel distances are divided by it).
        delta: visibility tolerance, metres; taus: misalignment tolerances (fractions of the
            diameter).
    Returns:
        ``(B, T)`` errors in ``[0, 1]``, ``T = len(taus)``; 1 where neither pose shows.
    """
    if not (depth_test.shape == depth_est.shape == depth_gt.shape) or depth_test.ndim != 3:
        raise ValueError(
            f"depth windows must be (B, h, w) alike, got {tuple(depth_test.shape)}, "
            f"{tuple(depth_est.shape)}, {tuple(depth_gt.shape)}"
        )
    test = torch.where(torch.isfinite(depth_test), depth_test, torch.zeros_like(depth_test))
    dist_test = distance_image(test, K, windows)
    dist_gt = distance_image(depth_gt, K, windows)
    dist_est = distance_image(depth_est, K, windows)
    visib_gt, visib_est = visible_masks(dist_test, dist_gt, dist_est, delta)
    inter = visib_gt & visib_est
    union = (visib_gt | visib_est).flatten(1).sum(1)  # (B,)
    comp = union - inter.flatten(1).sum(1)
    dists = (dist_gt - dist_est).abs() / diameter.to(dist_gt.dtype)[:, None, None]
    tau = torch.as_tensor(list(taus), dtype=dist_gt.dtype, device=dist_gt.device)
    costs = ((dists[:, None] >= tau[None, :, None, None]) & inter[:, None]).flatten(2).sum(2)
    errors = (costs + comp[:, None]).to(dist_gt.dtype) / union.clamp(min=1)[:, None]
    return torch.where(union[:, None] > 0, errors, torch.ones_like(errors))


def sphere_projections_overlap(
    t_est: torch.Tensor, t_gt: torch.Tensor, radius: torch.Tensor
) -> torch.Tensor:
    """Whether the projections of spheres of ``radius (B,)`` (metres) around ``t_est`` and
    ``t_gt`` (``(B, 3)`` metres) overlap, approximately (bop_toolkit
    ``misc.overlapping_sphere_projections``: centres compared on the plane z = 1). ``(B,)``
    bool; False where either centre has z = 0."""
    z_e, z_g = t_est[:, 2], t_gt[:, 2]
    ok = (z_e != 0) & (z_g != 0)
    safe_e = torch.where(ok, z_e, torch.ones_like(z_e))
    safe_g = torch.where(ok, z_g, torch.ones_like(z_g))
    gap = (t_est[:, :2] / safe_e[:, None] - t_gt[:, :2] / safe_g[:, None]).norm(dim=1)
    return ok & (gap < radius * (1.0 / safe_e + 1.0 / safe_g))


def vsd(
    estimates: Sequence[tuple[torch.Tensor, torch.Tensor]],
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    K: torch.Tensor,
    depth_test: Sequence[torch.Tensor],
    points: torch.Tensor,
    diameter: float,
    radius: float,
    *,
    normals: torch.Tensor | None = None,
    delta: float = VSD_DELTA_M,
    taus: Sequence[float] = VSD_TAUS,
) -> list[torch.Tensor]:
    """VSD of one or more sets of estimates of instances of one object, rendered here.

    The ground truth is rendered once per instance, in a window that holds it and every
    estimate in view, and each estimate set is scored against it.

    Args:
        estimates: ``[(R_est (B, 3, 3), t_est (B, 3) metres), ...]``, e.g. a network's poses and
            a baseline's.
        R_gt: ``(B, 3, 3)``; t_gt: ``(B, 3)`` metres; K: ``(B, 3, 3)``.
        depth_test: ``B`` observed depth images ``(H_i, W_i)``, metres (0 = no measurement),
            of the instances' frames (the same tensor may repeat).
        points: ``(M, 3)`` the object's model points (object frame, metres); normals:
            ``(M, 3)`` their normals (:func:`dttd.metrics.render.point_normals`), or None for
            disks facing the camera.
        diameter: the object's diameter, metres; radius: splat radius, metres
            (:func:`dttd.metrics.render.splat_radius`).
        delta, taus: as :func:`vsd_from_depth`.
    Returns:
        One ``(B, T)`` error tensor per estimate set, in ``R_gt``'s dtype (errors of non-finite
        estimates: 1).
    """
    B = R_gt.shape[0]
    if len(depth_test) != B:
        raise ValueError(f"{len(depth_test)} depth images for {B} instances")
    dtype, device = R_gt.dtype, R_gt.device
    K = K.to(device, dtype)
    if B == 0:
        return [torch.zeros(0, len(taus), dtype=dtype, device=device) for _ in estimates]
    sizes = [(int(d.shape[-2]), int(d.shape[-1])) for d in depth_test]
    half = torch.full((B,), 0.5 * float(diameter), dtype=dtype, device=device)

    def windows_of(R: torch.Tensor, t: torch.Tensor) -> list[tuple[int, int, int, int]]:
        return [splat_windows(points, R[b : b + 1], t[b : b + 1], K[b : b + 1], radius,
                              sizes[b])[0] for b in range(B)]  # fmt: skip

    gt_windows = windows_of(R_gt, t_gt)
    scored = []  # per estimate set: (R, t, rendered?, windows)
    for R_est, t_est in estimates:
        R_est, t_est = R_est.to(device, dtype), t_est.to(device, dtype)
        finite = R_est.flatten(1).isfinite().all(1) & t_est.isfinite().all(1)
        R_safe = torch.where(finite[:, None, None], R_est, R_gt)
        t_safe = torch.where(finite[:, None], t_est, t_gt)
        drawn = finite & sphere_projections_overlap(t_safe, t_gt, half)
        wins = windows_of(R_safe, t_safe)
        scored.append((R_safe, t_safe, drawn, wins))
    windows = [
        union_windows(gt_windows[b], *(wins[b] for _, _, drawn, wins in scored if drawn[b]))
        for b in range(B)
    ]
    h = max(win[2] - win[0] for win in windows)
    w = max(win[3] - win[1] for win in windows)
    shape = (max(h, 0), max(w, 0))
    test = torch.zeros(B, *shape, dtype=dtype, device=device)
    for b, (top, left, bottom, right) in enumerate(windows):
        if bottom > top and right > left:
            test[b, : bottom - top, : right - left] = depth_test[b][top:bottom, left:right].to(
                device, dtype
            )
    depth_gt = render_depth(points, R_gt, t_gt, K, radius, windows, shape, normals)
    out = []
    for R_safe, t_safe, drawn, _ in scored:
        errors = torch.ones(B, len(taus), dtype=dtype, device=device)
        idx = drawn.nonzero().squeeze(1)
        if idx.numel():
            sub = [windows[i] for i in idx.tolist()]
            depth_est = render_depth(points, R_safe[idx], t_safe[idx], K[idx], radius, sub,
                                     shape, normals)  # fmt: skip
            diam = torch.full((idx.numel(),), float(diameter), dtype=dtype, device=device)
            errors[idx] = vsd_from_depth(test[idx], depth_est, depth_gt[idx], K[idx], sub, diam,
                                         delta=delta, taus=taus)  # fmt: skip
        out.append(errors)
    return out


def vsd_recall(vsd_errors, thresholds: Sequence[float] = VSD_THRESHOLDS) -> float:
    """BOP's average recall of VSD (``AR_VSD``, x100): the mean over every ``(tau, theta)`` pair
    of the share of instances with ``e(tau) < theta``.

    Args:
        vsd_errors: ``(n, T)`` per-instance errors, one column per tau (non-finite = failure).
        thresholds: the correctness thresholds ``theta``.
    Returns:
        Percentage in ``[0, 100]``; NaN for no instances.
    """
    e = torch.as_tensor(vsd_errors).detach().to("cpu", torch.float64)
    if e.ndim != 2:
        raise ValueError(f"vsd_errors must be (n, T), got {tuple(e.shape)}")
    if e.shape[0] == 0:
        return math.nan
    theta = torch.as_tensor(list(thresholds), dtype=torch.float64)
    hits = e[:, :, None] < theta  # (n, T, thetas); NaN / inf compare False: failures
    return float(hits.to(torch.float64).mean() * 100.0)


def instance_vsd_recall(
    vsd_errors: torch.Tensor, thresholds: Sequence[float] = VSD_THRESHOLDS
) -> torch.Tensor:
    """Each instance's share of the ``(tau, theta)`` pairs with ``e(tau) < theta``.

    ``vsd_errors (n, T)`` -> ``(n,)`` float64 in ``[0, 1]`` (NaN where a row is NaN: not
    computed); the mean over instances is :func:`vsd_recall` / 100."""
    e = torch.as_tensor(vsd_errors).detach().to(torch.float64)
    theta = torch.as_tensor(list(thresholds), dtype=torch.float64, device=e.device)
    share = (e[:, :, None] < theta).to(torch.float64).flatten(1).mean(1)
    return torch.where(e.isnan().any(1), torch.full_like(share, math.nan), share)
