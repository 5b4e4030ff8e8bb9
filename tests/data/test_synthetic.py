"""Synthetic generator: objects, config, layout, determinism, resumability, geometry."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from dttd.data.dttd_mobile import frame_paths
from dttd.data.synthetic import (
    OBJECTS,
    LidarNoiseConfig,
    SyntheticConfig,
    build_object_mesh,
    config_hash,
    dataset_is_complete,
    frame_ids,
    generate_dataset,
    sample_cad_points,
)
from dttd.data.synthetic.__main__ import main as cli_main
from dttd.data.synthetic.render import TableLayout, camera_intrinsics, sample_scene
from dttd.geometry import backproject_np
from dttd.utils.io import temporary_path

RELEASE_OBJECTS = {
    1: "mac_cheese_modified", 2: "tomato_can_modified", 3: "tuna_can_modified",
    4: "cereal_box_modified", 5: "clam_can_modified", 6: "spam_modified",
    7: "cheezit_box_modified", 8: "mustard_modified", 9: "pop_tarts_modified",
    10: "black_expo_marker", 11: "blue_expo_marker", 12: "pink_expo_marker",
    13: "itoen_green_tea", 14: "apple", 15: "pear", 17: "pocky_pink_modified",
    18: "pocky_red_modified", 19: "pocky_white_modified",
}  # fmt: skip


def tiny_config(**kw) -> SyntheticConfig:
    base = dict(num_train_frames=3, num_val_frames=1, num_test_frames=2, width=160, height=120,
                num_cad_points=300, seed=3)  # fmt: skip
    base.update(kw)
    return SyntheticConfig(**base)


def read_depth(path: Path) -> np.ndarray:
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float64) / 1000.0


def all_files(root: Path) -> dict[str, bytes]:
    return {
        str(p.relative_to(root)): p.read_bytes() for p in sorted(root.rglob("*")) if p.is_file()
    }


@pytest.fixture(scope="module")
def tiny_root(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("synth")
    return generate_dataset(root, tiny_config(), workers=2, progress=False)


# ---------------------------------------------------------------- objects


def test_objects_match_the_release_ids_and_names():
    assert {i: s.name for i, s in OBJECTS.items()} == RELEASE_OBJECTS


def test_object_sizes_are_realistic_and_shapes_shared_by_colour_variants():
    for obj_id in OBJECTS:
        mesh = build_object_mesh(obj_id)
        assert mesh.is_watertight, OBJECTS[obj_id].name
        assert 0.01 < mesh.extents.max() < 0.30, OBJECTS[obj_id].name
        assert np.allclose(mesh.bounds.mean(axis=0), 0, atol=1e-9)  # centred object frame
    for group in [(10, 11, 12), (17, 18, 19)]:
        meshes = [build_object_mesh(i) for i in group]
        assert all(np.allclose(m.vertices, meshes[0].vertices) for m in meshes)
        mean_colors = [m.visual.face_colors[:, :3].mean(axis=0) for m in meshes]
        for a in range(3):
            for b in range(a + 1, 3):
                assert np.abs(mean_colors[a] - mean_colors[b]).max() > 20
    # Markers are thin: under 2 cm across.
    assert np.sort(build_object_mesh(10).extents)[1] < 0.02


def test_cad_points_lie_on_the_surface():
    pts = sample_cad_points(4, 500)
    half = build_object_mesh(4).extents / 2
    assert pts.shape == (500, 3)
    # On an axis-aligned box the largest of |p_i| - h_i is 0 on the surface.
    assert np.abs((np.abs(pts) - half).max(axis=1)).max() < 1e-6


# ---------------------------------------------------------------- config


def test_config_dict_round_trip_and_unknown_keys():
    cfg = tiny_config(lidar=LidarNoiseConfig(strength=0.3, thin_px=1.0))
    again = SyntheticConfig.from_dict(cfg.to_dict())
    assert again == cfg and config_hash(again) == config_hash(cfg)
    with pytest.raises(ValueError, match=r"unknown keys.*num_trian_frames"):
        SyntheticConfig.from_dict({"num_trian_frames": 3})
    with pytest.raises(ValueError, match=r"lidar.*unknown keys.*strenght"):
        SyntheticConfig.from_dict({"lidar": {"strenght": 1.0}})
    with pytest.raises(ValueError, match="objects_per_frame"):
        SyntheticConfig(objects_per_frame=(4, 2))


def test_config_hash_is_stable_and_changes_with_every_field():
    cfg = SyntheticConfig()
    assert config_hash(cfg) == config_hash(SyntheticConfig())
    assert len(config_hash(cfg)) == 16
    changed = [
        SyntheticConfig(seed=1),
        SyntheticConfig(width=640),
        SyntheticConfig(objects_per_frame=(2, 6)),
        SyntheticConfig(lidar=LidarNoiseConfig(strength=0.5)),
        SyntheticConfig(lidar=LidarNoiseConfig(hole_prob=0.0)),
        SyntheticConfig(table_probability=1.0),
        SyntheticConfig(resting_pose="upright"),
        SyntheticConfig(texture_style="distinct"),
        SyntheticConfig(camera_elevation_deg=(5, 35)),
        SyntheticConfig(camera_distance_m=(0.5, 0.9)),
        SyntheticConfig(table_back_margin_m=(0.0, 0.1)),
        SyntheticConfig(marker_standing_probability=0.5),
        SyntheticConfig(lidar=LidarNoiseConfig(hole_specular_prob=0.3)),
    ]
    hashes = {config_hash(c) for c in changed} | {config_hash(cfg)}
    assert len(hashes) == len(changed) + 1


def test_fields_added_later_leave_existing_dataset_names_alone():
    """Generator fields added after version 1.1 enter the hash only away from the value that
    writes 1.1's bytes, so datasets generated before them keep their directory names. The
    digests are those of the generator configs of data=synthetic and data=synthetic_tabletop as
    hashed before the fields existed (their datasets are synthetic-<digest>)."""
    mix = SyntheticConfig(num_train_frames=1600)
    tabletop = SyntheticConfig(num_train_frames=1600, table_probability=1.0,
                               resting_pose="upright", texture_style="distinct")  # fmt: skip
    assert config_hash(tabletop) == "7236713f88461311"
    assert config_hash(mix) != config_hash(tabletop)
    explicit = SyntheticConfig(num_train_frames=1600, table_probability=1.0,
                               resting_pose="upright", texture_style="distinct",
                               camera_elevation_deg=[25, 65], table_back_margin_m=None)  # fmt: skip
    assert config_hash(explicit) == config_hash(tabletop)


def test_table_layout_ranges_are_checked():
    with pytest.raises(ValueError, match=r"camera_elevation_deg.*\(min, max\)"):
        SyntheticConfig(camera_elevation_deg=(40, 10))
    with pytest.raises(ValueError, match="elevation must be <= 90"):
        SyntheticConfig(camera_elevation_deg=(10, 120))
    with pytest.raises(ValueError, match="marker_standing_probability"):
        SyntheticConfig(marker_standing_probability=1.5)
    with pytest.raises(ValueError, match="table_back_margin_m must be a"):
        SyntheticConfig(table_back_margin_m=(0.1,))


def _colour_kept_under(obj_id: int, style: str, R: np.ndarray) -> float:
    """Fraction of faces whose colour is (nearly) that of the face found at their centre after
    rotating the object by ``R``: 1.0 when the print looks the same in both orientations."""
    from scipy.spatial import cKDTree

    mesh = build_object_mesh(obj_id, style)
    centres, colours = mesh.triangles_center, mesh.visual.face_colors[:, :3].astype(int)
    _, nearest = cKDTree(centres).query(centres @ R.T)
    return float(np.mean(np.abs(colours - colours[nearest]).sum(axis=1) < 40))


@pytest.mark.parametrize(
    ("obj_id", "turn_deg"),
    [(1, 180), (4, 180), (17, 180), (2, 120), (3, 120), (8, 180), (13, 180)],
)
def test_distinct_prints_break_the_repeating_prints_symmetry(obj_id, turn_deg):
    a = np.deg2rad(turn_deg)
    Rz = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    repeating = _colour_kept_under(obj_id, "repeating", Rz)
    distinct = _colour_kept_under(obj_id, "distinct", Rz)
    # Boxes turned 180 deg, cans 120 deg, bottles 180 deg look alike with repeating prints.
    assert repeating > 0.84
    assert distinct < repeating - 0.02
    # Only the colours differ: the geometry (and so the CAD points) is the same.
    np.testing.assert_array_equal(build_object_mesh(obj_id, "distinct").vertices,
                                  build_object_mesh(obj_id).vertices)  # fmt: skip


def test_texture_style_is_checked_and_written_into_the_meshes(tmp_path):
    with pytest.raises(ValueError, match=r"texture_style must be one of.*'plain'"):
        SyntheticConfig(texture_style="plain")
    with pytest.raises(ValueError, match="texture_style"):
        build_object_mesh(1, "plain")
    root = generate_dataset(tmp_path, tiny_config(num_train_frames=1, num_val_frames=0,
                            num_test_frames=0, texture_style="distinct", object_ids=(1, 2)),
                            workers=1, progress=False)  # fmt: skip
    written = trimesh.load(root / "objects" / OBJECTS[1].name / "textured.ply", process=False)
    expected = build_object_mesh(1, "distinct").visual.face_colors
    assert np.array_equal(written.visual.face_colors, expected)
    assert not np.array_equal(written.visual.face_colors, build_object_mesh(1).visual.face_colors)


def test_resting_pose_and_table_probability_are_checked():
    with pytest.raises(ValueError, match=r"resting_pose must be one of.*'sideways'"):
        SyntheticConfig(resting_pose="sideways")
    with pytest.raises(ValueError, match=r"table_probability must be in \[0, 1\], got 1.5"):
        SyntheticConfig(table_probability=1.5)
    with pytest.raises(ValueError, match="resting_pose"):
        sample_scene(np.random.default_rng(0), camera_intrinsics(160, 120), (160, 120), [1],
                     (1, 1), resting_pose="Upright")  # fmt: skip


def _object_up_along_table_normal(resting_pose: str, seeds=range(6)) -> dict[str, list[float]]:
    """|cos| between each object's z axis and the table normal, per family, in table scenes."""
    out: dict[str, list[float]] = {}
    K = camera_intrinsics(160, 120)
    for seed in seeds:
        scene = sample_scene(np.random.default_rng(seed), K, (160, 120), sorted(OBJECTS), (3, 6),
                             table_probability=1.0, resting_pose=resting_pose)  # fmt: skip
        table = scene.backgrounds[0]
        normal = np.cross(table.u, table.v)
        for obj_id, T in scene.poses.items():
            out.setdefault(OBJECTS[obj_id].family, []).append(abs(float(T[:3, 2] @ normal)))
    return out


