"""Object symmetries (BOP form), their expansion into transform sets, ``models_info.json``, and a
fallback that finds an object's shape symmetries from its CAD points.

A symmetry ``S = [S_R | S_t]`` (object frame, metres) maps the object onto itself: ``S x`` lies on
the object for every surface point ``x``. Poses ``(R, t)`` and ``(R S_R, R S_t + t)`` then look
alike, so every error that is "symmetry-aware" is the minimum over the object's symmetry set.

Each object carries two sets:

* **appearance** symmetries: what no observation can tell apart (shape *and* texture map onto
  themselves). These are the BOP ``symmetries_discrete`` / ``symmetries_continuous`` keys, what
  ADD-S / MSSD / the symmetry-aware rotation error forgive.
* **shape** symmetries: what the geometry alone cannot tell apart (a superset: a printed box is
  shape-symmetric under a half turn, but its print is not). They are written under the project's
  own keys ``shape_symmetries_discrete`` / ``shape_symmetries_continuous`` and used by the
  symmetry-aware training warm-up and by the "shape-aware" rotation error (what geometry alone can
  give).

A BOP ``models_info.json`` without the ``shape_*`` keys gets shape = appearance. A dataset without
any ``models_info.json`` gets its shape symmetries estimated from its CAD points
(:func:`estimate_shape_symmetries`).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch

from dttd.utils.io import atomic_write_text

__all__ = [
    "BOP_CONTINUOUS_STEP",
    "ContinuousSymmetry",
    "ObjectInfo",
    "Symmetries",
    "SymmetryError",
    "axis_angle_matrix",
    "estimate_shape_symmetries",
    "object_diameter",
    "object_info_from_points",
    "read_models_info",
    "shape_symmetry_table",
    "symmetry_transforms",
    "write_models_info",
]

#: BOP's discretisation of continuous symmetries: ``ceil(pi / 0.01)`` steps per full turn
#: (``max_sym_disc_step = 0.01``), i.e. about 1.14 degrees.
BOP_CONTINUOUS_STEP = 0.01
#: Largest closed set of discrete symmetries accepted (a finite group; the octahedral one has 24).
_MAX_DISCRETE = 256


class SymmetryError(ValueError):
    """A symmetry description that cannot be used (names the file and the entry)."""


def axis_angle_matrix(axis: Sequence[float], angle: float) -> np.ndarray:
    """``(3, 3)`` rotation by ``angle`` radians about ``axis`` (normalised here), Rodrigues."""
    a = np.asarray(axis, dtype=np.float64)
    a = a / np.linalg.norm(a)
    K = np.array([[0.0, -a[2], a[1]], [a[2], 0.0, -a[0]], [-a[1], a[0], 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


@dataclass(frozen=True)
class ContinuousSymmetry:
    """Revolution about the line through ``offset`` (metres) along unit ``axis``."""

    axis: tuple[float, float, float]
    offset: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def transform(self, angle: float) -> np.ndarray:
        """``(4, 4)`` rotation by ``angle`` radians about this line."""
        R = axis_angle_matrix(self.axis, angle)
        o = np.asarray(self.offset, dtype=np.float64)
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = o - R @ o
        return T


@dataclass(frozen=True)
class Symmetries:
    """Generators of a symmetry set: discrete ``(4, 4)`` transforms (identity not listed) and
    continuous revolutions. Translations are metres. ``Symmetries()`` = no symmetry."""

    discrete: tuple[tuple[float, ...], ...] = ()  # each a row-major 4x4 (16 floats)
    continuous: tuple[ContinuousSymmetry, ...] = ()

    @staticmethod
    def of(
        discrete: Sequence[np.ndarray] = (), continuous: Sequence[ContinuousSymmetry] = ()
    ) -> Symmetries:
        """From ``(4, 4)`` arrays (or ``(3, 3)`` rotations about the origin) and revolutions."""
        mats = []
        for T in discrete:
            T = np.asarray(T, dtype=np.float64)
            if T.shape == (3, 3):
                T = np.block([[T, np.zeros((3, 1))], [np.zeros((1, 3)), np.ones((1, 1))]])
            mats.append(tuple(float(x) for x in T.reshape(-1)))
        return Symmetries(tuple(mats), tuple(continuous))

    @property
    def trivial(self) -> bool:
        """True when the only symmetry is the identity."""
        return not self.discrete and not self.continuous

    def discrete_matrices(self) -> list[np.ndarray]:
        return [np.asarray(d, dtype=np.float64).reshape(4, 4) for d in self.discrete]


def _discrete_group(generators: Sequence[np.ndarray]) -> list[np.ndarray]:
    """The closure of ``generators`` (4x4) under composition, identity first."""
    group = [np.eye(4)]
    frontier = [np.eye(4)]
    while frontier:
        new: list[np.ndarray] = []
        for g in frontier:
            for s in generators:
                for cand in (g @ s, s @ g):
                    if not any(np.abs(cand - o).max() < 1e-6 for o in group + new):
                        new.append(cand)
        group += new
        frontier = new
        if len(group) > _MAX_DISCRETE:
            raise SymmetryError(
                f"the discrete symmetries generate more than {_MAX_DISCRETE} transforms: they "
                "are not a finite symmetry group (check the matrices; a revolution belongs in "
                "the continuous list)"
            )
    return group


def continuous_steps(max_step: float = BOP_CONTINUOUS_STEP) -> int:
    """Number of steps per full turn for a continuous symmetry: BOP's ``ceil(pi / max_step)``."""
    return math.ceil(math.pi / max_step)


