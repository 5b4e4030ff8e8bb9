"""Depth images of a model's points under a pose: a z-buffered disk-splat rasteriser, for VSD.

BOP's VSD compares depth renders of the object model under the estimated and the ground-truth
pose. The metrics see the models as point sets only (the evaluation points of each class,
:attr:`PoseMetrics.model_points`), so this module renders those points as surface elements:
every point becomes a disk of world radius ``radius`` facing the camera, drawn at the point's
depth, and each pixel keeps the nearest disk (a z-buffer). With ``radius`` a few times the
points' spacing (:func:`splat_radius`) the disks close the front surface, so the render is the
object's depth image up to about ``radius`` at its outline (the silhouette grows by that much)
and holes where the sampling leaves a gap wider than a disk.

Conventions are those of :mod:`dttd.geometry`: pinhole ``K (3, 3)``, pixel centres at integer
coordinates (column ``u``, row ``v``), camera frame x right, y down, z forward, metres. A window
``(top, left, bottom, right)`` (bottom / right exclusive) is a rectangle of image pixels; a
rendered window holds image pixel ``(top + i, left + j)`` at ``[i, j]``; 0 = no surface.
"""

from __future__ import annotations

import math

import numpy as np
import torch
from scipy.spatial import cKDTree

from dttd.geometry import transform_points

__all__ = [
    "NEAR_M",
    "SPLAT_RADIUS_FACTOR",
    "empty_window",
    "point_normals",
    "render_depth",
    "splat_radius",
    "splat_windows",
    "union_windows",
]

#: Disk radius as a multiple of the points' median nearest-neighbour spacing. For points drawn
#: uniformly on a surface the spacing is ~0.47 / sqrt(density), so 2.5 x spacing puts ~4 disks
#: over every surface pixel (about 1 % of a uniformly sampled front surface left uncovered).
SPLAT_RADIUS_FACTOR = 2.5
#: Points closer to the camera plane than this (metres) are not drawn (a renderer's near plane).
NEAR_M = 1e-3
#: Largest disk drawn, pixels (a point a few millimetres from the camera would cover the image).
MAX_SPLAT_PX = 64
# Upper bound on the (point, pixel offset) pairs held at once.
_CHUNK = 2**22