def test_upright_objects_stand_on_their_base_and_markers_lie_down():
    upright = _object_up_along_table_normal("upright")
    for family, cosines in upright.items():
        expected = 0.0 if family == "marker" else 1.0
        np.testing.assert_allclose(cosines, expected, atol=1e-9, err_msg=family)
    # The default lets boxes, cans and bottles rest on any face: some lie on their side.
    any_face = _object_up_along_table_normal("any_face")
    lying = [c for f in ("box", "can", "bottle") for c in any_face[f] if c < 0.5]
    assert len(lying) >= 5


def test_default_table_layout_is_the_original_scenes():
    K = camera_intrinsics(160, 120)
    for seed in range(4):
        a = sample_scene(np.random.default_rng(seed), K, (160, 120), sorted(OBJECTS), (3, 6), 1.0,
                         "upright")  # fmt: skip
        b = sample_scene(np.random.default_rng(seed), K, (160, 120), sorted(OBJECTS), (3, 6), 1.0,
                         "upright", table_layout=TableLayout())  # fmt: skip
        assert a.poses.keys() == b.poses.keys()
        assert all(np.array_equal(a.poses[i], b.poses[i]) for i in a.poses)
        assert np.array_equal(a.backgrounds[0].origin, b.backgrounds[0].origin)


