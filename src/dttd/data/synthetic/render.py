"""Scene sampling and embree ray-cast rendering: RGB, clean depth, label, shading cues.

A scene lives in the camera frame (OpenCV: x right, y down, z forward, metres). Background
surfaces (table, floor, walls) are large quads coloured procedurally from the hit point; objects
carry per-face colours (``objects.py``). One ray per pixel centre (integer pixel coordinates, the
convention of ``dttd.geometry.backproject``) gives the first hit; depth is its z coordinate.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache
from typing import Any

import cv2
import numpy as np
from trimesh.visual import ColorVisuals

from dttd.geometry import pose_matrix_np, random_rotation_np

from .objects import OBJECTS, build_object_mesh

__all__ = [
    "GLOSS",
    "RESTING_POSES",
    "Background",
    "RenderResult",
    "Scene",
    "TableLayout",
    "camera_intrinsics",
    "check_range",
    "first_hits",
    "pixel_rays",
    "render_scene",
    "sample_scene",
]

IPHONE_FOCAL_RATIO = 1590.0 / 1920.0  # ARKit 1920x1440 colour camera: fx ~ 1590 px

#: How specular each family's surface is, 0..1 (metal cans, glossy plastic bottles and markers,
#: printed card, fruit skin); the background quads are matte (0).
GLOSS: dict[str, float] = {"can": 1.0, "bottle": 0.6, "marker": 0.5, "box": 0.2, "fruit": 0.3}


def camera_intrinsics(
    width: int, height: int, focal_ratio: float = IPHONE_FOCAL_RATIO
) -> np.ndarray:
    """``(3, 3)`` pinhole matrix of the iPhone colour camera scaled to ``width x height``."""
    f = focal_ratio * width
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


@dataclass
class Background:
    """A quad ``origin + a*u + b*v`` (|a|,|b| <= half sizes) with a procedural pattern."""

    origin: np.ndarray  # (3,) camera frame, m
    u: np.ndarray  # (3,) unit
    v: np.ndarray  # (3,) unit
    half_size: tuple[float, float]
    colors: np.ndarray  # (2, 3) float RGB 0..255
    pattern: str  # plain | checker | stripes | wood
    scale: float  # pattern period, m

    def intersect(self, dirs: np.ndarray) -> np.ndarray:
        """Depth (z, metres) where rays from the camera centre with directions ``dirs (n, 3)``
        (z = 1) hit the quad; inf where they miss it."""
        n = np.cross(self.u, self.v)
        with np.errstate(divide="ignore", invalid="ignore"):
            z = (self.origin @ n) / (dirs @ n)
            # In-plane coordinates of the hit: (z d - o) . u = z (d . u) - o . u.
            a = z * (dirs @ self.u) - self.origin @ self.u
            b = z * (dirs @ self.v) - self.origin @ self.v
        inside = (np.abs(a) <= self.half_size[0]) & (np.abs(b) <= self.half_size[1])
        return np.where(inside & (z > 1e-6) & np.isfinite(z), z, np.inf)

    def color_at(self, p: np.ndarray) -> np.ndarray:
        """``(n, 3)`` float colours at hit points ``p (n, 3)``."""
        a = (p - self.origin) @ self.u / self.scale
        b = (p - self.origin) @ self.v / self.scale
        if self.pattern == "checker":
            w = ((np.floor(a) + np.floor(b)) % 2)[:, None]
        elif self.pattern == "stripes":
            w = (0.5 + 0.5 * np.sin(2 * np.pi * a))[:, None]
        elif self.pattern == "wood":
            w = (0.5 + 0.5 * np.sin(2 * np.pi * (a * 3 + 0.6 * np.sin(b * 2.1))))[:, None] ** 3
        else:  # plain with a slow gradient
            w = (0.5 + 0.25 * np.sin(a * 0.7) + 0.25 * np.cos(b * 0.5))[:, None]
        return (1 - w) * self.colors[0] + w * self.colors[1]


def check_range(value, name: str) -> tuple[float, float]:
    """``value`` as a ``(min, max)`` pair of floats with ``0 <= min <= max``; a ``ValueError``
    naming ``name`` otherwise."""
    values = tuple(float(x) for x in value)
    if len(values) != 2 or not 0.0 <= values[0] <= values[1]:
        raise ValueError(f"{name} must be a (min, max) pair with 0 <= min <= max, got {value}")
    return values[0], values[1]


@dataclass(frozen=True)
class TableLayout:
    """How a tabletop scene is laid out and seen: the camera ``elevation_deg`` (min, max) above
    the table plane and ``distance_m`` (min, max) from the objects; ``back_margin_m`` (min,
    max): the table ends this far behind the farthest object (seen from the camera), None: a
    table centred under the objects, larger than the area they stand in;
    ``marker_standing_probability``: a marker stands on its end rather than
    lying on its side. The defaults are the original scenes (a camera 25-65 deg above a large
    table, markers lying down)."""

    elevation_deg: tuple[float, float] = (25.0, 65.0)
    distance_m: tuple[float, float] = (0.45, 0.95)
    back_margin_m: tuple[float, float] | None = None
    marker_standing_probability: float = 0.0

    def __post_init__(self) -> None:
        for name in ("elevation_deg", "distance_m", "back_margin_m"):
            value = getattr(self, name)
            if value is not None or name != "back_margin_m":
                object.__setattr__(self, name, check_range(value, f"TableLayout.{name}"))
        if not 0.0 <= self.marker_standing_probability <= 1.0:
            raise ValueError(f"TableLayout.marker_standing_probability must be in [0, 1], got "
                             f"{self.marker_standing_probability}")  # fmt: skip
        if self.elevation_deg[1] > 90.0 or self.distance_m[0] <= 0.0:
            raise ValueError(f"TableLayout: elevation must be <= 90 deg and distance > 0, got "
                             f"{self.elevation_deg}, {self.distance_m}")  # fmt: skip


@dataclass
class Scene:
    """Objects (id -> 4x4 object-to-camera pose) and background quads, camera frame."""

    poses: dict[int, np.ndarray]
    backgrounds: list[Background]
    light_dir: np.ndarray  # (3,) unit, pointing from the surface towards the light
    light_color: np.ndarray  # (3,) 0..1.5
    ambient: float


@dataclass
class RenderResult:
    rgb: np.ndarray  # (H, W, 3) uint8
    depth: np.ndarray  # (H, W) float32 metres, 0 = no hit
    label: np.ndarray  # (H, W) uint16 object id, 0 = background
    albedo: np.ndarray  # (H, W) float32 0..1 surface brightness (dark surfaces drop out)
    cos_incidence: np.ndarray  # (H, W) float32 |cos| between view ray and surface normal
    gloss: np.ndarray  # (H, W) float32 0..1 how specular the surface is (shiny ones drop out)


def _look_at(eye: np.ndarray, target: np.ndarray, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """``(4, 4)`` world-to-camera transform of an OpenCV camera at ``eye`` looking at ``target``."""
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    R = np.stack([x, y, z])
    return pose_matrix_np(R, -R @ eye)


def _random_material(rng: np.random.Generator, bright: tuple[float, float]) -> tuple:
    c0 = rng.uniform(*bright, size=3) * rng.uniform(0.6, 1.0, size=3)
    c1 = np.clip(c0 * rng.uniform(0.5, 1.4) + rng.normal(0, 25, size=3), 5, 250)
    pattern = rng.choice(["plain", "checker", "stripes", "wood"], p=[0.4, 0.2, 0.2, 0.2])
    return np.stack([c0, c1]), str(pattern), float(rng.uniform(0.05, 0.4))


def _room(T_cw: np.ndarray, rng: np.random.Generator, half: np.ndarray, floor_z: float) -> list:
    """Floor and four walls of a box room (world frame, z up), expressed in the camera frame."""
    R, t = T_cw[:3, :3], T_cw[:3, 3]
    quads = []
    hx, hy, ceil = float(half[0]), float(half[1]), floor_z + 3.0
    zc = (floor_z + ceil) / 2
    planes = [  # origin, u, v, half sizes
        ((0, 0, floor_z), (1, 0, 0), (0, 1, 0), (hx, hy)),
        ((0, 0, ceil), (1, 0, 0), (0, 1, 0), (hx, hy)),
        ((hx, 0, zc), (0, 1, 0), (0, 0, 1), (hy, 1.5)),
        ((-hx, 0, zc), (0, 1, 0), (0, 0, 1), (hy, 1.5)),
        ((0, hy, zc), (1, 0, 0), (0, 0, 1), (hx, 1.5)),
        ((0, -hy, zc), (1, 0, 0), (0, 0, 1), (hx, 1.5)),
    ]
    for o, u, v, hs in planes:
        colors, pattern, scale = _random_material(rng, (60, 230))
        quads.append(
            Background(R @ np.array(o, float) + t, R @ np.array(u, float), R @ np.array(v, float),
                       (hs[0] + 0.01, hs[1] + 0.01), colors, pattern, scale)
        )  # fmt: skip
    return quads


RESTING_POSES = ("any_face", "upright")


def _resting_rotation(
    rng: np.random.Generator,
    obj_id: int,
    resting_pose: str = "any_face",
    marker_standing_probability: float = 0.0,
):
    """``(3, 3)`` object-to-table rotation: an axis-aligned face down, random yaw.

    ``"any_face"``: boxes, cans and bottles rest on any of their six faces. ``"upright"``: they
    stand on their base (object z up), as groceries usually stand on a table. In both, fruit
    stands on its base and markers lie on their side, or stand on their end with
    ``marker_standing_probability``.
    """
    faces_down = [np.eye(3), np.diag([1.0, -1.0, -1.0]),
                  np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]]),
                  np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]]),
                  np.array([[0.0, 0, 1], [0, 1, 0], [-1, 0, 0]]),
                  np.array([[0.0, 0, -1], [0, 1, 0], [1, 0, 0]])]  # fmt: skip
    fam = OBJECTS[obj_id].family
    # Fruit stands on its base, markers lie on their side, the rest as resting_pose says. The
    # standing draw is made only when asked, so the original scenes keep their bytes.
    standing = fam == "marker" and marker_standing_probability > 0.0
    standing = standing and rng.random() < marker_standing_probability
    if fam == "fruit" or standing or (resting_pose == "upright" and fam != "marker"):
        base = faces_down[0]
    elif fam == "marker":
        base = faces_down[int(rng.integers(2, 6))]
    else:
        base = faces_down[int(rng.integers(0, 6))]
    yaw = rng.uniform(0, 2 * np.pi)
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]]) @ base


def _sample_table_scene(
    rng,
    ids,
    K,
    size,
    resting_pose="any_face",
    camera_roll_deg: float = 0.0,
    layout: TableLayout | None = None,
) -> tuple[dict, list]:
    """Objects resting on a table top (world z = 0), camera above it looking down (``layout``
    says from how high, how far, where the table ends and how markers rest), rolled about its
    optical axis by up to ``camera_roll_deg`` (a hand-held phone is rarely level)."""
    layout = layout or TableLayout()
    placed: list[tuple[np.ndarray, float]] = []
    world_poses = {}
    for obj_id in ids:
        mesh = build_object_mesh(obj_id)
        R = _resting_rotation(rng, obj_id, resting_pose, layout.marker_standing_probability)
        ext = np.abs(R) @ mesh.extents  # axis-aligned extents after rotation
        radius = 0.5 * float(np.hypot(ext[0], ext[1]))
        for _ in range(50):  # rejection: footprints must not interpenetrate
            xy = rng.uniform(-0.22, 0.22, size=2)
            if all(np.linalg.norm(xy - q) > radius + r for q, r in placed):
                break
        else:
            continue
        placed.append((xy, radius))
        world_poses[obj_id] = pose_matrix_np(R, np.array([xy[0], xy[1], ext[2] / 2]))
    dist = rng.uniform(*layout.distance_m)
    elev, azim = np.deg2rad(rng.uniform(*layout.elevation_deg)), rng.uniform(0, 2 * np.pi)
    target = np.array([*rng.uniform(-0.05, 0.05, size=2), 0.03])
    eye = target + dist * np.array([np.cos(elev) * np.cos(azim), np.cos(elev) * np.sin(azim),
                                    np.sin(elev)])  # fmt: skip
    T_cw = _look_at(eye, target)
    if camera_roll_deg > 0:  # drawn only when asked: roll-free datasets keep their bytes
        a = np.deg2rad(rng.uniform(-camera_roll_deg, camera_roll_deg))
        roll = np.array([[np.cos(a), -np.sin(a), 0, 0], [np.sin(a), np.cos(a), 0, 0],
                         [0, 0, 1, 0], [0, 0, 0, 1]])  # fmt: skip
        T_cw = roll @ T_cw
    poses = {i: T_cw @ T for i, T in world_poses.items()}
    table_half = rng.uniform([0.35, 0.3], [0.8, 0.6])
    colors, pattern, scale = _random_material(rng, (40, 220))
    R, t = T_cw[:3, :3], T_cw[:3, 3]
    if layout.back_margin_m is None:
        # The table top is the world's z = 0 plane: origin t, axes the first two columns of R.
        table = Background(t.copy(), R[:, 0].copy(), R[:, 1].copy(), tuple(table_half), colors,
                           pattern, scale)  # fmt: skip
    else:
        table = _table_ending_behind(rng, placed, azim, table_half, layout.back_margin_m, R, t,
                                     colors, pattern, scale)  # fmt: skip
    room = _room(T_cw, rng, rng.uniform([1.0, 1.0], [3.0, 3.0]), floor_z=-rng.uniform(0.7, 0.8))
    return poses, [table, *room]


def _table_ending_behind(rng, placed, azim, half, margin_m, R, t, colors, pattern, scale):
    """The table top as a quad whose far edge (seen from the camera at azimuth ``azim``) lies
    ``margin_m`` (a drawn range, m) behind the farthest object footprint, so that from low
    elevations the room shows beyond the table right behind the objects (DTTD-Mobile's
    hand-held views). Near edge and width as the centred table's ``half`` sizes, enlarged where
    needed to carry every footprint."""
    back = -np.array([np.cos(azim), np.sin(azim)])  # horizontal direction away from the camera
    side = np.array([-back[1], back[0]])
    along = [float(xy @ back) for xy, _ in placed] or [0.0]
    radii = [r for _, r in placed] or [0.0]
    far = max(a + r for a, r in zip(along, radii)) + float(rng.uniform(*margin_m))
    near = min(min(a - r for a, r in zip(along, radii)), far - 2.0 * float(half[0]))
    across = max([abs(float(xy @ side)) + r for xy, r in placed] + [float(half[1])])
    centre = np.array([*(0.5 * (far + near) * back), 0.0])
    u, v = np.array([*back, 0.0]), np.array([*side, 0.0])
    return Background(R @ centre + t, R @ u, R @ v, (0.5 * (far - near), across), colors,
                      pattern, scale)  # fmt: skip


def _sample_free_scene(rng, ids, K, size) -> tuple[dict, list]:
    """Objects floating in random poses in front of the camera, a room around it."""
    W, H = size
    placed: list[tuple[np.ndarray, float]] = []
    poses = {}
    for obj_id in ids:
        radius = 0.5 * float(np.linalg.norm(build_object_mesh(obj_id).extents))
        for _ in range(50):
            z = rng.uniform(0.4, 1.0)
            u, v = rng.uniform(0.15, 0.85) * W, rng.uniform(0.15, 0.85) * H
            p = np.array([(u - K[0, 2]) * z / K[0, 0], (v - K[1, 2]) * z / K[1, 1], z])
            if all(np.linalg.norm(p - q) > radius + r for q, r in placed):
                break
        else:
            continue
        placed.append((p, radius))
        poses[obj_id] = pose_matrix_np(random_rotation_np(rng), p)
    # Camera at the room's origin, 1.2-1.6 m up, looking roughly horizontally.
    yaw, pitch = rng.uniform(0, 2 * np.pi), np.deg2rad(rng.uniform(-15, 15))
    fwd = np.array([np.cos(yaw) * np.cos(pitch), np.sin(yaw) * np.cos(pitch), np.sin(pitch)])
    eye = np.array([*rng.uniform(-0.3, 0.3, size=2), rng.uniform(1.2, 1.6)])
    T_cw = _look_at(eye, eye + fwd)
    room = _room(T_cw, rng, rng.uniform([1.2, 1.2], [3.0, 3.0]), floor_z=0.0)
    return poses, room


def sample_scene(
    rng: np.random.Generator,
    K: np.ndarray,
    size: tuple[int, int],
    object_ids: list[int],
    objects_per_frame: tuple[int, int],
    table_probability: float = 0.6,
    resting_pose: str = "any_face",
    camera_roll_deg: float = 0.0,
    table_layout: TableLayout | None = None,
) -> Scene:
    """Random scene: ``objects_per_frame`` (min, max) distinct objects from ``object_ids``, on a
    table (probability ``table_probability``, resting as ``resting_pose`` says, see
    :data:`RESTING_POSES`, laid out and seen as ``table_layout`` says and rolled by up to
    ``camera_roll_deg``) or floating before the room's walls, random light."""
    if resting_pose not in RESTING_POSES:
        raise ValueError(f"resting_pose must be one of {RESTING_POSES}, got {resting_pose!r}")
    n = int(rng.integers(objects_per_frame[0], objects_per_frame[1] + 1))
    ids = [int(i) for i in rng.choice(object_ids, size=min(n, len(object_ids)), replace=False)]
    if rng.random() < table_probability:
        poses, backgrounds = _sample_table_scene(
            rng, ids, K, size, resting_pose, camera_roll_deg, table_layout
        )
    else:
        poses, backgrounds = _sample_free_scene(rng, ids, K, size)
    light = rng.normal(size=3) + np.array([0.0, -1.0, -1.5])  # mostly from above/behind camera
    light_color = rng.uniform(0.7, 1.3) * rng.uniform(0.85, 1.0, size=3)
    return Scene(poses, backgrounds, light / np.linalg.norm(light), light_color,
                 float(rng.uniform(0.25, 0.5)))  # fmt: skip


