"""iPhone-LiDAR noise model: what the ARKit depth map does to a clean rendered depth.

The ARKit depth map is 256x192, densified from a sparse dot pattern, and nearest-upsampled to the
colour image with a small misalignment. DTTD-Mobile's large depth errors (docs/REFERENCE.md, depth-ADD)
come mostly from that: mask pixels near object edges, and most pixels of a thin object, carry the
depth of the background behind them. The model, in order (all on the low-resolution grid):

1. **low resolution**: point-sample the clean depth on a coarse grid (256x192 at strength >= 1;
   the grid interpolates geometrically from the image size at strength 0 to 256x192 at 1),
   shifted by a sub-pixel **misalignment**;
2. **edge bleed**: foreground pixels within ``edge_bleed_px`` of an occlusion edge take the
   background's depth (one-sided, long-tailed error), a fraction as fg/bg **flying** mixtures;
3. **thin structures**: pixels with background on both sides within ``thin_px`` are lost;
4. **depth noise**: Gaussian, std growing with distance;
5. **holes**: dropouts, more at edges and on dark, grazing or specular surfaces;
6. **confidence**: uint8 0..2 like ARKit, low at edges, holes, flying pixels and dark surfaces;

then nearest-neighbour up-sampling to the image size. ``strength`` scales every part (0 = clean
depth exactly; 1 = DTTD-Mobile-like); setting a part's magnitude to 0 disables it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np

__all__ = ["LidarNoiseConfig", "LidarNoiseResult", "apply_lidar_noise", "depth_add"]


@dataclass
class LidarNoiseConfig:
    """Noise-model settings. Pixel widths are in LiDAR (256x192-grid) pixels; each magnitude is
    multiplied by ``strength``."""

    strength: float = 1.0
    low_res: bool = True  # sample on the coarse LiDAR grid (False: stay at image resolution)
    low_res_width: int = 256
    low_res_height: int = 192
    misalignment_px: float = 0.75  # max |x|, |y| grid shift vs. the image at strength 1
    edge_bleed_px: float = 2.0  # background bleeds this far into the foreground at strength 1
    edge_bleed_prob: float = 0.9  # probability of bleeding inside that band
    edge_jump_m: float = 0.03  # depth step that counts as an occlusion edge
    flying_fraction: float = 0.35  # share of bled pixels that get a fg/bg mixture, not bg
    thin_px: float = 3.0  # structures narrower than 2x this (background both sides) are lost
    thin_prob: float = 0.9
    noise_std_m: float = 0.012  # Gaussian depth noise std at 1 m, strength 1
    noise_depth_power: float = 1.5  # std ~ (z / 1 m) ** power
    hole_prob: float = 0.005  # base dropout probability per grid pixel
    hole_edge_prob: float = 0.15  # extra dropout next to depth edges (both sides)
    hole_dark_prob: float = 0.1  # extra dropout x (1 - albedo)^2
    hole_grazing_prob: float = 0.1  # extra dropout x (1 - |cos incidence|)^2
    hole_specular_prob: float = 0.0  # extra dropout x gloss x (1 - |cos incidence|)
    confidence: bool = True  # False: confidence map all 2

    def __post_init__(self) -> None:
        if self.strength < 0:
            raise ValueError(f"LidarNoiseConfig.strength must be >= 0, got {self.strength}")
        if self.low_res_width < 1 or self.low_res_height < 1:
            raise ValueError("LidarNoiseConfig: low_res_width/height must be positive")


@dataclass
class LidarNoiseResult:
    depth: np.ndarray  # (H, W) float32 metres, 0 = hole
    confidence: np.ndarray  # (H, W) uint8 0..2
    corrupted: np.ndarray  # (H, W) bool: bled, flying or thin-lost pixels (diagnostics)


def depth_add(depth: np.ndarray, depth_clean: np.ndarray, mask: np.ndarray) -> float:
    """depth-ADD of one object in one frame (docs/REFERENCE.md section 2), metres.

    Mean of ``|depth - depth_clean|`` over pixels of ``mask`` where both depths are > 0;
    NaN when there is no such pixel. All arrays ``(H, W)``; depths in metres.
    """
    depth = np.asarray(depth, dtype=np.float64)
    depth_clean = np.asarray(depth_clean, dtype=np.float64)
    valid = np.asarray(mask, dtype=bool) & (depth > 0) & (depth_clean > 0)
    if not valid.any():
        return float("nan")
    return float(np.abs(depth[valid] - depth_clean[valid]).mean())


def _grid_geometry(cfg: LidarNoiseConfig, W: int) -> tuple[float, float]:
    """(f, g): image pixels per grid pixel and grid pixels per LiDAR pixel.

    The grid coarsens geometrically from the image (f = 1 at strength 0) to the LiDAR grid at
    strength 1, so depth-ADD grows smoothly with strength; never finer than the image.
    """
    lidar_ratio = W / cfg.low_res_width  # image px per LiDAR px
    f = max(1.0, lidar_ratio ** min(cfg.strength, 1.0)) if cfg.low_res else 1.0
    return f, lidar_ratio / f


def _sample_indices(n_img: int, f: float, shift: float) -> tuple[np.ndarray, np.ndarray]:
    """Image indices each grid cell samples (centre + shift) and the grid cell of each image
    pixel (nearest-neighbour up-sampling), along one axis."""
    n_grid = math.ceil(n_img / f - 1e-9)
    centres = (np.arange(n_grid) + 0.5 + shift) * f - 0.5
    sample = np.clip(np.round(centres), 0, n_img - 1).astype(np.int64)
    cell = np.minimum(((np.arange(n_img) + 0.5) / f).astype(np.int64), n_grid - 1)
    return sample, cell


def _max_filter(img: np.ndarray, size_x: int, size_y: int, anchor=(-1, -1)) -> np.ndarray:
    kernel = np.ones((size_y, size_x), np.uint8)
    return cv2.dilate(img, kernel, anchor=anchor, borderType=cv2.BORDER_REPLICATE)


def _edge_distance(depth: np.ndarray, jump: float, max_r: int) -> tuple[np.ndarray, np.ndarray]:
    """Chebyshev distance (grid px, 1..max_r; 0 = none within max_r) from each pixel to a pixel
    at least ``jump`` metres farther, and that farther (background) depth."""
    dist = np.zeros(depth.shape, np.int32)
    background = np.zeros_like(depth)
    grown = depth
    for r in range(1, max_r + 1):
        grown = _max_filter(grown, 3, 3)
        new = (dist == 0) & (depth > 0) & (grown - depth > jump)
        dist[new] = r
        background[new] = grown[new]
    return dist, background


def _thin_lost(depth: np.ndarray, jump: float, width: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixels with farther surfaces on both sides (left/right or up/down) within ``width`` grid
    px, i.e. structures narrower than about 2 x width; and the mean of the two far depths."""
    thin = np.zeros(depth.shape, bool)
    far = np.zeros_like(depth)
    k = width + 1
    for horizontal in (True, False):
        sx, sy = (k, 1) if horizontal else (1, k)
        first = _max_filter(depth, sx, sy, anchor=(k - 1, 0) if horizontal else (0, k - 1))
        second = _max_filter(depth, sx, sy, anchor=(0, 0))
        both = (first - depth > jump) & (second - depth > jump) & (depth > 0) & ~thin
        thin |= both
        far[both] = 0.5 * (first[both] + second[both])
    return thin, far