def test_table_ending_behind_carries_every_object_and_ends_close_behind_them():
    """With ``back_margin_m`` the table's far edge lies within the margin behind the farthest
    footprint (seen from the camera), and every object stands on the table."""
    K = camera_intrinsics(160, 120)
    layout = TableLayout(elevation_deg=(5, 35), back_margin_m=(0.0, 0.1))
    for seed in range(6):
        scene = sample_scene(np.random.default_rng(seed), K, (160, 120), sorted(OBJECTS), (3, 6),
                             1.0, "upright", table_layout=layout)  # fmt: skip
        table = scene.backgrounds[0]
        along = []
        for obj_id, T in scene.poses.items():
            a, b = (T[:3, 3] - table.origin) @ table.u, (T[:3, 3] - table.origin) @ table.v
            assert abs(a) <= table.half_size[0] and abs(b) <= table.half_size[1], obj_id
            along.append(a)
        # The far edge: the farthest footprint's edge (at most half the largest object's
        # diagonal, 0.17 m, beyond its centre) plus the margin.
        assert 0.0 <= table.half_size[0] - max(along) <= 0.17 + 0.1


def test_markers_stand_with_the_standing_probability():
    def marker_cosines(p: float) -> list[float]:
        K = camera_intrinsics(160, 120)
        out = []
        for seed in range(12):
            scene = sample_scene(np.random.default_rng(seed), K, (160, 120), [10, 11, 12, 1],
                                 (4, 4), 1.0, "upright",
                                 table_layout=TableLayout(marker_standing_probability=p))  # fmt: skip
            normal = np.cross(scene.backgrounds[0].u, scene.backgrounds[0].v)
            out += [abs(float(T[:3, 2] @ normal)) for i, T in scene.poses.items() if i >= 10]
        return out

    np.testing.assert_allclose(marker_cosines(0.0), 0.0, atol=1e-9)
    np.testing.assert_allclose(marker_cosines(1.0), 1.0, atol=1e-9)
    half = np.round(marker_cosines(0.5))
    assert 0.2 < half.mean() < 0.8


