"""The synthetic objects' declared symmetries hold on their meshes, and nothing more is declared.

Shape symmetries are checked on the surface (fresh samples moved by each transform land on a dense
sampling of the mesh), appearance symmetries on the colours (the share of the surface whose colour
changes stays under APPEARANCE_TOLERANCE), and a few candidates that must NOT be symmetries are
checked to fail (so a test passing by a loose tolerance would show).
"""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from dttd.data.synthetic.objects import (
    APPEARANCE_TOLERANCE,
    OBJECTS,
    TEXTURE_STYLES,
    appearance_symmetries,
    build_object_mesh,
    sample_cad_points,
    shape_symmetries,
)
from dttd.symmetry import axis_angle_matrix, estimate_shape_symmetries, symmetry_transforms

HALF_Z = axis_angle_matrix([0, 0, 1], np.pi)
QUARTER_Z = axis_angle_matrix([0, 0, 1], np.pi / 2)
HALF_X = axis_angle_matrix([1, 0, 0], np.pi)


def _surface_residual(obj_id: int, R: np.ndarray) -> float:
    """95th percentile distance (m) from moved surface samples to the surface (dense samples)."""
    mesh = build_object_mesh(obj_id)
    dense = cKDTree(trimesh.sample.sample_surface(mesh, 80000, seed=1)[0])
    fresh = trimesh.sample.sample_surface(mesh, 3000, seed=2)[0]
    return float(np.quantile(dense.query(fresh @ R.T)[0], 0.95))


def _colour_change(obj_id: int, style: str, R: np.ndarray) -> float:
    """Share of the surface whose colour changes by more than 40/255 in a channel under R."""
    mesh = build_object_mesh(obj_id, style)
    pts, faces = trimesh.sample.sample_surface(mesh, 20000, seed=1)
    colours = mesh.visual.face_colors[faces, :3].astype(float)
    _, j = cKDTree(pts).query(pts @ R.T)
    return float(np.mean(np.abs(colours[j] - colours).max(axis=1) > 40))


@pytest.mark.parametrize("obj_id", sorted(OBJECTS))
def test_declared_shape_symmetries_map_the_surface_onto_itself(obj_id):
    # 2.5 % of the diameter: the markers' cap (0.9 mm wider than the barrel) is the largest
    # deviation a declared symmetry has.
    diameter = np.linalg.norm(build_object_mesh(obj_id).extents)
    for T in symmetry_transforms(shape_symmetries(obj_id), steps=6)[1:]:
        assert _surface_residual(obj_id, T[:3, :3]) < 0.003 + 0.025 * diameter, T


@pytest.mark.parametrize(
    "obj_id, R",
    [(1, QUARTER_Z), (4, QUARTER_Z), (8, HALF_X), (13, HALF_X), (15, HALF_X), (8, QUARTER_Z)],
    ids=["box-quarter", "cereal-quarter", "mustard-flip", "tea-flip", "pear-flip",
         "mustard-quarter"],
)  # fmt: skip
def test_undeclared_turns_are_not_shape_symmetries(obj_id, R):
    assert _surface_residual(obj_id, R) > 0.006


@pytest.mark.parametrize("style", TEXTURE_STYLES)
@pytest.mark.parametrize("obj_id", sorted(OBJECTS))
def test_declared_appearance_symmetries_keep_the_print(obj_id, style):
    sym = appearance_symmetries(obj_id, style)
    shape = symmetry_transforms(shape_symmetries(obj_id), steps=24)
    for T in symmetry_transforms(sym, steps=8)[1:]:
        assert _colour_change(obj_id, style, T[:3, :3]) < APPEARANCE_TOLERANCE
        # an appearance symmetry is a shape symmetry
        assert min(np.abs(T[:3, :3] - S[:3, :3]).max() for S in shape) < 1e-6


@pytest.mark.parametrize(
    "obj_id, style, R",
    [(1, "distinct", HALF_Z), (1, "repeating", HALF_Z), (2, "distinct", HALF_Z),
     (13, "distinct", HALF_Z), (14, "distinct", HALF_Z), (10, "distinct", HALF_Z)],
    ids=["box-distinct", "box-repeating", "can-distinct", "tea-distinct", "apple", "marker"],
)  # fmt: skip
def test_prints_that_tell_orientations_apart_are_not_appearance_symmetric(obj_id, style, R):
    assert _colour_change(obj_id, style, R) > APPEARANCE_TOLERANCE


@pytest.mark.parametrize("obj_id", [1, 2, 4, 8, 13, 15, 17])
def test_estimator_recovers_the_declared_shape_symmetries(obj_id):
    """The fallback for releases without models_info.json, on the objects' own CAD points."""
    # 360 steps per turn: flips about in-plane axes found at another angle still match within 1
    est = symmetry_transforms(estimate_shape_symmetries(sample_cad_points(obj_id)), steps=360)
    declared = symmetry_transforms(shape_symmetries(obj_id), steps=360)
    assert len(est) == len(declared)
    traces = np.einsum("aij,bij->ab", declared[:, :3, :3], est[:, :3, :3])  # trace(D^T E)
    angles = np.degrees(np.arccos(np.clip((traces - 1) / 2, -1, 1)))
    assert angles.min(axis=1).max() < 2.0
