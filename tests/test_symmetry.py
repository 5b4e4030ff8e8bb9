"""dttd.symmetry: transform sets, models_info.json round trips and the shape-symmetry estimator."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import trimesh

from dttd.symmetry import (
    ContinuousSymmetry,
    ObjectInfo,
    Symmetries,
    SymmetryError,
    axis_angle_matrix,
    continuous_steps,
    estimate_shape_symmetries,
    object_diameter,
    read_models_info,
    symmetry_transforms,
    write_models_info,
)


def _angle_deg(A, B):
    return math.degrees(math.acos(np.clip((np.trace(A.T @ B) - 1) / 2, -1, 1)))


def _covers(A: np.ndarray, B: np.ndarray, tol_deg: float) -> bool:
    """Every rotation of A is within tol of one of B."""
    return all(min(_angle_deg(a[:3, :3], b[:3, :3]) for b in B) < tol_deg for a in A)


def test_discrete_generators_are_closed_into_a_group():
    half = {ax: axis_angle_matrix(v, math.pi) for ax, v in zip("xyz", np.eye(3))}
    T = symmetry_transforms(Symmetries.of([half["x"], half["y"]]))  # z follows
    assert len(T) == 4
    np.testing.assert_allclose(T[0], np.eye(4))
    assert _covers(np.stack([np.pad(half["z"], (0, 1))]), T, 1e-6) or any(
        np.allclose(t[:3, :3], half["z"]) for t in T
    )
    for a in T:  # closed under composition
        for b in T:
            assert any(np.allclose(a @ b, c, atol=1e-9) for c in T)


def test_continuous_symmetry_uses_bop_steps_and_composes_with_discrete():
    sym = Symmetries.of([axis_angle_matrix([1, 0, 0], math.pi)], [ContinuousSymmetry((0, 0, 1))])
    T = symmetry_transforms(sym)
    assert continuous_steps() == 315  # ceil(pi / 0.01)
    assert len(T) == 2 * 315
    T12 = symmetry_transforms(sym, steps=12)
    assert len(T12) == 24
    # Every element keeps the z axis as a line (revolution or flip of it).
    for t in T12:
        assert abs(abs(t[2, 2]) - 1) < 1e-9


def test_continuous_symmetry_with_offset_fixes_its_axis_line():
    c = ContinuousSymmetry((0, 0, 1), (0.1, -0.05, 0.0))
    T = c.transform(1.234)
    p = np.array([0.1, -0.05, 0.7, 1.0])  # a point on the axis line
    np.testing.assert_allclose(T @ p, p, atol=1e-12)


def test_an_infinite_discrete_set_is_refused():
    odd = axis_angle_matrix([0, 0, 1], 1.0)  # one radian: no finite group
    with pytest.raises(SymmetryError, match="not a finite symmetry group"):
        symmetry_transforms(Symmetries.of([odd]))


def test_models_info_round_trip_in_bop_units(tmp_path):
    flip = np.eye(4)
    flip[:3, :3] = axis_angle_matrix([1, 0, 0], math.pi)
    flip[:3, 3] = [0.0, 0.01, 0.0]  # metres in memory, mm on disk
    info = ObjectInfo(
        diameter=0.123,
        appearance=Symmetries.of([flip]),
        shape=Symmetries.of([flip], [ContinuousSymmetry((0, 0, 1), (0.0, 0.005, 0.0))]),
        family="can",
    )
    pts = np.random.default_rng(0).normal(size=(50, 3)) * 0.03
    path = write_models_info(tmp_path / "models_info.json", {7: info}, {7: pts})
    raw = json.loads(path.read_text())["7"]
    assert raw["diameter"] == pytest.approx(123.0)
    assert raw["symmetries_discrete"][0][7] == pytest.approx(10.0)  # t_y in mm
    assert raw["shape_symmetries_continuous"][0]["offset"][1] == pytest.approx(5.0)
    assert raw["min_x"] == pytest.approx(pts[:, 0].min() * 1000)
    back = read_models_info(path)[7]
    assert back.diameter == pytest.approx(0.123)
    assert back.family == "can"
    np.testing.assert_allclose(back.appearance.discrete_matrices()[0], flip, atol=1e-9)
    assert back.shape.continuous[0].offset == pytest.approx((0.0, 0.005, 0.0))


def test_models_info_lists_the_whole_discrete_group_as_bop_tools_read_it(tmp_path):
    """bop_toolkit takes ``symmetries_discrete`` as listed, so a generator alone (a third of a
    turn) would lose the group's other element there."""
    third = np.eye(4)
    third[:3, :3] = axis_angle_matrix([0, 0, 1], 2 * math.pi / 3)
    info = ObjectInfo(diameter=0.1, appearance=Symmetries.of([third]), shape=Symmetries.of([third]))
    path = write_models_info(tmp_path / "models_info.json", {1: info}, {1: np.eye(3) * 0.05})
    raw = json.loads(path.read_text())["1"]
    listed = [np.asarray(T).reshape(4, 4) for T in raw["symmetries_discrete"]]
    assert len(listed) == 2  # the two non-identity turns
    np.testing.assert_allclose(listed[0] @ listed[0], listed[1], atol=1e-6)
    back = read_models_info(path)[1]
    assert len(symmetry_transforms(back.appearance)) == 3  # read back: the same group