def apply_lidar_noise(
    depth_clean: np.ndarray,
    cfg: LidarNoiseConfig,
    rng: np.random.Generator,
    *,
    albedo: np.ndarray | None = None,
    cos_incidence: np.ndarray | None = None,
    gloss: np.ndarray | None = None,
) -> LidarNoiseResult:
    """Degrade a clean ``(H, W)`` depth (metres, 0 = none) like an iPhone LiDAR depth map.

    Args:
        albedo: optional ``(H, W)`` surface brightness 0..1 (dark surfaces drop out more).
        cos_incidence: optional ``(H, W)`` |cos| of the view angle (grazing surfaces drop out).
        gloss: optional ``(H, W)`` specularity 0..1 (shiny surfaces reflect the pulse away
            unless they face the sensor; needs ``cos_incidence``).
    Returns:
        noisy depth, confidence and the corrupted-pixel mask, all ``(H, W)`` at the input size.
    """
    depth_clean = np.asarray(depth_clean, dtype=np.float32)
    H, W = depth_clean.shape
    s = float(cfg.strength)
    f, g = _grid_geometry(cfg, W)
    shift = rng.uniform(-1.0, 1.0, size=2) * cfg.misalignment_px * s * g  # grid px
    sx, cx = _sample_indices(W, f, float(shift[0]))
    sy, cy = _sample_indices(H, f, float(shift[1]))
    grid = depth_clean[np.ix_(sy, sx)]
    valid = grid > 0
    out = grid.copy()
    corrupted = np.zeros(grid.shape, bool)
    flying = np.zeros(grid.shape, bool)

    bleed_w = cfg.edge_bleed_px * s * g
    if bleed_w > 0 and cfg.edge_bleed_prob > 0:
        max_r = min(math.ceil(bleed_w), 16)
        dist, background = _edge_distance(grid, cfg.edge_jump_m, max_r)
        # Full probability inside the band, a linear ramp over its last (fractional) pixel.
        p = cfg.edge_bleed_prob * np.clip(bleed_w - dist + 1.0, 0.0, 1.0) * (dist > 0)
        bled = rng.random(grid.shape) < p
        mix = bled & (rng.random(grid.shape) < cfg.flying_fraction)
        u = rng.uniform(0.2, 1.0, size=grid.shape).astype(np.float32)
        out = np.where(bled, background, out)
        out = np.where(mix, grid + u * (background - grid), out)
        corrupted |= bled
        flying |= mix

    thin_w = round(cfg.thin_px * s * g)
    if thin_w > 0 and cfg.thin_prob > 0:
        thin, far = _thin_lost(grid, cfg.edge_jump_m, thin_w)
        lost = thin & ~corrupted & (rng.random(grid.shape) < cfg.thin_prob)
        out = np.where(lost, far, out)
        corrupted |= lost

    std = cfg.noise_std_m * s * np.maximum(out, 0.0) ** cfg.noise_depth_power
    if cfg.noise_std_m > 0 and s > 0:
        out = out + rng.normal(size=grid.shape).astype(np.float32) * std

    near_edge = _max_filter(grid, 3, 3) - _min_filter_valid(grid) > cfg.edge_jump_m
    if s > 0:
        p_hole = np.full(grid.shape, cfg.hole_prob, np.float32) + cfg.hole_edge_prob * near_edge
        if albedo is not None:
            p_hole += cfg.hole_dark_prob * (1.0 - albedo[np.ix_(sy, sx)]) ** 2
        if cos_incidence is not None:
            oblique = 1.0 - cos_incidence[np.ix_(sy, sx)]
            p_hole += cfg.hole_grazing_prob * oblique**2
            if gloss is not None and cfg.hole_specular_prob > 0:
                p_hole += cfg.hole_specular_prob * gloss[np.ix_(sy, sx)] * oblique
        holes = rng.random(grid.shape) < np.clip(p_hole * s, 0.0, 1.0)
        out[holes] = 0.0
    out[~valid | (out < 0)] = 0.0

    conf = np.full(grid.shape, 2, np.uint8)
    if cfg.confidence:
        # Observable cues first (depth discontinuities of the measured map), then the return's
        # own quality: mixed returns and dropouts are flagged low, bled ones medium.
        # A step counts as an edge when it exceeds what the depth noise alone would produce.
        jump = cfg.edge_jump_m + 4.0 * std
        edge3 = _max_filter(out, 3, 3) - _min_filter_valid(out) > jump
        edge5 = _max_filter(out, 5, 5) - _min_filter_valid(out, 5) > jump
        conf[edge5 | corrupted] = 1
        conf[edge3 | flying | (out <= 0)] = 0
        if albedo is not None:
            dark = albedo[np.ix_(sy, sx)] < 0.12
            conf[dark] = np.minimum(conf[dark], 1)

    up = np.ix_(cy, cx)  # nearest-neighbour up-sampling back to the image
    return LidarNoiseResult(
        depth=out[up].astype(np.float32), confidence=conf[up], corrupted=corrupted[up]
    )


def _min_filter_valid(depth: np.ndarray, size: int = 3) -> np.ndarray:
    """Min filter that ignores holes (0): holes count as +inf."""
    filled = np.where(depth > 0, depth, np.float32(1e6)).astype(np.float32)
    kernel = np.ones((size, size), np.uint8)
    m = cv2.erode(filled, kernel, borderType=cv2.BORDER_REPLICATE)
    return np.where(m >= 1e6, depth, m)