def symmetry_transforms(sym: Symmetries, steps: int | None = None) -> np.ndarray:
    """Every transform of the set, ``(K, 4, 4)`` float64 with the identity first.

    The discrete generators are closed under composition (so listing two half turns of a box is
    enough for the third); each continuous revolution is sampled at ``steps`` angles per turn
    (default BOP's, :func:`continuous_steps`) and composed with every discrete element
    (``C @ D``, the BOP order).
    """
    steps = continuous_steps() if steps is None else int(steps)
    if steps < 1:
        raise ValueError(f"steps must be >= 1, got {steps}")
    out = _discrete_group(sym.discrete_matrices())
    for c in sym.continuous:
        turns = [c.transform(2.0 * math.pi * k / steps) for k in range(steps)]
        out = [C @ D for C in turns for D in out]
    return np.stack(out)


def object_diameter(points: np.ndarray) -> float:
    """Largest distance between two of ``points (M, 3)`` (metres), over their convex hull."""
    pts = np.asarray(points, dtype=np.float64)
    try:
        from scipy.spatial import ConvexHull

        pts = pts[ConvexHull(pts).vertices]
    except Exception:  # degenerate (flat) sets: all points
        pass
    from scipy.spatial.distance import pdist

    return float(pdist(pts).max()) if len(pts) > 1 else 0.0


@dataclass(frozen=True)
class ObjectInfo:
    """What the metrics and losses know of one object besides its points.

    ``diameter`` metres; ``appearance`` and ``shape`` symmetries (see the module docstring);
    ``family`` an optional group name for the per-family table rows (``box``, ``can``, ...).
    """

    diameter: float
    appearance: Symmetries = field(default_factory=Symmetries)
    shape: Symmetries = field(default_factory=Symmetries)
    family: str | None = None


# --------------------------------------------------------------------------------------------
# models_info.json (BOP convention: millimetres, row-major 4x4, keys = object ids as strings)


def _sym_to_json(sym: Symmetries) -> tuple[list, list]:
    """BOP's lists: every non-identity element of the discrete group (bop_toolkit takes the
    listed transforms as they are, without closing them), and the revolutions, millimetres."""
    disc = []
    for T in _discrete_group(sym.discrete_matrices())[1:]:
        T = T.copy()
        T[:3, 3] *= 1000.0
        disc.append([round(float(x), 9) for x in T.reshape(-1)])
    cont = [
        {
            "axis": [float(x) for x in c.axis],
            "offset": [round(float(x) * 1000.0, 9) for x in c.offset],
        }
        for c in sym.continuous
    ]
    return disc, cont