def test_plain_bop_file_shape_defaults_to_appearance(tmp_path):
    path = tmp_path / "models_info.json"
    path.write_text(json.dumps({"1": {"diameter": 100.0, "symmetries_continuous": [
        {"axis": [0, 0, 1], "offset": [0, 0, 0]}]}, "2": {"diameter": 50.0}}))  # fmt: skip
    infos = read_models_info(path)
    assert infos[1].shape == infos[1].appearance and not infos[1].shape.trivial
    assert infos[2].appearance.trivial and infos[2].shape.trivial


@pytest.mark.parametrize(
    "content, message",
    [
        ("{", "unreadable"),
        ('{"1": {"size_x": 3}}', "missing 'diameter'"),
        ('{"a": {"diameter": 3}}', "integer object ids"),
        ('{"1": {"diameter": -3}}', "positive"),
        ('{"1": {"diameter": 3, "symmetries_discrete": [[1, 0, 0]]}}', "16 numbers"),
        (
            '{"1": {"diameter": 3, "symmetries_discrete": [[2,0,0,0, 0,1,0,0, 0,0,1,0, 0,0,0,1]]}}',
            "no rotation",
        ),
        ('{"1": {"diameter": 3, "symmetries_continuous": [{"axis": [0, 0, 0]}]}}', "non-zero"),
    ],
)
def test_bad_models_info_names_file_and_entry(tmp_path, content, message):
    path = tmp_path / "models_info.json"
    path.write_text(content)
    with pytest.raises(SymmetryError, match=message) as err:
        read_models_info(path)
    assert str(path) in str(err.value)


def _surface(mesh: trimesh.Trimesh, n: int = 2600) -> np.ndarray:
    pts, _ = trimesh.sample.sample_surface(mesh, n, seed=3)
    return np.asarray(pts)


@pytest.mark.parametrize(
    "mesh, expect",
    [
        (trimesh.creation.box(extents=(0.2, 0.07, 0.28)), (3, 0)),  # three half turns
        (trimesh.creation.cylinder(radius=0.04, height=0.11, sections=64), (1, 1)),
        (trimesh.creation.cone(radius=0.04, height=0.12, sections=64), (0, 1)),
    ],
    ids=["box", "cylinder", "cone"],
)
def test_estimator_finds_the_symmetries_of_simple_shapes(mesh, expect):
    rot = axis_angle_matrix([0.3, -0.5, 0.8], 0.7)  # not axis-aligned in its own frame
    mesh = mesh.copy()
    mesh.apply_transform(np.block([[rot, np.array([[0.01], [0.02], [-0.03]])], [0, 0, 0, 1]]))
    sym = estimate_shape_symmetries(_surface(mesh))
    assert (len(sym.discrete), len(sym.continuous)) == expect
    # Each found transform maps the true surface onto itself (fresh samples against a dense
    # sampling of the surface, 1-2 mm apart).
    from scipy.spatial import cKDTree

    dense = cKDTree(_surface(mesh, 60000))
    fresh = _surface(mesh, 4000)
    for T in symmetry_transforms(sym, 12):
        d, _ = dense.query(fresh @ T[:3, :3].T + T[:3, 3])
        assert np.quantile(d, 0.95) < 0.004, T


def test_estimator_finds_nothing_on_an_asymmetric_shape():
    mesh = trimesh.creation.box(extents=(0.2, 0.07, 0.28))
    wedge = trimesh.creation.box(extents=(0.05, 0.05, 0.05))
    wedge.apply_translation([0.08, 0.0, 0.12])
    mesh = trimesh.util.concatenate([mesh, wedge])
    assert estimate_shape_symmetries(_surface(mesh)).trivial


def test_object_diameter_of_a_box():
    mesh = trimesh.creation.box(extents=(0.3, 0.4, 1.2))
    assert object_diameter(mesh.vertices) == pytest.approx(1.3)