def pixel_rays(K: np.ndarray, size: tuple[int, int]) -> np.ndarray:
    """``(H*W, 3)`` ray directions with z = 1 through every pixel centre (row-major)."""
    return _pixel_rays(tuple(np.asarray(K, float).ravel()), tuple(size)).copy()


@cache
def _pixel_rays(K: tuple, size: tuple[int, int]) -> np.ndarray:
    W, H = size
    fx, _, cx, _, fy, cy = K[:6]
    v, u = np.mgrid[0:H, 0:W]
    return np.stack([(u.ravel() - cx) / fx, (v.ravel() - cy) / fy, np.ones(H * W)], axis=1)


@cache
def _unit_rays(K: tuple, size: tuple[int, int]) -> np.ndarray:
    dirs = _pixel_rays(K, size)
    return (dirs / np.linalg.norm(dirs, axis=1, keepdims=True)).astype(np.float32)


#: What the generator needs beyond the core install (pyproject.toml's ``synthetic`` extra).
EMBREE_MISSING = ("the synthetic generator ray-casts with embree, which is not installed: pip "
                  "install -e '.[synthetic]' (make install includes it), or use a real dataset")  # fmt: skip


@cache
def _object_bvh(obj_id: int) -> Any:
    """Embree scene of one object in its own frame, built once per process: building a BVH
    costs far more than casting a frame's rays, so rays are moved into each object's frame."""
    try:  # an extra: reading real datasets needs no ray caster
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
    except ImportError as err:
        raise ImportError(EMBREE_MISSING) from err
    m = build_object_mesh(obj_id)
    scene = rtcore_scene.EmbreeScene()
    TriangleMesh(scene=scene, vertices=m.vertices.astype(np.float32),
                 indices=m.faces.astype(np.int32))  # fmt: skip
    return scene


