"""Procedural stand-ins for the 18 DTTD-Mobile objects: meshes, face-colour textures, CAD points.

Every object is a ``trimesh.Trimesh`` in its own frame (metres, centred on its bounding-box
centre) with per-face RGB colours that act as its texture. Objects that share a shape (the three
pocky boxes, the three expo markers) differ only by colour, as in the release. Meshes are built
from fixed per-object seeds, so the object set is identical for every dataset seed: a model trained
on one synthetic dataset can be evaluated on another.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

import numpy as np
import trimesh
from trimesh.visual import ColorVisuals

from dttd.symmetry import ContinuousSymmetry, ObjectInfo, Symmetries, object_diameter

__all__ = [
    "OBJECTS",
    "TEXTURE_STYLES",
    "ObjectSpec",
    "appearance_symmetries",
    "build_object_mesh",
    "object_family",
    "object_info",
    "sample_cad_points",
    "shape_symmetries",
]

MAX_EDGE_M = 0.01  # subdivide faces to this edge length so face colours can draw patterns
#: ``"repeating"``: prints that repeat around an object (both large faces of a box alike, a can's
#: marks three times around it), so several orientations look the same. ``"distinct"``: every
#: side printed differently (one logo per can and bottle; front, back, sides, top and bottom of a
#: box all differ), as on real packaging, so the colour image shows the orientation from most
#: viewpoints.
TEXTURE_STYLES = ("repeating", "distinct")


@dataclass(frozen=True)
class ObjectSpec:
    """One object: release id and name, shape family, size (metres) and colours (RGB 0..255).

    ``dims`` means (x, y, z) extents for boxes, (radius, height) for round shapes.
    ``colors`` is (base, accent, detail).
    """

    id: int
    name: str
    family: str  # box | can | marker | bottle | fruit
    shape: str  # box | cylinder | marker | bottle | mustard | apple | pear
    dims: tuple[float, ...]
    colors: tuple[tuple[int, int, int], ...]


_RED, _WHITE, _YELLOW = (200, 30, 35), (235, 235, 228), (245, 205, 40)
OBJECTS: dict[int, ObjectSpec] = {
    s.id: s
    for s in [
        ObjectSpec(1, "mac_cheese_modified", "box", "box", (0.095, 0.040, 0.185),
                   ((35, 85, 200), (245, 140, 30), _YELLOW)),
        ObjectSpec(2, "tomato_can_modified", "can", "cylinder", (0.033, 0.101),
                   (_RED, _WHITE, (190, 190, 195))),
        ObjectSpec(3, "tuna_can_modified", "can", "cylinder", (0.043, 0.034),
                   ((30, 60, 150), _YELLOW, (180, 180, 185))),
        ObjectSpec(4, "cereal_box_modified", "box", "box", (0.190, 0.065, 0.270),
                   ((240, 190, 30), (200, 40, 40), (60, 120, 40))),
        ObjectSpec(5, "clam_can_modified", "can", "cylinder", (0.038, 0.108),
                   ((230, 220, 190), (40, 80, 170), (185, 185, 190))),
        ObjectSpec(6, "spam_modified", "box", "box", (0.100, 0.055, 0.085),
                   ((30, 50, 130), _YELLOW, (210, 70, 60))),
        ObjectSpec(7, "cheezit_box_modified", "box", "box", (0.160, 0.060, 0.210),
                   ((215, 35, 30), (250, 215, 40), (40, 40, 40))),
        ObjectSpec(8, "mustard_modified", "bottle", "mustard", (0.048, 0.190),
                   ((245, 200, 20), (200, 40, 30), (240, 240, 230))),
        ObjectSpec(9, "pop_tarts_modified", "box", "box", (0.110, 0.060, 0.193),
                   ((60, 130, 210), (230, 100, 170), _WHITE)),
        ObjectSpec(10, "black_expo_marker", "marker", "marker", (0.0075, 0.135),
                   ((25, 25, 28), _WHITE, (50, 50, 55))),
        ObjectSpec(11, "blue_expo_marker", "marker", "marker", (0.0075, 0.135),
                   ((25, 60, 190), _WHITE, (40, 90, 220))),
        ObjectSpec(12, "pink_expo_marker", "marker", "marker", (0.0075, 0.135),
                   ((235, 90, 160), _WHITE, (245, 120, 185))),
        ObjectSpec(13, "itoen_green_tea", "bottle", "bottle", (0.033, 0.205),
                   ((180, 215, 170), (30, 120, 50), (20, 90, 40))),
        ObjectSpec(14, "apple", "fruit", "apple", (0.040, 0.075),
                   ((185, 25, 30), (120, 160, 40), (90, 60, 30))),
        ObjectSpec(15, "pear", "fruit", "pear", (0.034, 0.105),
                   ((185, 195, 60), (150, 160, 40), (100, 70, 30))),
        ObjectSpec(17, "pocky_pink_modified", "box", "box", (0.055, 0.022, 0.150),
                   ((240, 130, 175), (150, 90, 50), _WHITE)),
        ObjectSpec(18, "pocky_red_modified", "box", "box", (0.055, 0.022, 0.150),
                   ((205, 20, 35), (150, 90, 50), _WHITE)),
        ObjectSpec(19, "pocky_white_modified", "box", "box", (0.055, 0.022, 0.150),
                   ((238, 236, 230), (150, 90, 50), (205, 20, 35))),
    ]
}  # fmt: skip


def object_family(obj_id: int) -> str:
    """Shape family of an object id (``box``, ``can``, ``marker``, ``bottle``, ``fruit``)."""
    return OBJECTS[obj_id].family


def _revolved(profile: np.ndarray, sections: int = 40) -> trimesh.Trimesh:
    """Surface of revolution about z from a ``(n, 2)`` (radius, z) profile that starts and ends
    on the axis (radius 0), so the result is closed."""
    return trimesh.creation.revolve(profile, sections=sections)


def _profile(zs: np.ndarray, radii: np.ndarray) -> np.ndarray:
    radii = np.asarray(radii, dtype=float)
    radii[0] = radii[-1] = 0.0
    return np.stack([radii, zs], axis=1)


def _shape_mesh(spec: ObjectSpec) -> trimesh.Trimesh:
    """Untextured mesh of ``spec``'s shape, z up, not yet centred."""
    if spec.shape == "box":
        return trimesh.creation.box(extents=spec.dims)
    r, h = spec.dims
    if spec.shape == "cylinder":
        return trimesh.creation.cylinder(radius=r, height=h, sections=48)
    if spec.shape == "marker":
        # Barrel plus a slightly wider cap over its top quarter and a small clip stub.
        body = trimesh.creation.cylinder(radius=r, height=h * 0.75, sections=24)
        body.apply_translation([0, 0, -h * 0.125])
        cap = trimesh.creation.cylinder(radius=r * 1.12, height=h * 0.25, sections=24)
        cap.apply_translation([0, 0, h * 0.375])
        marker = trimesh.util.concatenate([body, cap])
        assert isinstance(marker, trimesh.Trimesh)  # a concatenation of Trimeshes
        return marker
    if spec.shape == "bottle":
        z = np.array([0, 0, 0.01, 0.62, 0.72, 0.84, 0.86, 0.97, 1.0, 1.0]) * h
        rad = np.array([0, 1, 1, 1, 0.75, 0.42, 0.45, 0.45, 0.45, 0]) * r
        return _revolved(_profile(z, rad))
    if spec.shape == "mustard":
        z = np.array([0, 0, 0.02, 0.70, 0.80, 0.84, 0.95, 1.0, 1.0]) * h
        rad = np.array([0, 0.95, 1, 1, 0.70, 0.40, 0.18, 0.08, 0]) * r
        m = _revolved(_profile(z, rad))
        m.apply_scale([1.0, 0.62, 1.0])  # flattened squeeze bottle
        return m
    if spec.shape == "apple":
        t = np.linspace(0, np.pi, 25)
        z = (1 - np.cos(t)) / 2 * h
        rad = np.sin(t) * r * (1 + 0.08 * np.sin(t) ** 2)
        rad[-3:] *= 0.6  # the dimple around the stem
        return _revolved(_profile(z, rad))
    if spec.shape == "pear":
        t = np.linspace(0, 1, 30)
        z = t * h
        # Wide bottom bulb, narrow neck near the top.
        rad = r * (np.sin(np.pi * t) ** 0.6) * (1.0 - 0.45 * np.clip((t - 0.35) / 0.65, 0, 1))
        return _revolved(_profile(z, rad))
    raise ValueError(f"object {spec.name}: unknown shape {spec.shape!r}")