# ---------------------------------------------------------------- layout


def test_layout_files_meta_and_lists(tiny_root):
    cfg = tiny_config()
    for split in ("train", "val", "test"):
        listed = (tiny_root / "config" / f"{split}_data_list.txt").read_text().split()
        assert listed == frame_ids(cfg, split)
        for frame in listed:
            paths = frame_paths(tiny_root, frame)
            assert all(p.is_file() for p in paths.values()), frame
            meta = json.loads(paths["meta"].read_text())
            assert set(meta) >= {"objects", "object_poses", "intrinsic", "distortion"}
            assert all(isinstance(i, int) for i in meta["objects"])
            assert sorted(meta["object_poses"]) == sorted(str(i) for i in meta["objects"])
            label = cv2.imread(str(paths["label"]), cv2.IMREAD_UNCHANGED)
            assert label.dtype == np.uint16 and label.shape == (120, 160)
            assert set(meta["objects"]) == set(np.unique(label).tolist()) - {0}
            conf = cv2.imread(str(paths["confidence"]), cv2.IMREAD_UNCHANGED)
            assert conf.dtype == np.uint8 and conf.max() <= 2
            rgb = cv2.imread(str(paths["color"]))
            assert rgb.shape == (120, 160, 3) and rgb.std() > 10  # textured, not black
    with open(tiny_root / "config" / "objectids.csv") as f:
        rows = list(csv.reader(f))
    assert rows[0] == ["id", "name"]
    assert {int(i): n for i, n in rows[1:]} == RELEASE_OBJECTS
    for name in RELEASE_OBJECTS.values():
        pts = np.loadtxt(tiny_root / "objects" / name / "points.xyz")
        assert pts.shape == (300, 3)
        mesh = trimesh.load(tiny_root / "objects" / name / "textured.ply")
        assert len(mesh.faces) > 100
    assert dataset_is_complete(tiny_root, cfg)
    assert not dataset_is_complete(tiny_root, tiny_config(seed=4))
    info = json.loads((tiny_root / "generator_config.json").read_text())
    assert info["complete"] and info["config_hash"] == config_hash(cfg)
    assert SyntheticConfig.from_dict(info["config"]) == cfg
    assert info["generator_version"]


