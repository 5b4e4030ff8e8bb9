"""Pose-error metrics as pure, batched torch functions (docs/REFERENCE.md section 3).

Conventions: a pose ``(R, t)`` maps object-frame points to camera-frame points, lengths are
metres, ``R`` is ``(B, 3, 3)``, ``t`` is ``(B, 3)`` and the model points are ``(M, 3)`` (shared by
every instance) or ``(B, M, 3)``. Distances are returned per instance as ``(B,)`` tensors in the
dtype and on the device of the inputs. Summaries (:func:`auc`, :func:`rate`) treat a non-finite
distance (NaN from a failed prediction, inf from a lost detection) as a failure.

ADD-S is an exact nearest-neighbour search. Two backends give the same nearest neighbours:

Both work in the predicted pose's object frame: the ground-truth-posed points are mapped there
(``q = R_pred^T (R_gt p + t_gt - t_pred)``; distances are invariant to the rigid motion), so one
search structure over the model points serves every instance of a class, and coordinates stay
object-sized (better float32 precision than camera coordinates).

* ``"kdtree"`` (CPU): one SciPy KD-tree over the model points, float64, queried on all of torch's
  CPU threads. This avoids building one tree per pose, the usual (bop_toolkit) implementation.
* ``"torch"`` (any device, the default on CUDA): blocked ``torch.cdist`` with direct differences
  (not the ``|a|^2 + |b|^2 - 2ab`` expansion, which loses digits) and ``min``.

Over 500 lines, one job: every per-instance pose error of the metric table (ADD, ADD-S, the
rotation errors, MSSD, MSPD) and their summaries, small pure functions sharing one set of input
checks and chunking helpers; VSD, which needs renders, is :mod:`dttd.metrics.vsd`.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial import cKDTree

from dttd.geometry import equivalent_poses, transform_points

__all__ = [
    "DEFAULT_CHUNK_SIZE",
    "accuracy_curve",
    "add",
    "add_or_adds",
    "adds",
    "auc",
    "median",
    "mspd",
    "mspd_recall",
    "mssd",
    "mssd_recall",
    "project_points",
    "rate",
    "rotation_error_deg",
    "rotation_error_sym_deg",
    "translation_error",
]

#: BOP's MSSD thresholds, as fractions of the object diameter (0.05, 0.10, ..., 0.50).
MSSD_THRESHOLDS = tuple(round(0.05 * k, 2) for k in range(1, 11))
#: BOP's MSPD thresholds, pixels at an image width of :data:`MSPD_REFERENCE_WIDTH` (5, ..., 50).
MSPD_THRESHOLDS_PX = tuple(float(5 * k) for k in range(1, 11))
#: The image width (pixels) at which the MSPD thresholds hold; they scale with the width.
MSPD_REFERENCE_WIDTH = 640.0

# Upper bound on the size of the largest temporary: point pairs held at once by the torch
# backend, or query points by the KD-tree backend and the transforms. 2**20 pairs of float32 is
# 4 MiB; 2**20 query points in float64 are 24 MiB. Larger blocks gain nothing measurable.
DEFAULT_CHUNK_SIZE = 2**20

_BACKENDS = ("auto", "kdtree", "torch")


def _check_inputs(R_pred, t_pred, R_gt, t_gt, points) -> tuple[int, int]:
    """Validate shapes; return (B, M)."""
    if R_pred.ndim != 3 or R_pred.shape[-2:] != (3, 3):
        raise ValueError(f"R_pred must be (B, 3, 3), got {tuple(R_pred.shape)}")
    B = R_pred.shape[0]
    for name, x, shape in (
        ("R_gt", R_gt, (B, 3, 3)),
        ("t_pred", t_pred, (B, 3)),
        ("t_gt", t_gt, (B, 3)),
    ):
        if tuple(x.shape) != shape:
            raise ValueError(f"{name} must be {shape}, got {tuple(x.shape)}")
    if points.ndim == 2 and points.shape[-1] == 3:
        return B, points.shape[0]
    if points.ndim == 3 and points.shape[0] == B and points.shape[-1] == 3:
        return B, points.shape[1]
    raise ValueError(f"points must be (M, 3) or (B={B}, M, 3), got {tuple(points.shape)}")


def _instance_chunks(B: int, cost_per_instance: int, chunk_size: int) -> list[slice]:
    """Slices over the batch such that each slice costs at most ``chunk_size`` (at least one)."""
    step = max(1, chunk_size // max(1, cost_per_instance))
    return [slice(i, min(B, i + step)) for i in range(0, B, step)]


def _finite_instances(R_pred, t_pred, R_gt, t_gt, points) -> torch.Tensor:
    """``(B,)`` bool: True where both poses (and the instance's model points) are finite."""
    finite = torch.stack(
        [x.flatten(1).isfinite().all(dim=1) for x in (R_pred, t_pred, R_gt, t_gt)]
    ).all(dim=0)
    if points.ndim == 3:
        return finite & points.flatten(1).isfinite().all(dim=1)
    return finite & bool(points.isfinite().all())


def _points_of(points: torch.Tensor, sl: slice) -> torch.Tensor:
    """The model points of the instances ``sl``: the shared ``(M, 3)`` or ``(b, M, 3)``."""
    return points if points.ndim == 2 else points[sl]


def add(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    points: torch.Tensor,
    *,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> torch.Tensor:
    """ADD: mean distance between corresponding model points under the two poses.

    Args:
        R_pred, R_gt: ``(B, 3, 3)`` predicted and ground-truth rotations.
        t_pred, t_gt: ``(B, 3)`` translations, metres.
        points: ``(M, 3)`` model points shared by all instances, or ``(B, M, 3)``; object frame,
            metres.
        chunk_size: at most this many points are transformed at once (bounds memory).
    Returns:
        ``(B,)`` ADD per instance, metres; NaN where a pose is not finite.
    """
    B, M = _check_inputs(R_pred, t_pred, R_gt, t_gt, points)
    out = []
    for sl in _instance_chunks(B, M, chunk_size):
        p = _points_of(points, sl)
        diff = transform_points(R_pred[sl], t_pred[sl], p) - transform_points(R_gt[sl], t_gt[sl], p)
        out.append(diff.norm(dim=-1).mean(dim=-1))
    if not out:
        return R_pred.new_zeros(0)
    finite = _finite_instances(R_pred, t_pred, R_gt, t_gt, points)
    return torch.cat(out).masked_fill(~finite, float("nan"))


def _relative_query_points(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    points: torch.Tensor,
) -> torch.Tensor:
    """Ground-truth-posed model points expressed in the predicted pose's object frame.

    ``q = R_pred^T (R_gt p + t_gt - t_pred)``: since rigid motions preserve distances, the nearest
    predicted-posed point of ``R_gt p + t_gt`` is the nearest model point of ``q``, so one search
    structure over the model points serves every instance. Returns ``(b, M, 3)``, metres.
    """
    R_rel = R_pred.transpose(-1, -2) @ R_gt
    t_rel = ((t_gt - t_pred).unsqueeze(-2) @ R_pred).squeeze(-2)  # R_pred^T (t_gt - t_pred)
    return transform_points(R_rel, t_rel, points)


def _nn_distance_kdtree(query: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """KD-tree backend: ``(b, M)`` distance of each query point to its nearest model point.

    ``query`` is ``(b, M, 3)``; ``points`` is ``(M', 3)`` shared or ``(b, M', 3)``. Float64 SciPy on
    the CPU, on as many threads as torch uses.
    """
    q = query.detach().to("cpu", torch.float64).numpy()
    P = points.detach().to("cpu", torch.float64).numpy()
    workers = max(1, torch.get_num_threads())
    if P.ndim == 2:
        dist, _ = cKDTree(P).query(q.reshape(-1, 3), k=1, workers=workers)
        dist = dist.reshape(q.shape[:2])
    else:  # per-instance model points: one tree each
        dist = np.stack([cKDTree(Pb).query(qb, k=1, workers=workers)[0] for Pb, qb in zip(P, q)])
    return torch.from_numpy(dist).to(query.device, query.dtype)


def _nn_distance_torch(query: torch.Tensor, points: torch.Tensor, chunk_size: int) -> torch.Tensor:
    """Torch backend: as :func:`_nn_distance_kdtree` with blocked exact ``cdist`` (any device)."""
    b, M = query.shape[:2]
    P = points.expand(b, -1, -1) if points.ndim == 2 else points
    rows = max(1, chunk_size // (P.shape[1] * b))  # one instance may exceed the budget alone
    blocks = [
        torch.cdist(query[:, r : r + rows], P, compute_mode="donot_use_mm_for_euclid_dist")
        .min(dim=-1)
        .values
        for r in range(0, M, rows)
    ]
    return torch.cat(blocks, dim=1)


def adds(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    points: torch.Tensor,
    *,
    backend: str = "auto",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> torch.Tensor:
    """ADD-S: mean distance from each ground-truth-posed model point to the nearest
    predicted-posed model point (exact nearest neighbour).

    Args:
        R_pred, R_gt: ``(B, 3, 3)`` predicted and ground-truth rotations.
        t_pred, t_gt: ``(B, 3)`` translations, metres.
        points: ``(M, 3)`` model points shared by all instances, or ``(B, M, 3)``; object frame,
            metres. Memory stays bounded for any ``M`` (tested up to 50,000).
        backend: ``"kdtree"`` (CPU, SciPy, float64), ``"torch"`` (any device, the inputs' dtype) or
            ``"auto"`` (KD-tree for CPU tensors, torch otherwise). Both are exact.
        chunk_size: the largest number of point pairs (torch) or query points (KD-tree) handled at
            once.
    Returns:
        ``(B,)`` ADD-S per instance, metres, in the inputs' dtype; NaN where a pose is not finite.
        No gradient (an evaluation metric; the training loss has its own).
    """
    B, M = _check_inputs(R_pred, t_pred, R_gt, t_gt, points)
    if backend not in _BACKENDS:
        raise ValueError(f"backend must be one of {_BACKENDS}, got {backend!r}")
    if backend == "auto":
        backend = "kdtree" if R_pred.device.type == "cpu" else "torch"
    finite = _finite_instances(R_pred, t_pred, R_gt, t_gt, points)
    out = torch.full((B,), float("nan"), dtype=R_pred.dtype, device=R_pred.device)
    ok = finite.nonzero().squeeze(1)
    cost = M if backend == "kdtree" else M * points.shape[-2]
    with torch.no_grad():
        for sl in _instance_chunks(ok.numel(), cost, chunk_size):
            i = ok[sl]
            P = points if points.ndim == 2 else points[i]
            query = _relative_query_points(R_pred[i], t_pred[i], R_gt[i], t_gt[i], P)
            if backend == "kdtree":
                nearest = _nn_distance_kdtree(query, P)
            else:
                nearest = _nn_distance_torch(query, P, chunk_size)
            out[i] = nearest.mean(dim=-1)
    return out


def add_or_adds(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    points: torch.Tensor,
    symmetric: torch.Tensor,
    *,
    backend: str = "auto",
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> torch.Tensor:
    """ADD(S): ADD-S for the symmetric instances, ADD for the others.

    Args:
        symmetric: ``(B,)`` bool, True where the instance's object is symmetric.
        backend, chunk_size: as :func:`adds`.
        Others as :func:`add`.
    Returns:
        ``(B,)`` distances, metres. ADD-S is computed only for the symmetric instances.
    """
    B, _ = _check_inputs(R_pred, t_pred, R_gt, t_gt, points)
    symmetric = torch.as_tensor(symmetric, dtype=torch.bool, device=R_pred.device).reshape(-1)
    if symmetric.numel() != B:
        raise ValueError(f"symmetric must have shape ({B},), got {tuple(symmetric.shape)}")
    out = add(R_pred, t_pred, R_gt, t_gt, points, chunk_size=chunk_size)
    sym = symmetric.nonzero().squeeze(1)
    if sym.numel():
        P = points if points.ndim == 2 else points[sym]
        out[sym] = adds(
            R_pred[sym],
            t_pred[sym],
            R_gt[sym],
            t_gt[sym],
            P,
            backend=backend,
            chunk_size=chunk_size,
        )
    return out


def rotation_error_deg(R_pred: torch.Tensor, R_gt: torch.Tensor) -> torch.Tensor:
    """Geodesic angle between predicted and ground-truth rotations (bop_toolkit's ``re``).

    ``R_pred, R_gt (B, 3, 3)`` -> ``(B,)`` degrees in ``[0, 180]``; NaN where ``R_pred`` is not
    finite. Symmetries are ignored: for a symmetric object this is the error to the one annotated
    rotation. For uniformly random rotations the median is 132.35 degrees (the angle's CDF is
    ``(a - sin a) / pi``), so a median near that value means the rotation carries no
    information: a model that outputs one rotation per class lands there.
    """
    if R_pred.shape != R_gt.shape or R_pred.shape[-2:] != (3, 3):
        raise ValueError(
            f"expected R_pred and R_gt (B,3,3), got {tuple(R_pred.shape)} and {tuple(R_gt.shape)}"
        )
    trace = (R_pred.transpose(-1, -2) @ R_gt).diagonal(dim1=-2, dim2=-1).sum(-1)
    # Clamped: round-off pushes the cosine of (near-)identical rotations a little past 1.
    return torch.rad2deg(torch.arccos(((trace - 1.0) / 2.0).clamp(-1.0, 1.0)))


def _check_symmetries(sym: torch.Tensor, B: int) -> torch.Tensor:
    """``(K, 4, 4)`` shared or ``(B, K, 4, 4)`` per instance -> ``(B, K, 4, 4)`` (a view)."""
    if sym.ndim == 3 and sym.shape[-2:] == (4, 4):
        return sym.unsqueeze(0).expand(B, -1, -1, -1)
    if sym.ndim == 4 and sym.shape[0] == B and sym.shape[-2:] == (4, 4):
        return sym
    raise ValueError(f"symmetries must be (K, 4, 4) or (B={B}, K, 4, 4), got {tuple(sym.shape)}")


def rotation_error_sym_deg(
    R_pred: torch.Tensor, R_gt: torch.Tensor, symmetries: torch.Tensor
) -> torch.Tensor:
    """Symmetry-aware rotation error: ``min_k`` angle between ``R_pred`` and ``R_gt S_k``.

    Args:
        R_pred, R_gt: ``(B, 3, 3)``.
        symmetries: ``(K, 4, 4)`` (shared) or ``(B, K, 4, 4)``: the object's symmetry transforms
            (:func:`dttd.symmetry.symmetry_transforms`, identity included; only the rotation
            part is used).
    Returns:
        ``(B,)`` degrees in ``[0, 180]``; NaN where ``R_pred`` is not finite. With only the
        identity this is :func:`rotation_error_deg`.
    """
    if R_pred.shape != R_gt.shape or R_pred.shape[-2:] != (3, 3) or R_pred.ndim != 3:
        raise ValueError(
            f"expected R_pred and R_gt (B,3,3), got {tuple(R_pred.shape)} and {tuple(R_gt.shape)}"
        )
    S = _check_symmetries(symmetries, R_pred.shape[0])[..., :3, :3].to(R_pred.dtype)
    M = R_pred.transpose(-1, -2) @ R_gt  # (B, 3, 3); trace(M S_k) = cos-form of each candidate
    trace = torch.einsum("bij,bkji->bk", M, S)
    best = trace.max(dim=-1).values
    out = torch.rad2deg(torch.arccos(((best - 1.0) / 2.0).clamp(-1.0, 1.0)))
    return out.masked_fill(~R_pred.flatten(1).isfinite().all(1), float("nan"))


def mssd(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    points: torch.Tensor,
    symmetries: torch.Tensor,
    *,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> torch.Tensor:
    """MSSD, the BOP Maximum Symmetry-aware Surface Distance:
    ``min_k max_x ||R_pred x + t_pred - (R_gt (S_R,k x + S_t,k) + t_gt)||``.

    Args:
        R_pred, R_gt: ``(B, 3, 3)``; t_pred, t_gt: ``(B, 3)`` metres.
        points: ``(M, 3)`` model points (object frame, metres), shared or ``(B, M, 3)``.
        symmetries: ``(K, 4, 4)`` shared or ``(B, K, 4, 4)`` symmetry transforms (metres),
            identity included.
        chunk_size: about this many point distances are held at once.
    Returns:
        ``(B,)`` metres; NaN where a pose is not finite.
    """
    B, M = _check_inputs(R_pred, t_pred, R_gt, t_gt, points)
    S = _check_symmetries(symmetries, B).to(R_pred.dtype)
    K = S.shape[1]
    out = []
    for sl in _instance_chunks(B, K * M, chunk_size):
        Rs, ts = equivalent_poses(R_gt[sl], t_gt[sl], S[sl])  # the equivalent ground truths
        D = R_pred[sl, None] - Rs
        e = t_pred[sl, None] - ts
        p = _points_of(points, sl)
        p = p[:, None] if p.ndim == 3 else p  # (b, 1, M, 3) or (M, 3)
        diff = p @ D.transpose(-1, -2) + e.unsqueeze(-2)  # (b, K, M, 3)
        out.append(diff.norm(dim=-1).amax(dim=-1).amin(dim=-1))
    if not out:
        return R_pred.new_zeros(0)
    finite = _finite_instances(R_pred, t_pred, R_gt, t_gt, points)
    return torch.cat(out).masked_fill(~finite, float("nan"))


def mssd_recall(mssd_values, diameters, thresholds: tuple[float, ...] = MSSD_THRESHOLDS) -> float:
    """BOP's average recall of MSSD (``AR_MSSD``, x100): the mean over ``thresholds`` (fractions
    of each instance's object diameter) of the share of instances with ``MSSD < threshold``.

    Args:
        mssd_values: ``(n,)`` per-instance MSSD, metres (non-finite = failure, kept in the count).
        diameters: ``(n,)`` the instances' object diameters, metres.
    Returns:
        Percentage in ``[0, 100]``; NaN for no instances.
    """
    e = _as_distances(mssd_values)
    d = _as_distances(diameters)
    if e.numel() != d.numel():
        raise ValueError(f"{e.numel()} MSSD values for {d.numel()} diameters")
    if e.numel() == 0:
        return float("nan")
    recalls = [float((e < tau * d).to(torch.float64).mean()) for tau in thresholds]
    return 100.0 * sum(recalls) / len(recalls)


def project_points(K: torch.Tensor, points: torch.Tensor) -> torch.Tensor:
    """Pinhole projection (bop_toolkit ``misc.project_pts``): ``K (..., 3, 3)`` and camera-frame
    ``points (..., M, 3)`` (metres) -> ``(..., M, 2)`` pixel coordinates ``(u, v)`` (column,
    row; pixel centres at integers). A point on the camera plane gives inf / NaN."""
    x = points @ K.transpose(-1, -2)
    return x[..., :2] / x[..., 2:]


def mspd(
    R_pred: torch.Tensor,
    t_pred: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    K: torch.Tensor,
    points: torch.Tensor,
    symmetries: torch.Tensor,
    *,
    chunk_size: int = DEFAULT_CHUNK_SIZE,
) -> torch.Tensor:
    """MSPD, the BOP Maximum Symmetry-aware Projection Distance:
    ``min_k max_x ||proj(K, R_pred x + t_pred) - proj(K, R_gt (S_R,k x + S_t,k) + t_gt)||``.

    Args:
        R_pred, R_gt: ``(B, 3, 3)``; t_pred, t_gt: ``(B, 3)`` metres.
        K: ``(B, 3, 3)`` or ``(3, 3)`` camera intrinsics (pixels).
        points: ``(M, 3)`` model points (object frame, metres), shared or ``(B, M, 3)``.
        symmetries: ``(K, 4, 4)`` shared or ``(B, K, 4, 4)`` symmetry transforms (metres),
            identity included.
        chunk_size: about this many projected points are held at once.
    Returns:
        ``(B,)`` pixels; NaN where a pose is not finite.
    """
    B, M = _check_inputs(R_pred, t_pred, R_gt, t_gt, points)
    S = _check_symmetries(symmetries, B).to(R_pred.dtype)
    if K.shape == (3, 3):
        K = K.expand(B, 3, 3)
    if tuple(K.shape) != (B, 3, 3):
        raise ValueError(f"K must be (3, 3) or (B={B}, 3, 3), got {tuple(K.shape)}")
    K = K.to(R_pred.dtype)
    n_sym = S.shape[1]
    out = []
    for sl in _instance_chunks(B, (n_sym + 1) * M, chunk_size):
        p = _points_of(points, sl)
        est = project_points(K[sl, None], transform_points(R_pred[sl], t_pred[sl], p)[:, None])
        Rs, ts = equivalent_poses(R_gt[sl], t_gt[sl], S[sl])  # the equivalent ground truths
        p = p[:, None] if p.ndim == 3 else p  # (b, 1, M, 3) or (M, 3)
        gt = project_points(K[sl, None], p @ Rs.transpose(-1, -2) + ts.unsqueeze(-2))
        out.append((est - gt).norm(dim=-1).amax(dim=-1).amin(dim=-1))  # (b, K, M) -> (b,)
    if not out:
        return R_pred.new_zeros(0)
    finite = _finite_instances(R_pred, t_pred, R_gt, t_gt, points)
    return torch.cat(out).masked_fill(~finite, float("nan"))


def mspd_recall(
    mspd_values,
    image_widths,
    thresholds: tuple[float, ...] = MSPD_THRESHOLDS_PX,
    reference_width: float = MSPD_REFERENCE_WIDTH,
) -> float:
    """BOP's average recall of MSPD (``AR_MSPD``, x100): the mean over ``thresholds`` of the
    share of instances with ``MSPD * reference_width / image_width < threshold``.

    Args:
        mspd_values: ``(n,)`` per-instance MSPD, pixels (non-finite = failure, kept in the count).
        image_widths: ``(n,)`` the width of each instance's image, pixels.
        thresholds: pixels at ``reference_width`` (BOP: 5, 10, ..., 50 at 640).
    Returns:
        Percentage in ``[0, 100]``; NaN for no instances.
    """
    e = _as_distances(mspd_values)
    w = _as_distances(image_widths)
    if e.numel() != w.numel():
        raise ValueError(f"{e.numel()} MSPD values for {w.numel()} image widths")
    if e.numel() == 0:
        return float("nan")
    scaled = e * (reference_width / w)
    recalls = [float((scaled < th).to(torch.float64).mean()) for th in thresholds]
    return 100.0 * sum(recalls) / len(recalls)


def translation_error(t_pred: torch.Tensor, t_gt: torch.Tensor) -> torch.Tensor:
    """Euclidean distance between translations (bop_toolkit's ``te``).

    ``t_pred, t_gt (B, 3)`` metres -> ``(B,)`` metres.
    """
    if t_pred.shape != t_gt.shape or t_pred.shape[-1] != 3:
        raise ValueError(
            f"expected t_pred and t_gt (B,3), got {tuple(t_pred.shape)} and {tuple(t_gt.shape)}"
        )
    return (t_pred - t_gt).norm(dim=-1)


def median(values) -> float:
    """Median of ``(n,)`` values (any shape, flattened), with failures (inf, NaN) counted as
    worse than every finite value, so they stay in the count as in :func:`auc`.

    Even counts average the two middle values; NaN for an empty input, inf when the middle
    instances failed.
    """
    v = _as_distances(values)
    n = v.numel()
    if n == 0:
        return float("nan")
    v = torch.sort(torch.where(v.isfinite(), v, torch.full_like(v, math.inf))).values
    lo, hi = float(v[(n - 1) // 2]), float(v[n // 2])
    return lo if lo == hi else (lo + hi) / 2.0


def _as_distances(distances) -> torch.Tensor:
    """Flatten to a float64 CPU tensor."""
    return torch.as_tensor(distances).detach().reshape(-1).to("cpu", torch.float64)


def auc(distances, max_threshold: float = 0.1) -> float:
    """Area under the accuracy-threshold curve, YCB-Video / DenseFusion (VOC-style) convention.

    Distances above ``max_threshold`` and non-finite ones (failures) become infinite but stay in
    the count ``n``; the finite ones are sorted, the accuracy at the i-th is ``i / n``, and the curve
    is integrated from 0 to ``max_threshold`` with rectangles that take the value at the right end
    of each interval (VOC average precision with ``max_threshold`` appended as the last recall),
    then normalised by ``max_threshold``. As in the reference toolbox, a run of equal distances
    enters with the accuracy of the first of them (the intervals of zero width are dropped), and a
    distance exactly at ``max_threshold`` is kept (only ``d > max_threshold`` fails).

    Args:
        distances: ``(n,)`` (any shape, flattened) per-instance distances, metres.
        max_threshold: upper end of the integration, metres (0.1 in the YCB-Video protocol).
    Returns:
        AUC in ``[0, 100]``; 0 when every instance failed; NaN for an empty input (no instances:
        undefined, and NaN cannot be mistaken for a score).
    """
    if not max_threshold > 0:
        raise ValueError(f"max_threshold must be positive, got {max_threshold}")
    d = _as_distances(distances)
    n = d.numel()
    if n == 0:
        return float("nan")
    kept = torch.sort(d[d.isfinite() & (d <= max_threshold)]).values
    if kept.numel() == 0:
        return 0.0
    accuracy = torch.arange(1, kept.numel() + 1, dtype=torch.float64) / n
    recall = torch.cat([kept.new_zeros(1), kept, kept.new_full((1,), max_threshold)])
    precision = torch.cat([accuracy.new_zeros(1), accuracy, accuracy[-1:]])
    precision = torch.cummax(precision, dim=0).values  # VOC's monotone envelope (a no-op here)
    right = (recall[1:] != recall[:-1]).nonzero().squeeze(1) + 1
    area = ((recall[right] - recall[right - 1]) * precision[right]).sum()
    return float(area / max_threshold * 100.0)


def rate(distances, threshold: float, strict: bool = True) -> float:
    """Percentage of instances with distance below ``threshold`` (e.g. the "< 2 cm" column).

    Args:
        distances: ``(n,)`` per-instance distances, metres; non-finite ones are failures and stay
            in the denominator.
        threshold: metres.
        strict: ``d < threshold`` when True (the usual "< 2 cm"), ``d <= threshold`` otherwise.
    Returns:
        Percentage in ``[0, 100]``; NaN for an empty input.
    """
    d = _as_distances(distances)
    if d.numel() == 0:
        return float("nan")
    hit = (d < threshold) if strict else (d <= threshold)  # NaN/inf compare False: failures
    return float(hit.sum(dtype=torch.float64) / d.numel() * 100.0)


def accuracy_curve(
    distances, max_threshold: float = 0.1, num: int = 201
) -> tuple[torch.Tensor, torch.Tensor]:
    """Accuracy-threshold curve for plots: the percentage of instances with ``d <= threshold``.

    Args:
        distances: ``(n,)`` per-instance distances, metres (non-finite = failure).
        max_threshold: largest threshold, metres.
        num: number of thresholds, evenly spaced on ``[0, max_threshold]``.
    Returns:
        ``(thresholds (num,), accuracy (num,))``: metres and percent (NaN for an empty input).
    """
    if num < 2:
        raise ValueError(f"num must be at least 2, got {num}")
    d = _as_distances(distances)
    thresholds = torch.linspace(0.0, max_threshold, num, dtype=torch.float64)
    if d.numel() == 0:
        return thresholds, torch.full_like(thresholds, math.nan)
    finite = torch.sort(d[d.isfinite()]).values
    hits = torch.searchsorted(finite, thresholds, right=True)  # count of d <= threshold
    return thresholds, hits.to(torch.float64) / d.numel() * 100.0