def _face_colors(
    spec: ObjectSpec, mesh: trimesh.Trimesh, rng: np.random.Generator, style: str = "repeating"
) -> np.ndarray:
    """``(F, 4)`` uint8 face colours: a procedural label/print pattern per shape family, in one
    of the :data:`TEXTURE_STYLES`."""
    distinct = style == "distinct"
    base, accent, detail = (np.array(c, dtype=float) for c in spec.colors)
    c = mesh.triangles_center
    lo, hi = mesh.bounds
    rel = (c - lo) / np.maximum(hi - lo, 1e-9)  # (F, 3) in 0..1 of the bounding box
    col = np.tile(base, (len(c), 1))
    if spec.family == "box":
        band = (rel[:, 2] > 0.62) & (rel[:, 2] < 0.78)
        col[band] = accent
        # A logo ellipse on the two large faces and pseudo-text blocks below it.
        logo = ((rel[:, 0] - 0.5) / 0.32) ** 2 + ((rel[:, 2] - 0.42) / 0.16) ** 2 < 1
        col[logo] = detail
        cells = np.floor(rel[:, [0, 2]] * [9, 14]).astype(int)
        text_cells = rng.random((10, 15)) < 0.35
        text = text_cells[cells[:, 0], cells[:, 1]] & (rel[:, 2] < 0.22)
        col[text] = 0.35 * col[text] + 0.65 * detail
        if distinct:  # logo on the front (-y) only; back, sides, top and bottom all differ
            n = mesh.face_normals
            back = n[:, 1] > 0.9
            col[back & logo] = base
            col[back & (rel[:, 0] < 0.4) & (rel[:, 2] > 0.3) & (rel[:, 2] < 0.55)] = accent
            col[(n[:, 0] > 0.9) & (np.abs(rel[:, 1] - 0.5) < 0.15) & (rel[:, 2] < 0.6)] = detail
            col[n[:, 2] > 0.9] = accent
            col[n[:, 2] < -0.9] = 0.6 * base
    elif spec.family == "can":
        label = (rel[:, 2] > 0.08) & (rel[:, 2] < 0.92)
        col[~label] = detail  # metal lids and rims
        stripe = label & (rel[:, 2] > 0.45) & (rel[:, 2] < 0.60)
        col[stripe] = accent
        angle = np.arctan2(c[:, 1], c[:, 0])
        if distinct:  # one logo and one bar around the label; top lid and bottom differ
            col[label & (np.abs(angle) < 0.6) & (rel[:, 2] > 0.15) & (rel[:, 2] < 0.42)] = detail
            col[label & (angle > 2.0) & (angle < 2.35)] = accent
            col[rel[:, 2] < 0.08] = 0.55 * base
        else:
            col[label & (np.sin(3 * angle) > 0.85)] = 0.5 * (base + accent)
    elif spec.family == "marker":
        col[rel[:, 2] > 0.75] = detail  # cap
        label = (rel[:, 2] > 0.25) & (rel[:, 2] < 0.6) & (np.arctan2(c[:, 1], c[:, 0]) > 0)
        col[label] = accent
        col[rel[:, 2] < 0.03] = detail
    elif spec.family == "bottle":
        label = (rel[:, 2] > 0.2) & (rel[:, 2] < 0.6)
        col[label] = accent
        angle = np.arctan2(c[:, 1], c[:, 0])
        # distinct: the white print on the front only, not twice around the bottle
        col[label & ((np.abs(angle) < 0.5) if distinct else (np.sin(angle * 2) > 0.7))] = _WHITE
        col[rel[:, 2] > 0.86] = detail  # cap
    elif spec.family == "fruit":
        # Smooth two-tone blush plus speckles; a dark stem region at the top.
        blush = 0.5 + 0.5 * np.sin(3.0 * c[:, 0] / spec.dims[0] + 1.7 * c[:, 1] / spec.dims[0])
        col = (1 - blush[:, None] * 0.6) * base + blush[:, None] * 0.6 * accent
        speck = rng.random(len(c)) < 0.08
        col[speck] = 0.8 * col[speck] + 0.2 * 255
        col[rel[:, 2] > 0.95] = detail
    shade = 1.0 + rng.normal(0.0, 0.03, size=(len(c), 1))  # print/material grain
    rgb = np.clip(col * shade, 0, 255).astype(np.uint8)
    return np.concatenate([rgb, np.full((len(c), 1), 255, np.uint8)], axis=1)