def test_small_objects_are_dropped_from_meta_and_label(tmp_path):
    cfg = tiny_config(num_train_frames=3, num_val_frames=0, num_test_frames=0,
                      min_visible_fraction=0.02)  # fmt: skip
    root = generate_dataset(tmp_path, cfg, workers=1, progress=False)
    for frame in frame_ids(cfg, "train"):
        paths = frame_paths(root, frame)
        meta = json.loads(paths["meta"].read_text())
        ids, counts = np.unique(cv2.imread(str(paths["label"]), cv2.IMREAD_UNCHANGED),
                                return_counts=True)  # fmt: skip
        listed = {int(i): int(c) for i, c in zip(ids, counts) if i > 0}
        assert set(listed) == set(meta["objects"])
        assert all(c >= 0.02 * 160 * 120 for c in listed.values())


def test_the_loader_reads_every_split(tiny_root):
    from dttd.data import DTTDMobileDataset

    total = 0
    for split in ("train", "val", "test"):
        ds = DTTDMobileDataset(tiny_root, f"config/{split}_data_list.txt", num_points=64,
                               crop_size=32, progress=False, index_cache=False,
                               min_valid_pixels=1)  # fmt: skip
        total += len(ds)
        sample = ds[0]
        assert sample["frame"].startswith(f"synthetic_{split}/")
        assert np.isfinite(float(sample["depth_add"]))  # the clean depth is found and used
    assert ds.num_classes >= 19 and len(ds.eval_model_points) == 18
    assert total >= 6