def _sym_from_json(entry: Mapping, disc_key: str, cont_key: str, where: str) -> Symmetries:
    mats = []
    for i, T in enumerate(entry.get(disc_key, []) or []):
        T = np.asarray(T, dtype=np.float64)
        if T.size != 16 or not np.all(np.isfinite(T)):
            raise SymmetryError(f"{where}: {disc_key}[{i}] is not a 4x4 matrix of 16 numbers")
        T = T.reshape(4, 4).copy()
        R = T[:3, :3]
        if not (np.allclose(R @ R.T, np.eye(3), atol=1e-4) and abs(np.linalg.det(R) - 1) < 1e-4):
            raise SymmetryError(f"{where}: {disc_key}[{i}] has no rotation in its top-left 3x3")
        T[:3, 3] /= 1000.0
        mats.append(T)
    conts = []
    for i, c in enumerate(entry.get(cont_key, []) or []):
        if not isinstance(c, Mapping) or "axis" not in c:
            raise SymmetryError(f"{where}: {cont_key}[{i}] needs an 'axis' (and 'offset')")
        axis = np.asarray(c["axis"], dtype=np.float64).reshape(-1)
        offset = np.asarray(c.get("offset", [0, 0, 0]), dtype=np.float64).reshape(-1) / 1000.0
        if axis.size != 3 or offset.size != 3 or not np.linalg.norm(axis) > 0:
            raise SymmetryError(f"{where}: {cont_key}[{i}] needs a non-zero 3-vector axis")
        axis = axis / np.linalg.norm(axis)
        (a0, a1, a2), (o0, o1, o2) = axis.tolist(), offset.tolist()  # 3-vectors (checked)
        conts.append(ContinuousSymmetry((a0, a1, a2), (o0, o1, o2)))
    return Symmetries.of(mats, conts)


def write_models_info(
    path: str | os.PathLike, infos: Mapping[int, ObjectInfo], points: Mapping[int, np.ndarray]
) -> Path:
    """Write ``infos`` (keyed by the object id on disk) as a BOP ``models_info.json``: diameter,
    bounding box (``min_*``, ``size_*``) of ``points`` (metres in, millimetres out), appearance
    symmetries under the BOP keys, shape symmetries and family under the project's own keys."""
    path = Path(path)
    out = {}
    for obj_id in sorted(infos):
        info = infos[obj_id]
        pts = np.asarray(points[obj_id], dtype=np.float64) * 1000.0
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        entry: dict = {"diameter": round(info.diameter * 1000.0, 6)}
        for i, axis in enumerate("xyz"):
            entry[f"min_{axis}"] = round(float(lo[i]), 6)
            entry[f"size_{axis}"] = round(float(hi[i] - lo[i]), 6)
        disc, cont = _sym_to_json(info.appearance)
        if disc:
            entry["symmetries_discrete"] = disc
        if cont:
            entry["symmetries_continuous"] = cont
        disc, cont = _sym_to_json(info.shape)
        entry["shape_symmetries_discrete"] = disc
        entry["shape_symmetries_continuous"] = cont
        if info.family:
            entry["family"] = info.family
        out[str(int(obj_id))] = entry
    return atomic_write_text(path, _dump_compact(out) + "\n")


def _dump_compact(data: Mapping) -> str:
    """JSON with one object per block and every number list (a 4x4 matrix, an axis) on one line."""
    lines = ["{"]
    for i, (key, entry) in enumerate(data.items()):
        lines.append(f"  {json.dumps(key)}: {{")
        items = list(entry.items())
        for j, (k, v) in enumerate(items):
            if isinstance(v, list) and v and isinstance(v[0], (list, dict)):
                inner = ",\n".join(f"      {json.dumps(x)}" for x in v)
                text = f"[\n{inner}\n    ]"
            else:
                text = json.dumps(v)
            lines.append(f"    {json.dumps(k)}: {text}" + ("," if j < len(items) - 1 else ""))
        lines.append("  }" + ("," if i < len(data) - 1 else ""))
    lines.append("}")
    return "\n".join(lines)


def read_models_info(path: str | os.PathLike) -> dict[int, ObjectInfo]:
    """Read a BOP ``models_info.json`` into ``{object id on disk: ObjectInfo}``.

    ``diameter`` (mm) is required; symmetry keys are optional (absent = none); without
    ``shape_symmetries_*`` keys the shape set is the appearance set. Errors name the file and the
    entry.
    """
    path = Path(path)
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise SymmetryError(f"{path}: unreadable models_info ({err})") from None
    if not isinstance(data, Mapping):
        raise SymmetryError(f"{path}: models_info must map object ids to entries")
    out = {}
    for key, entry in data.items():
        where = f"{path} (object {key})"
        if not str(key).lstrip("-").isdigit():
            raise SymmetryError(f"{where}: keys must be integer object ids")
        if not isinstance(entry, Mapping) or "diameter" not in entry:
            raise SymmetryError(f"{where}: missing 'diameter' (mm)")
        diameter = float(entry["diameter"]) / 1000.0
        if not diameter > 0 or not math.isfinite(diameter):
            raise SymmetryError(f"{where}: diameter must be a positive number of mm")
        appearance = _sym_from_json(entry, "symmetries_discrete", "symmetries_continuous", where)
        if "shape_symmetries_discrete" in entry or "shape_symmetries_continuous" in entry:
            shape = _sym_from_json(
                entry, "shape_symmetries_discrete", "shape_symmetries_continuous", where
            )
        else:
            shape = appearance
        family = entry.get("family")
        out[int(key)] = ObjectInfo(diameter, appearance, shape, str(family) if family else None)
    return out