def splat_radius(points, factor: float = SPLAT_RADIUS_FACTOR) -> float:
    """World radius (metres) of the disks that render ``points (M, 3)`` (object frame, metres):
    ``factor`` x their median nearest-neighbour distance. ``M >= 2``."""
    p = np.asarray(torch.as_tensor(points).detach().cpu().double().numpy(), dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 2:
        raise ValueError(f"points must be (M >= 2, 3), got {p.shape}")
    dist, _ = cKDTree(p).query(p, k=2)
    spacing = float(np.median(dist[:, 1]))
    if not spacing > 0:
        raise ValueError("points have no spacing (all equal)")
    return factor * spacing


def empty_window() -> tuple[int, int, int, int]:
    """The window of nothing: ``(0, 0, 0, 0)``."""
    return (0, 0, 0, 0)


def _camera_points(
    points: torch.Tensor, normals: torch.Tensor | None, R: torch.Tensor, t: torch.Tensor,
    K: torch.Tensor, radius: float,
) -> dict[str, torch.Tensor]:  # fmt: skip
    """One pose's points in the camera frame, those in front of the near plane only:
    ``X (m, 3)``, normals ``n (m, 3)`` (if given), projection ``u, v`` (pixels), and ``ru, rv``:
    half-axes (pixels) of a box that holds the projection of the point's disk."""
    X = transform_points(R, t, points)
    front = X[:, 2] > NEAR_M
    X = X[front]
    z = X[:, 2]
    out = {"X": X, "u": K[0, 0] * X[:, 0] / z + K[0, 2], "v": K[1, 1] * X[:, 1] / z + K[1, 2]}
    # A disk of radius r at depth z projects into |du| <= fx r / (z - r) (tilted or not).
    reach = radius / (z - radius).clamp(min=NEAR_M)
    out["ru"] = (K[0, 0].abs() * reach).clamp(max=MAX_SPLAT_PX)
    out["rv"] = (K[1, 1].abs() * reach).clamp(max=MAX_SPLAT_PX)
    if normals is not None:
        out["n"] = (normals @ R.transpose(-1, -2))[front]
    return out


def point_normals(points, neighbours: int = 12) -> np.ndarray:
    """``(M, 3)`` unit normals of ``points (M, 3)``: the direction of least spread of each
    point's ``neighbours`` nearest points (sign arbitrary; the renderer needs none)."""
    p = np.asarray(torch.as_tensor(points).detach().cpu().double().numpy(), dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) < 3:
        raise ValueError(f"points must be (M >= 3, 3), got {p.shape}")
    k = min(neighbours, len(p))
    _, idx = cKDTree(p).query(p, k=k)
    nb = p[idx] - p[idx].mean(axis=1, keepdims=True)  # (M, k, 3)
    _, _, vt = np.linalg.svd(nb, full_matrices=False)
    return vt[:, -1, :]


def splat_windows(
    points: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    K: torch.Tensor,
    radius: float,
    image_size: tuple[int, int],
) -> list[tuple[int, int, int, int]]:
    """The pixels the disks of ``points`` can touch under each pose, clipped to the image.

    Args:
        points: ``(M, 3)`` object frame, metres.
        R: ``(B, 3, 3)``; t: ``(B, 3)`` metres; K: ``(B, 3, 3)``.
        radius: disk radius, metres.
        image_size: ``(H, W)`` pixels.
    Returns:
        ``B`` windows ``(top, left, bottom, right)``; :func:`empty_window` where nothing is in
        view.
    """
    H, W = image_size
    out = []
    pts = points.to(R.device, R.dtype)
    for b in range(R.shape[0]):
        c = _camera_points(pts, None, R[b], t[b], K[b].to(R.dtype), radius)
        if c["u"].numel() == 0:
            out.append(empty_window())
            continue
        left = max(0, math.floor(float((c["u"] - c["ru"]).min())))
        right = min(W, math.ceil(float((c["u"] + c["ru"]).max())) + 1)
        top = max(0, math.floor(float((c["v"] - c["rv"]).min())))
        bottom = min(H, math.ceil(float((c["v"] + c["rv"]).max())) + 1)
        out.append((top, left, bottom, right) if top < bottom and left < right else empty_window())
    return out


def union_windows(*windows: tuple[int, int, int, int]) -> tuple[int, int, int, int]:
    """The smallest window holding every non-empty one of ``windows`` (empty if all are)."""
    full = [w for w in windows if w[2] > w[0] and w[3] > w[1]]
    if not full:
        return empty_window()
    return (
        min(w[0] for w in full),
        min(w[1] for w in full),
        max(w[2] for w in full),
        max(w[3] for w in full),
    )


def render_depth(
    points: torch.Tensor,
    R: torch.Tensor,
    t: torch.Tensor,
    K: torch.Tensor,
    radius: float,
    windows: list[tuple[int, int, int, int]],
    shape: tuple[int, int] | None = None,
    normals: torch.Tensor | None = None,
) -> torch.Tensor:
    """Z-buffered disk splats of ``points`` under each pose, in each pose's window.

    Each point ``X = R p + t`` is a disk of world radius ``r``: in the tangent plane of its
    normal (a surfel) when ``normals`` are given, facing the camera otherwise. A pixel's depth is
    where its ray (through the pixel centre) meets the disk, the nearest disk winning; a disk
    facing the camera is drawn at the point's depth on the pixels within ``fx r / z``,
    ``fy r / z`` of its projection. No disk spans more than :data:`MAX_SPLAT_PX` pixels.

    Args:
        points: ``(M, 3)`` object frame, metres.
        R: ``(B, 3, 3)``; t: ``(B, 3)`` metres; K: ``(B, 3, 3)``.
        radius: disk radius ``r``, metres (:func:`splat_radius`).
        windows: ``B`` windows ``(top, left, bottom, right)`` of image pixels to render.
        shape: ``(h, w)`` of the output (at least every window's size); default the largest
            window's. Pixels beyond a window stay 0.
        normals: ``(M, 3)`` unit normals of the points, object frame (:func:`point_normals`).
    Returns:
        ``(B, h, w)`` depth (z), metres, in ``R``'s dtype and device; 0 where no disk falls.
    """
    B = R.shape[0]
    if t.shape != (B, 3) or K.shape != (B, 3, 3) or len(windows) != B:
        raise ValueError(
            f"expected R (B,3,3), t (B,3), K (B,3,3) and B windows; got {tuple(R.shape)}, "
            f"{tuple(t.shape)}, {tuple(K.shape)}, {len(windows)} windows"
        )
    if normals is not None and normals.shape != points.shape:
        raise ValueError(f"normals {tuple(normals.shape)} do not match points {points.shape}")
    sizes = [(max(0, w[2] - w[0]), max(0, w[3] - w[1])) for w in windows]
    if shape is None:
        shape = (max([s[0] for s in sizes], default=0), max([s[1] for s in sizes], default=0))
    h, w = shape
    if any(s[0] > h or s[1] > w for s in sizes):
        raise ValueError(f"shape {shape} is smaller than a window ({sizes})")
    out = torch.zeros(B, h, w, dtype=R.dtype, device=R.device)
    pts = points.to(R.device, R.dtype)
    nrm = None if normals is None else normals.to(R.device, R.dtype)
    for b, (top, left, bottom, right) in enumerate(windows):
        if bottom <= top or right <= left:
            continue
        Kb = K[b].to(R.dtype)
        c = _camera_points(pts, nrm, R[b], t[b], Kb, radius)
        u, v, ru, rv = c["u"], c["v"], c["ru"], c["rv"]
        # Only the points whose disk reaches into the window.
        near = (u + ru >= left) & (u - ru < right) & (v + rv >= top) & (v - rv < bottom)
        c = {k: x[near] for k, x in c.items()}
        if c["u"].numel() == 0:
            continue
        zbuf = _splat(c, Kb, radius, (top, left, bottom, right))
        out[b, : bottom - top, : right - left] = zbuf.reshape(bottom - top, right - left)
    return out


def _splat(c: dict[str, torch.Tensor], K: torch.Tensor, radius: float, window) -> torch.Tensor:
    """The z-buffer ``(h * w,)`` of one pose's disks ``c`` (:func:`_camera_points`) in
    ``window``; 0 where none falls."""
    top, left, bottom, right = window
    device, dtype = c["X"].device, c["X"].dtype
    zbuf = torch.full(((bottom - top) * (right - left),), math.inf, dtype=dtype, device=device)
    spans = torch.maximum(c["ru"], c["rv"])
    order = torch.argsort(spans)  # similar disks together: each chunk tries its own offsets
    spans_sorted = spans[order].tolist()
    s = 0
    while s < len(spans_sorted):
        step = max(1, _CHUNK // (2 * math.ceil(spans_sorted[s]) + 1) ** 2)
        while True:  # the chunk's widest disk sets its offsets: keep step * offsets bounded
            reach = math.ceil(spans_sorted[min(s + step, len(spans_sorted)) - 1])
            if step == 1 or step * (2 * reach + 1) ** 2 <= _CHUNK:
                break
            step //= 2
        sl = order[s : s + step]
        s += step
        d = torch.arange(-reach, reach + 1, device=device)
        dv, du = (x.reshape(-1) for x in torch.meshgrid(d, d, indexing="ij"))  # (O,) offsets
        u, v, X = c["u"][sl], c["v"][sl], c["X"][sl]
        iu = u.round().long()[:, None] + du  # (m, O) candidate pixel columns / rows
        iv = v.round().long()[:, None] + dv
        keep = (iu >= left) & (iu < right) & (iv >= top) & (iv < bottom)
        pu, pv = iu.to(dtype), iv.to(dtype)
        if "n" not in c:  # a disk facing the camera, at the point's depth
            depth = X[:, 2, None].expand(pu.shape)
            # the facing disk's own half-axes, fx r / z (the box allows for a tilt)
            shrink = (X[:, 2, None] - radius).clamp(min=NEAR_M) / X[:, 2, None]
            ru, rv = c["ru"][sl, None] * shrink, c["rv"][sl, None] * shrink
            keep &= ((pu - u[:, None]) / ru) ** 2 + ((pv - v[:, None]) / rv) ** 2 <= 1.0
        else:  # the disk in the point's tangent plane, met by the pixel's ray z (dx, dy, 1)
            n = c["n"][sl]
            dx = (pu - K[0, 2]) / K[0, 0]
            dy = (pv - K[1, 2]) / K[1, 1]
            denom = n[:, 0, None] * dx + n[:, 1, None] * dy + n[:, 2, None]
            safe = torch.where(denom.abs() > 1e-9, denom, torch.ones_like(denom))
            depth = (n * X).sum(-1, keepdim=True) / safe
            gap = (depth * dx - X[:, 0, None]) ** 2 + (depth * dy - X[:, 1, None]) ** 2
            gap = gap + (depth - X[:, 2, None]) ** 2
            keep &= (denom.abs() > 1e-9) & (depth > NEAR_M) & (gap <= radius**2)
        flat = (iv - top) * (right - left) + (iu - left)
        zbuf.scatter_reduce_(0, flat[keep], depth[keep], reduce="amin")
    zbuf[~torch.isfinite(zbuf)] = 0.0
    return zbuf