def _projected_box(T: np.ndarray, radius: float, K: np.ndarray, size: tuple[int, int]):
    """Pixel rectangle ``(u0, u1, v0, v1)`` (inclusive-exclusive) that contains the image of a
    sphere of ``radius`` around ``T``'s origin, or None when it lies wholly out of view."""
    W, H = size
    c = T[:3, 3]
    corners = c + radius * np.array(np.meshgrid([-1, 1], [-1, 1], [-1, 1])).reshape(3, -1).T
    if corners[:, 2].max() <= 1e-3:
        return None
    if corners[:, 2].min() <= 1e-3:
        return 0, W, 0, H  # straddles the camera plane: test every pixel
    u = K[0, 0] * corners[:, 0] / corners[:, 2] + K[0, 2]
    v = K[1, 1] * corners[:, 1] / corners[:, 2] + K[1, 2]
    u0, u1 = max(int(np.floor(u.min())), 0), min(int(np.ceil(u.max())) + 1, W)
    v0, v1 = max(int(np.floor(v.min())), 0), min(int(np.ceil(v.max())) + 1, H)
    return (u0, u1, v0, v1) if u0 < u1 and v0 < v1 else None


def first_hits(scene: Scene, K: np.ndarray, size: tuple[int, int]):
    """First surface hit by the ray through every pixel centre.

    Returns ``(owner, face, depth)``, each ``(H*W,)`` row-major: owner = object id (> 0), or
    ``-1-k`` for background quad k, or 0 for a miss; face = face index within that object's mesh;
    depth = z of the hit, metres (0 = miss).
    """
    W, H = size
    dirs = _pixel_rays(tuple(np.asarray(K, float).ravel()), tuple(size))
    depth = np.full(H * W, np.inf)
    owner = np.zeros(H * W, np.int64)
    face = np.full(H * W, -1, np.int64)
    for k, bg in enumerate(scene.backgrounds):
        z = bg.intersect(dirs)
        closer = z < depth
        depth[closer], owner[closer], face[closer] = z[closer], -1 - k, 0
    pix = np.arange(H * W).reshape(H, W)
    for obj_id, T in scene.poses.items():
        mesh = build_object_mesh(obj_id)
        box = _projected_box(T, float(np.linalg.norm(mesh.vertices, axis=1).max()), K, size)
        if box is None:
            continue
        idx = pix[box[2] : box[3], box[0] : box[1]].ravel()
        R, t = T[:3, :3], T[:3, 3]
        # Rays into the object frame: o' = R^T (0 - t), d' = R^T d; |d'| = |d| keeps t = depth.
        origins = np.broadcast_to(-t @ R, (len(idx), 3)).astype(np.float32)
        out = _object_bvh(obj_id).run(origins, (dirs[idx] @ R).astype(np.float32), output=1)
        hit = out["primID"] >= 0
        z = np.where(hit, out["tfar"], np.inf)
        closer = z < depth[idx]
        sel = idx[closer]
        depth[sel], owner[sel], face[sel] = z[closer], obj_id, out["primID"][closer]
    depth[~np.isfinite(depth)] = 0.0
    return owner, face, depth.astype(np.float32)