def test_cli_help_and_run(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        cli_main(["--help"])
    assert exc.value.code == 0 and "--strength" in capsys.readouterr().out
    cli_main(["--root", str(tmp_path), "--train", "1", "--val", "0", "--test", "1", "--width",
              "96", "--height", "72", "--strength", "0.5", "--workers", "1", "--no-progress"])  # fmt: skip
    info = json.loads((tmp_path / "generator_config.json").read_text())
    assert info["config"]["lidar"]["strength"] == 0.5 and info["config"]["width"] == 96
    assert (tmp_path / "config" / "test_data_list.txt").read_text().strip()


# ---------------------------------------------------------------- determinism, resuming


def test_same_seed_same_bytes_regardless_of_workers(tiny_root, tmp_path):
    again = generate_dataset(tmp_path / "one_worker", tiny_config(), workers=1, progress=False)
    assert all_files(again) == all_files(tiny_root)


def test_different_seed_gives_different_frames(tiny_root, tmp_path):
    other = generate_dataset(tmp_path / "seed4", tiny_config(seed=4), workers=1, progress=False)
    frame = "synthetic_train/data/00000"
    for key in ("color", "depth", "label"):
        a = frame_paths(tiny_root, frame)[key].read_bytes()
        assert a != frame_paths(other, frame)[key].read_bytes()
    # Objects are the same for every seed.
    assert (tiny_root / "objects" / "apple" / "points.xyz").read_bytes() == (
        other / "objects" / "apple" / "points.xyz"
    ).read_bytes()


def test_resume_regenerates_only_incomplete_frames(tmp_path):
    cfg = tiny_config()
    root = generate_dataset(tmp_path, cfg, workers=1, progress=False)
    before = all_files(root)
    stamps = {p: p.stat().st_mtime_ns for p in root.rglob("*_color.jpg")}
    # Frame A lost everything; frame B crashed after its images but before its meta, leaving a
    # stray temporary file: both must be regenerated and nothing else touched.
    lost, crashed = "synthetic_train/data/00001", "synthetic_test/data/00000"
    for p in frame_paths(root, lost).values():
        p.unlink()
    frame_paths(root, crashed)["meta"].unlink()
    stray = temporary_path(frame_paths(root, crashed)["depth"])
    stray.write_bytes(b"half-written")
    assert not dataset_is_complete(root, cfg)
    generate_dataset(root, cfg, workers=2, progress=False)
    assert not stray.exists()
    assert all_files(root) == before
    redone = {frame_paths(root, f)["color"] for f in (lost, crashed)}
    untouched = {p: t for p, t in stamps.items() if p not in redone}
    assert len(untouched) == len(stamps) - 2
    crashed_color = frame_paths(root, crashed)["color"]
    assert crashed_color.stat().st_mtime_ns != stamps[crashed_color]  # rewritten, not trusted
    assert all(p.stat().st_mtime_ns == t for p, t in untouched.items())


def test_root_with_another_config_is_refused(tiny_root):
    with pytest.raises(ValueError, match=r"generator_config\.json.*config hash"):
        generate_dataset(tiny_root, tiny_config(seed=99), workers=1, progress=False)


# ---------------------------------------------------------------- geometry


def _surface_distance(obj_id: int, pts_obj: np.ndarray) -> np.ndarray:
    """Distance of object-frame points to the surface of a box or can (analytic)."""
    ext = build_object_mesh(obj_id).extents
    if OBJECTS[obj_id].shape == "box":
        return np.abs((np.abs(pts_obj) - ext / 2).max(axis=1))
    radial = np.hypot(pts_obj[:, 0], pts_obj[:, 1]) - ext[0] / 2
    return np.abs(np.maximum(radial, np.abs(pts_obj[:, 2]) - ext[2] / 2))


def test_clean_depth_backprojects_onto_the_posed_meshes(tmp_path):
    boxes_and_cans = [i for i, s in OBJECTS.items() if s.shape in ("box", "cylinder")]
    cfg = tiny_config(num_train_frames=4, num_val_frames=0, num_test_frames=0, width=200,
                      height=150, object_ids=tuple(boxes_and_cans),
                      lidar=LidarNoiseConfig(strength=0.0))  # fmt: skip
    root = generate_dataset(tmp_path, cfg, workers=1, progress=False)
    checked = 0
    for frame in frame_ids(cfg, "train"):
        paths = frame_paths(root, frame)
        meta = json.loads(paths["meta"].read_text())
        K = np.array(meta["intrinsic"])
        depth, clean = read_depth(paths["depth"]), read_depth(paths["depth_clean"])
        assert np.array_equal(depth, clean)  # strength 0: the measured depth is the clean one
        label = cv2.imread(str(paths["label"]), cv2.IMREAD_UNCHANGED)
        for key, T in meta["object_poses"].items():
            v, u = np.nonzero((label == int(key)) & (depth > 0))
            pts = backproject_np(depth[v, u], K, v.astype(float), u.astype(float))
            T = np.array(T)
            obj = (pts - T[:3, 3]) @ T[:3, :3]  # camera -> object frame
            dist = _surface_distance(int(key), obj)
            # Millimetre depth quantisation moves a point by <= 0.5 mm along its ray.
            assert np.percentile(dist, 99) < 0.002, (frame, key)
            checked += 1
    assert checked >= 8


def test_the_generator_without_embree_says_which_extra_installs_it(monkeypatch):
    import sys

    from dttd.data.synthetic import render

    render._object_bvh.cache_clear()
    monkeypatch.setitem(sys.modules, "embreex", None)  # as if the extra were not installed
    with pytest.raises(ImportError, match=r"\.\[synthetic\]"):
        render._object_bvh(0)
    render._object_bvh.cache_clear()