@cache
def build_object_mesh(obj_id: int, texture_style: str = "repeating") -> trimesh.Trimesh:
    """Textured mesh of object ``obj_id`` (object frame, metres, centred on its bounds); the
    geometry does not depend on ``texture_style`` (one of :data:`TEXTURE_STYLES`).

    Cached per process; callers must copy before transforming it.
    """
    if obj_id not in OBJECTS:
        raise KeyError(f"unknown DTTD-Mobile object id {obj_id}; known: {sorted(OBJECTS)}")
    if texture_style not in TEXTURE_STYLES:
        raise ValueError(f"texture_style must be one of {TEXTURE_STYLES}, got {texture_style!r}")
    spec = OBJECTS[obj_id]
    if texture_style != "repeating":  # the default style's geometry, recoloured
        mesh = build_object_mesh(obj_id).copy()
    else:
        mesh = _shape_mesh(spec)
        v, f = trimesh.remesh.subdivide_to_size(mesh.vertices, mesh.faces, max_edge=MAX_EDGE_M)
        mesh = trimesh.Trimesh(v, f, process=True)
        mesh.apply_translation(-mesh.bounds.mean(axis=0))
    rng = np.random.default_rng(1000 + obj_id)  # fixed: the object set never depends on the seed
    assert isinstance(mesh.visual, ColorVisuals)  # a plain mesh's (or its copy's) colours
    mesh.visual.face_colors = _face_colors(spec, mesh, rng, texture_style)
    return mesh