def render_scene(
    scene: Scene,
    K: np.ndarray,
    size: tuple[int, int],
    rng: np.random.Generator,
    image_noise_std: float = 3.0,
    blur_probability: float = 0.3,
    texture_style: str = "repeating",
) -> RenderResult:
    """Ray-cast ``scene`` at ``size = (W, H)``: Lambert + ambient shading, sensor noise, blur;
    objects carry their ``texture_style`` prints (``objects.TEXTURE_STYLES``)."""
    W, H = size
    dirs = _pixel_rays(tuple(np.asarray(K, float).ravel()), tuple(size))
    owner, face, depth = first_hits(scene, K, size)
    label = np.where(owner > 0, owner, 0).astype(np.uint16)
    surf = np.zeros((H * W, 3), np.float32)
    normal = np.zeros((H * W, 3), np.float32)
    gloss = np.zeros(H * W, np.float32)
    for obj_id, T in scene.poses.items():
        sel = owner == obj_id
        gloss[sel] = GLOSS[OBJECTS[obj_id].family]
        mesh = build_object_mesh(obj_id, texture_style)
        assert isinstance(mesh.visual, ColorVisuals)  # built with face colours
        surf[sel] = mesh.visual.face_colors[face[sel], :3]
        normal[sel] = mesh.face_normals[face[sel]] @ T[:3, :3].T
    for k, bg in enumerate(scene.backgrounds):
        sel = owner == -1 - k
        surf[sel] = bg.color_at(dirs[sel] * depth[sel, None])
        normal[sel] = np.cross(bg.u, bg.v)
    view = _unit_rays(tuple(np.asarray(K, float).ravel()), tuple(size))
    facing = np.einsum("ij,ij->i", normal, view)
    # Normals facing the camera: flip the sign of the light term where they point away.
    lambert = np.clip(-np.sign(facing) * (normal @ scene.light_dir.astype(np.float32)), 0, None)
    light = ((1 - scene.ambient) * scene.light_color).astype(np.float32)
    rgb = surf * (np.float32(scene.ambient) + lambert[:, None] * light)
    albedo = surf.mean(axis=1) / 255.0
    cosi = np.abs(facing)

    img = rgb.reshape(H, W, 3)
    if rng.random() < blur_probability:
        img = cv2.GaussianBlur(img, (0, 0), sigmaX=float(rng.uniform(0.5, 1.2)))
    img = img + np.float32(image_noise_std) * rng.standard_normal(img.shape, dtype=np.float32)
    return RenderResult(
        rgb=np.clip(np.round(img), 0, 255).astype(np.uint8),
        depth=depth.reshape(H, W),
        label=label.reshape(H, W),
        albedo=albedo.reshape(H, W).astype(np.float32),
        cos_incidence=cosi.reshape(H, W).astype(np.float32),
        gloss=gloss.reshape(H, W),
    )