# --------------------------------------------------------------------------------------------
# Estimating shape symmetries from CAD points (for datasets without models_info.json)


def _symmetry_residual(points: np.ndarray, tree, T: np.ndarray, q: float = 0.95) -> float:
    """``q`` quantile of the distance from each point moved by ``T`` to the nearest point."""
    moved = points @ T[:3, :3].T + T[:3, 3]
    d, _ = tree.query(moved, k=1)
    return float(np.quantile(d, q))


def _tilted(axis: np.ndarray, u: float, v: float) -> np.ndarray:
    """``axis`` tilted by small angles ``u``, ``v`` (radians) about two perpendicular axes."""
    helper = np.array([1.0, 0, 0]) if abs(axis[0]) < 0.9 else np.array([0, 1.0, 0])
    e1 = np.cross(axis, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    out = axis + u * e1 + v * e2
    return out / np.linalg.norm(out)


def _refine_axis(pts, tree, centre, axis, angles) -> tuple[np.ndarray, float]:
    """The axis near ``axis`` whose turns by ``angles`` best map the points onto themselves
    (mean nearest-neighbour distance, Nelder-Mead over two tilt angles), and its residual."""
    from scipy.optimize import minimize

    def cost(x):
        a = _tilted(axis, *x)
        turns = [ContinuousSymmetry(tuple(a), tuple(centre)).transform(g) for g in angles]
        return float(np.mean([tree.query(pts @ T[:3, :3].T + T[:3, 3])[0].mean() for T in turns]))

    res = minimize(cost, np.zeros(2), method="Nelder-Mead",
                   options={"initial_simplex": [[0, 0], [0.08, 0], [0, 0.08]], "xatol": 1e-3,
                            "fatol": 1e-7, "maxiter": 30})  # fmt: skip
    return _tilted(axis, *res.x), float(res.fun)


def _refine_centre(pts, tree, centre, found, continuous) -> np.ndarray:
    """The point the found turns best rotate about (the centroid of a sampled surface is a few
    millimetres off, and a half turn doubles that): Nelder-Mead on the mean residual."""
    if not found and not continuous:
        return centre
    from scipy.optimize import minimize

    def turns(c):
        out = [ContinuousSymmetry(tuple(a), tuple(c)).transform(2 * math.pi / n) for a, n in found]
        out += [ContinuousSymmetry(s.axis, tuple(c)).transform(g) for s in continuous
                for g in (1.11, 2.71)]  # fmt: skip
        return out

    def cost(c):
        return float(np.mean([tree.query(pts @ T[:3, :3].T + T[:3, 3])[0].mean()
                              for T in turns(c)]))  # fmt: skip

    step = 0.005
    simplex = [centre, *(centre + step * e for e in np.eye(3))]
    res = minimize(cost, centre, method="Nelder-Mead",
                   options={"initial_simplex": simplex, "xatol": 1e-4, "fatol": 1e-8,
                            "maxiter": 80})  # fmt: skip
    return np.asarray(res.x)


def estimate_shape_symmetries(
    points: np.ndarray,
    tolerance: float = 0.003,
    orders: Sequence[int] = (2, 3, 4, 6),
    max_points: int = 1500,
) -> Symmetries:
    """Shape symmetries of a CAD point set, found numerically (a fallback, not ground truth).

    About each principal axis through the centroid (refined so that the turns fit best): a
    revolution when rotations by several unrelated angles all map the points onto themselves,
    else the largest order ``n`` in ``orders`` whose ``2 pi / n`` turn does. "Onto themselves" =
    the 95th percentile of the nearest-neighbour distance after the move is below 1.15 x the same
    percentile of the points' distance to their nearest other point (the sampling noise: for a
    uniformly sampled surface both follow the same distribution) plus ``tolerance`` x the
    diameter.

    At most ``max_points`` points (a fixed random subset) are used.
    Limits: axes start from PCA, so a shape whose three principal moments are equal (a cube, a
    sphere) gets no reliable axes; mirror symmetries are not rotations and are not reported.
    """
    from scipy.spatial import cKDTree

    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 10:
        raise ValueError(f"points must be (M >= 10, 3), got {pts.shape}")
    if len(pts) > max_points:  # a fixed subset: the test's cost grows with the points
        pts = pts[np.random.default_rng(0).choice(len(pts), max_points, replace=False)]
    centre = pts.mean(axis=0)
    tree = cKDTree(pts)
    noise = float(np.quantile(tree.query(pts, k=2)[0][:, 1], 0.95))
    threshold = 1.15 * noise + tolerance * object_diameter(pts)
    _, vecs = np.linalg.eigh(np.cov((pts - centre).T))
    found: list[tuple[np.ndarray, int]] = []  # (axis, order) of the discrete turns
    continuous: list[ContinuousSymmetry] = []

    def fits(axis: np.ndarray, angles: Sequence[float]) -> np.ndarray | None:
        """The refined axis when turns by ``angles`` about it are symmetries, else None."""
        turn = ContinuousSymmetry(tuple(axis), tuple(centre)).transform
        if max(_symmetry_residual(pts, tree, turn(g)) for g in angles) > 2 * threshold:
            return None  # not even close: skip the refinement
        axis, _ = _refine_axis(pts, tree, centre, axis, angles)
        turn = ContinuousSymmetry(tuple(axis), tuple(centre)).transform
        ok = max(_symmetry_residual(pts, tree, turn(g)) for g in angles) < threshold
        return axis if ok else None

    for i in range(3):
        axis = fits(vecs[:, i], (0.37, 1.11, 2.03, 2.71))
        if axis is not None:
            continuous.append(ContinuousSymmetry(tuple(axis.tolist()), tuple(centre.tolist())))
            continue
        for n in sorted(orders, reverse=True):
            axis = fits(vecs[:, i], (2 * math.pi / n,))
            if axis is not None:
                found.append((axis, n))
                break
    if len(found) >= 2:
        # Refined axes are a little off perpendicular, and turns about such axes generate no
        # finite group: snap them to the nearest orthonormal set (Gram-Schmidt in found order).
        axes = [found[0][0]]
        for a, _ in found[1:]:
            a = a - sum((a @ b) * b for b in axes)
            axes.append(a / np.linalg.norm(a))
        found = [(a, n) for a, (_, n) in zip(axes, found)]
    if len(continuous) > 1:  # a sphere-like set: PCA axes are arbitrary, keep one revolution
        continuous = continuous[:1]
    centre = _refine_centre(pts, tree, centre, found, continuous)
    discrete = [
        ContinuousSymmetry(tuple(a), tuple(centre)).transform(2 * math.pi / n) for a, n in found
    ]
    continuous = [ContinuousSymmetry(c.axis, tuple(centre.tolist())) for c in continuous]
    if continuous:
        axis = np.asarray(continuous[0].axis)
        # A revolution absorbs the turns about its own axis, and with one half turn about a
        # perpendicular axis it generates all the others: keep that one.
        flips = [T for T in discrete if np.linalg.norm(T[:3, :3] @ axis + axis) < 0.05]
        discrete = flips[:1]
    return Symmetries.of(discrete, continuous)


def object_info_from_points(
    points: np.ndarray, symmetric: bool, family: str | None = None
) -> ObjectInfo:
    """An :class:`ObjectInfo` for an object known only by its CAD points: estimated shape
    symmetries; appearance symmetries = the shape ones when the dataset lists the object as
    symmetric (e.g. YCB-Video's five ADD-S objects), none otherwise."""
    shape = estimate_shape_symmetries(points)
    return ObjectInfo(object_diameter(points), shape if symmetric else Symmetries(), shape, family)


def transforms_tensor(sym: Symmetries, steps: int | None = None, dtype=torch.float64):
    """:func:`symmetry_transforms` as a ``(K, 4, 4)`` torch tensor."""
    return torch.as_tensor(symmetry_transforms(sym, steps), dtype=dtype)


def shape_symmetry_table(
    object_info: Mapping[int, Any], num_classes: int, steps: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """``(num_classes, K, 4, 4)`` float32: each class's shape-symmetry transforms (continuous
    ones at ``steps`` angles per turn), padded with the identity to the largest set ``K``;
    classes without info get the identity alone. Also ``(num_classes,)`` int64: the counts."""
    sets = {
        int(c): torch.as_tensor(symmetry_transforms(info.shape, steps), dtype=torch.float32)
        for c, info in object_info.items()
        if int(c) < num_classes
    }
    K = max([len(v) for v in sets.values()] + [1])
    table = torch.eye(4).expand(num_classes, K, 4, 4).clone()
    counts = torch.ones(num_classes, dtype=torch.int64)
    for c, T in sets.items():
        table[c, : len(T)] = T
        counts[c] = len(T)
    return table, counts