def sample_cad_points(obj_id: int, count: int = 2600, seed: int = 0) -> np.ndarray:
    """``(count, 3)`` float64 points sampled uniformly on the object's surface (object frame, m)."""
    pts, _ = trimesh.sample.sample_surface(build_object_mesh(obj_id), count, seed=seed + obj_id)
    return np.asarray(pts, dtype=np.float64)


# --------------------------------------------------------------------------------------------
# Symmetries (dttd.symmetry). Objects are centred on their bounding box, and every symmetry axis
# of these shapes passes through that centre, so no offsets are needed.

_HALF_TURN = {axis: np.diag(d) for axis, d in (("x", [1, -1, -1]), ("y", [-1, 1, -1]),
                                                ("z", [-1, -1, 1]))}  # fmt: skip
_REVOLUTION_Z = ContinuousSymmetry((0.0, 0.0, 1.0))


def _turn_z(n: int) -> np.ndarray:
    a = 2 * np.pi / n
    return np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])


def shape_symmetries(obj_id: int) -> Symmetries:
    """What the geometry alone cannot tell apart. Boxes: the three half turns. Cans: revolution
    about z and the half turn that swaps lid and bottom. Markers: the same (the cap is 0.9 mm
    wider than the barrel, far below any depth noise). Apple: the same (only the small dimple at
    the stem differs). Tea bottle, pear: revolution about z. Mustard (a flattened bottle): the
    half turn about z. ``tests/data/test_synthetic_symmetries.py`` checks each against the mesh."""
    shape = OBJECTS[obj_id].shape
    if shape == "box":
        return Symmetries.of([_HALF_TURN["x"], _HALF_TURN["y"], _HALF_TURN["z"]])
    if shape in ("cylinder", "marker", "apple"):
        return Symmetries.of([_HALF_TURN["x"]], [_REVOLUTION_Z])
    if shape == "mustard":
        return Symmetries.of([_HALF_TURN["z"]])
    return Symmetries.of([], [_REVOLUTION_Z])  # bottle, pear


#: Share of the surface that may change colour under an appearance symmetry: speckles, seams and
#: fine print on less than this much of the surface do not tell orientations apart.
APPEARANCE_TOLERANCE = 0.07


def appearance_symmetries(obj_id: int, texture_style: str = "repeating") -> Symmetries:
    """What no image can tell apart: the shape symmetries under which the print keeps its
    colour (within 40/255 per channel) on all but :data:`APPEARANCE_TOLERANCE` of the surface
    (``tests/data/test_synthetic_symmetries.py`` checks every one against the mesh colours).

    Both styles: the pear's revolution (its blush is faint; only speckles change). ``"repeating"``
    prints add the cans' third of a turn about z (their marks repeat three times) and the
    bottles' half turn about z (the print repeats twice). Boxes have none in either style: the
    pseudo-text tells their two large faces apart on 9-20 % of the surface.
    """
    if texture_style not in TEXTURE_STYLES:
        raise ValueError(f"texture_style must be one of {TEXTURE_STYLES}, got {texture_style!r}")
    spec = OBJECTS[obj_id]
    if spec.shape == "pear":
        return Symmetries.of([], [_REVOLUTION_Z])
    if texture_style == "distinct":
        return Symmetries()
    if spec.family == "bottle":
        return Symmetries.of([_HALF_TURN["z"]])
    if spec.family == "can":
        return Symmetries.of([_turn_z(3)])
    return Symmetries()


def object_info(obj_id: int, texture_style: str = "repeating") -> ObjectInfo:
    """Diameter (of the mesh), both symmetry sets and the shape family of ``obj_id``."""
    return ObjectInfo(
        diameter=object_diameter(build_object_mesh(obj_id).vertices),
        appearance=appearance_symmetries(obj_id, texture_style),
        shape=shape_symmetries(obj_id),
        family=OBJECTS[obj_id].family,
    )
