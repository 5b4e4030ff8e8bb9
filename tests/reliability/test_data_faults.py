"""Data faults, DTTD-Mobile layout (the synthetic data's too): every file type truncated, empty,
of the wrong size / dtype / units, with missing keys, unlisted ids, non-rotation or NaN poses,
NaN depth, objects without valid pixels, bad split lists, stale caches.

Each test is one case of the reliability harness (``fault_case``): a clear error naming the
file, or a skip that the dataset counts in ``dataset.skipped``, or a survived fault.
"""

from __future__ import annotations

import json
import logging

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from dttd.data import DatasetError
from dttd.data.dttd_mobile import write_frame
from dttd.data.transforms import CropData, build_sample
from dttd.geometry import is_rotation_np

from .data_fixtures import (
    FRAME0,
    TRAIN,
    copy_tree,
    dttd,
    dttd_files,
    edit_json,
    format_fixtures,
    named_error,
    run_property,
)

PROPERTY = settings(
    max_examples=15,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    """Frames 00000 (train list: objects 1, 2, 3) and 00001 (test list)."""
    return format_fixtures.write_dttd_tree(tmp_path_factory.mktemp("dttd-template"), n_frames=2)


@pytest.fixture
def tree(template, tmp_path):
    return copy_tree(template, tmp_path / "tree")


def _read_u16(path):
    return cv2.imread(str(path), cv2.IMREAD_UNCHANGED)


# --------------------------------------------------------------------------------------------
# Truncated and empty files


@pytest.mark.parametrize("key", ["color", "depth", "label", "meta"])
def test_truncated_at_random_lengths(fault_case, tree, key):
    path = dttd_files(tree)[key]
    original = path.read_bytes()
    seen = []

    @PROPERTY
    @given(n=st.integers(0, len(original) - 1))
    def prop(n):
        path.write_bytes(original[:n])
        try:
            seen.append(named_error(lambda: dttd(tree), DatasetError, [path]))
        finally:
            path.write_bytes(original)

    kind = {"color": "colour JPEG", "depth": "depth PNG", "label": "label PNG", "meta": "meta.json"}
    run_property(
        fault_case,
        f"{kind[key]} truncated at random lengths",
        prop,
        lambda: f"{len(seen)} random truncations, all named the file; e.g. {seen[-1][-90:]}",
    )


def test_truncated_clean_depth(fault_case, tree):
    path = dttd_files(tree)["depth_clean"]
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with fault_case.expect_error("depth_clean PNG truncated", DatasetError, mentions=[path]):
        dttd(tree)


@pytest.mark.parametrize("key", ["color", "depth", "label", "meta", "points", "objectids", "split"])
def test_empty_file(fault_case, tree, key):
    path = {
        "points": tree / "objects" / "tuna_can_modified" / "points.xyz",
        "objectids": tree / "config" / "objectids.csv",
        "split": tree / TRAIN,
    }.get(key) or dttd_files(tree)[key]
    path.write_bytes(b"")
    name = {"color": "colour JPEG", "depth": "depth PNG", "label": "label PNG", "meta": "meta.json",
            "points": "points.xyz", "objectids": "objectids.csv", "split": "split list"}[key]  # fmt: skip
    with fault_case.expect_error(f"{name} empty (0 bytes)", DatasetError, [path]):
        dttd(tree)


def test_points_truncated_mid_line(fault_case, tree):
    path = tree / "objects" / "mac_cheese_modified" / "points.xyz"
    lines = path.read_text().splitlines()

    @PROPERTY
    @given(line=st.integers(0, len(lines) - 1), field=st.integers(0, 1), cut=st.integers(1, 8))
    def prop(line, field, cut):
        # cut inside the first two fields of a line: the last line is left with < 3 columns
        fields = lines[line].split()
        head = " ".join([*fields[:field], fields[field][:cut]])
        path.write_text("\n".join([*lines[:line], head]))
        try:
            named_error(lambda: dttd(tree), DatasetError, [path])
        finally:
            path.write_text("\n".join(lines))

    run_property(
        fault_case,
        "points.xyz truncated mid-line",
        prop,
        "random cuts inside a line, all named the file (a cut exactly at a line end leaves a "
        "valid, shorter file: not detectable in this text format)",
    )


def test_objectids_truncated(fault_case, tree):
    path = tree / "config" / "objectids.csv"
    original = path.read_bytes()

    @PROPERTY
    @given(n=st.integers(0, len(original) - 2))
    def prop(n):
        path.write_bytes(original[:n])
        try:
            named_error(lambda: dttd(tree), DatasetError, [path])
        finally:
            path.write_bytes(original)

    run_property(
        fault_case,
        "objectids.csv truncated at random lengths",
        prop,
        "every truncation refused naming objectids.csv (cut names, missing ids, no header)",
    )


def test_split_truncated(fault_case, tree):
    path = tree / "config" / "both.txt"
    frames = ["scene1/data/00000", "scene1/data/00001"]
    text = "".join(f"{f}\n" for f in frames)
    outcomes = {"error": 0, "shorter list": 0}

    @PROPERTY
    @given(n=st.integers(0, len(text) - 1))
    def prop(n):
        path.write_text(text[:n])
        try:
            ds = dttd(tree, path)
        except DatasetError as e:
            assert path.name in str(e), str(e)
            outcomes["error"] += 1
        else:  # a cut at a line end: a valid, shorter list
            assert ds.frames == frames[: len(ds.frames)], ds.frames
            outcomes["shorter list"] += 1

    run_property(
        fault_case,
        "split list truncated at random lengths",
        prop,
        lambda: (
            f"{outcomes['error']} cuts refused naming the list; {outcomes['shorter list']} "
            "cut at a line end read as a valid shorter list (not detectable)"
        ),
    )


# --------------------------------------------------------------------------------------------
# Wrong dimensions and dtype


def test_depth_other_size(fault_case, tree):
    path = dttd_files(tree)["depth"]
    d = _read_u16(path)
    cv2.imwrite(str(path), cv2.resize(d, (d.shape[1] // 2, d.shape[0] // 2)))
    with fault_case.expect_error(
        "depth PNG of another size than the label", DatasetError, [path, "label"]
    ):
        dttd(tree)


def test_colour_other_size(fault_case, tree):
    path = dttd_files(tree)["color"]
    rgb = cv2.imread(str(path))
    cv2.imwrite(str(path), cv2.resize(rgb, (rgb.shape[1] + 8, rgb.shape[0])))
    with fault_case.expect_error(
        "colour JPEG of another size than the label", DatasetError, [path]
    ):
        dttd(tree)


def test_colour_greyscale(fault_case, tree):
    path = dttd_files(tree)["color"]
    cv2.imwrite(str(path), cv2.imread(str(path), cv2.IMREAD_GRAYSCALE))
    with fault_case.expect_error("colour JPEG greyscale", DatasetError, [path], match="channel"):
        dttd(tree)


def test_depth_three_channels(fault_case, tree):
    path = dttd_files(tree)["depth"]
    d = _read_u16(path)
    cv2.imwrite(str(path), np.dstack([d, d, d]))
    with fault_case.expect_error("depth PNG with 3 channels", DatasetError, [path]):
        dttd(tree)


def test_depth_8bit(fault_case, tree):
    path = dttd_files(tree)["depth"]
    cv2.imwrite(str(path), (_read_u16(path) // 10).astype(np.uint8))
    with fault_case.expect_error("depth PNG 8-bit, not uint16", DatasetError, [path], "uint16"):
        dttd(tree)


def test_label_rgb(fault_case, tree):
    path = dttd_files(tree)["label"]
    lab = _read_u16(path).astype(np.uint8)
    cv2.imwrite(str(path), np.dstack([lab, lab, lab]))
    with fault_case.expect_error("label PNG with 3 channels", DatasetError, [path]):
        dttd(tree)


def test_clean_depth_other_size(fault_case, tree):
    path = dttd_files(tree)["depth_clean"]
    d = _read_u16(path)
    cv2.imwrite(str(path), d[:-4])
    with fault_case.expect_error("depth_clean PNG of another size", DatasetError, [path]):
        dttd(tree)


@pytest.mark.parametrize(
    ("case", "key", "value"),
    [
        ("meta 'intrinsic' 3x4", "intrinsic", [[300.0, 0, 160, 0], [0, 300, 120, 0], [0, 0, 1, 0]]),
        (
            "meta 'intrinsic' with a string",
            "intrinsic",
            [[300.0, 0, 160], [0, "f", 120], [0, 0, 1]],
        ),
        ("meta pose 3x4, not 4x4", "pose", "3x4"),
        ("meta 'objects' not a list", "objects", {"1": 1}),
        ("meta 'objects' with a non-integer id", "objects", [1, 2.5, 3]),
        ("meta 'object_poses' a list", "object_poses", [[1, 2]]),
        ("meta.json a list, not an object", None, None),
    ],
)
def test_meta_wrong_shape_or_type(fault_case, tree, case, key, value):
    path = dttd_files(tree)["meta"]

    def change(m):
        if value == "3x4":
            m["object_poses"]["1"] = m["object_poses"]["1"][:3]
        else:
            m[key] = value

    if key is None:
        path.write_text(f"[{path.read_text()}]")
    else:
        edit_json(path, change)
    with fault_case.expect_error(case, DatasetError, [path]):
        dttd(tree)


def test_points_two_columns(fault_case, tree):
    path = tree / "objects" / "tomato_can_modified" / "points.xyz"
    path.write_text("0.01 0.02\n0.03 0.04\n")
    with fault_case.expect_error("points.xyz with 2 columns", DatasetError, [path]):
        dttd(tree)


def test_random_garbage_in_meta(fault_case, tree):
    path = dttd_files(tree)["meta"]
    original = path.read_text()
    json_values = st.recursive(
        st.none() | st.booleans() | st.integers(-5, 5) | st.floats() | st.text(max_size=4),
        lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=2), inner),
        max_leaves=10,
    )
    counts = {"refused": 0, "valid": 0}

    @PROPERTY
    @given(key=st.sampled_from(["objects", "object_poses", "intrinsic"]), value=json_values)
    def prop(key, value):
        edit_json(path, lambda m: m.__setitem__(key, value))
        try:
            dttd(tree)
            counts["valid"] += 1  # the random value happened to be valid (e.g. objects = [1])
        except DatasetError as e:
            assert path.name in str(e) or "no usable object instance" in str(e), str(e)
            counts["refused"] += 1
        finally:
            path.write_text(original)

    run_property(
        fault_case,
        "random JSON values for meta keys",
        prop,
        lambda: (
            f"{counts['refused']} random values refused naming the meta file, "
            f"{counts['valid']} happened to be valid; no other exception"
        ),
    )


# --------------------------------------------------------------------------------------------
# Wrong units


def _scale_depth(path, factor):
    d = _read_u16(path).astype(np.float64) * factor
    cv2.imwrite(str(path), np.clip(np.round(d), 0, 65535).astype(np.uint16))


@pytest.mark.parametrize(
    ("case", "factor"),
    [
        ("depth PNG in metres (all values < 10)", 0.001),
        ("depth PNG in centimetres (x0.1)", 0.1),
        ("depth PNG in 0.1 mm (x10)", 10.0),
    ],
)
def test_depth_wrong_units(fault_case, tree, case, factor):
    path = dttd_files(tree)["depth"]
    _scale_depth(path, factor)
    with fault_case.expect_error(case, DatasetError, [path], match="units"):
        dttd(tree, min_valid_pixels=1)


def test_depth_in_metres_all_objects_skipped(fault_case, tree):
    # no instance reaches the per-object check, the frame-level one still sees the units
    path = dttd_files(tree)["depth"]
    _scale_depth(path, 0.001)
    with fault_case.expect_error(
        "depth PNG in metres, objects too small to check", DatasetError, [path], match="metres"
    ):
        dttd(tree, min_valid_pixels=10**6)


def test_pose_translation_in_mm(fault_case, tree):
    path = dttd_files(tree)["meta"]

    def change(m):
        for T in m["object_poses"].values():
            for row in T[:3]:
                row[3] *= 1000.0

    edit_json(path, change)
    with fault_case.expect_error(
        "pose translations in millimetres", DatasetError, [path], match="units"
    ):
        dttd(tree)


def test_points_in_mm(fault_case, tree):
    path = tree / "objects" / "tuna_can_modified" / "points.xyz"
    np.savetxt(path, np.loadtxt(path) * 1000.0, fmt="%.3f")
    with fault_case.expect_error("points.xyz in millimetres", DatasetError, [path], "metres"):
        dttd(tree)


# --------------------------------------------------------------------------------------------
# Missing keys, unlisted ids


@pytest.mark.parametrize("key", ["objects", "object_poses", "intrinsic"])
def test_meta_missing_key(fault_case, tree, key):
    path = dttd_files(tree)["meta"]
    edit_json(path, lambda m: m.pop(key))
    with fault_case.expect_error(f"meta.json missing '{key}'", DatasetError, [path, key]):
        dttd(tree)


def test_meta_missing_pose_of_labelled_object(fault_case, tree):
    path = dttd_files(tree)["meta"]
    edit_json(path, lambda m: m["object_poses"].pop("2"))
    with fault_case.expect_error(
        "meta.json without the pose of a labelled object", DatasetError, [path, "object 2"]
    ):
        dttd(tree)


def test_objectids_without_name_column(fault_case, tree):
    path = tree / "config" / "objectids.csv"
    path.write_text("id,label\n1,mac_cheese_modified\n")
    with fault_case.expect_error("objectids.csv without 'name' column", DatasetError, [path]):
        dttd(tree)


def test_objectids_duplicate_id(fault_case, tree):
    path = tree / "config" / "objectids.csv"
    path.write_text(path.read_text() + "2,pear\n")
    with fault_case.expect_error("objectids.csv lists an id twice", DatasetError, [path], "twice"):
        dttd(tree)


def test_label_id_not_in_meta_objects(fault_case, tree):
    edit_json(dttd_files(tree)["meta"], lambda m: m.__setitem__("objects", [1, 3]))
    ds = dttd(tree)
    fault_case.skipped(
        "label id not listed in meta 'objects'",
        counted=ds.skipped.get("not_in_meta_objects", 0),
        expected=1,
        detail=f"skipped and counted in dataset.skipped: {ds.skipped}; {len(ds)} instances left",
    )
    assert sorted(r.obj_id for r in ds.records) == [0, 2]


def test_label_id_not_in_objectids(fault_case, tree):
    (tree / "config" / "objectids.csv").write_text(
        "id,name\n1,mac_cheese_modified\n3,tuna_can_modified\n"
    )
    label = dttd_files(tree)["label"]
    with fault_case.expect_error(
        "label id not in objectids.csv", DatasetError, [label, "objectids.csv", "id 2"]
    ):
        dttd(tree)


def test_missing_model_points(fault_case, tree):
    (tree / "objects" / "tomato_can_modified" / "points.xyz").unlink()
    with fault_case.expect_error(
        "points.xyz missing for a labelled class",
        DatasetError,
        ["tomato_can_modified", "objectids.csv"],
    ):
        dttd(tree)


# --------------------------------------------------------------------------------------------
# Poses that are not rotations, NaN in poses


def _set_rotation(path, obj, R):
    def change(m):
        T = np.array(m["object_poses"][str(obj)], dtype=float)
        T[:3, :3] = R
        m["object_poses"][str(obj)] = T.tolist()

    edit_json(path, change)


def test_random_non_rotations(fault_case, tree):
    path = dttd_files(tree)["meta"]
    original = path.read_text()
    R0 = np.array(json.loads(original)["object_poses"]["1"])[:3, :3]
    entry = st.floats(-1.0, 1.0, allow_nan=False)

    @PROPERTY
    @given(
        kind=st.sampled_from(["random", "scaled", "sheared", "reflected"]),
        values=st.lists(entry, min_size=9, max_size=9),
        scale=st.floats(1.01, 3.0) | st.floats(0.1, 0.99),
    )
    def prop(kind, values, scale):
        A = np.array(values).reshape(3, 3)
        R = {
            "random": A,
            "scaled": R0 * scale,
            "sheared": R0 @ (np.eye(3) + 0.05 * np.triu(A, 1) + 0.05 * np.eye(3) * (scale > 1)),
            "reflected": R0 @ np.diag([1.0, 1.0, -1.0]),
        }[kind]
        assume(not is_rotation_np(R, atol=1e-3))
        _set_rotation(path, 1, R)
        try:
            named_error(lambda: dttd(tree), DatasetError, [path, "object 1"])
        finally:
            path.write_text(original)

    run_property(
        fault_case,
        "random non-rotation matrices as poses",
        prop,
        "random, scaled, sheared and reflected (det -1) matrices: all refused naming the meta "
        "file and the object",
    )


def test_pose_last_row(fault_case, tree):
    path = dttd_files(tree)["meta"]
    edit_json(path, lambda m: m["object_poses"]["3"][3].__setitem__(0, 0.5))
    with fault_case.expect_error("pose 4x4 last row not 0 0 0 1", DatasetError, [path, "object 3"]):
        dttd(tree)


def test_pose_behind_camera(fault_case, tree):
    path = dttd_files(tree)["meta"]
    edit_json(path, lambda m: m["object_poses"]["2"][2].__setitem__(3, -0.6))
    with fault_case.expect_error(
        "object behind the camera (z < 0)", DatasetError, [path, "object 2"], match="behind"
    ):
        dttd(tree)


@pytest.mark.parametrize(
    ("case", "row", "col", "value"),
    [
        ("NaN in a pose rotation", 0, 0, float("nan")),
        ("NaN in a pose translation", 1, 3, float("nan")),
        ("Infinity in a pose translation", 2, 3, float("inf")),
    ],
)
def test_nan_in_pose(fault_case, tree, case, row, col, value):
    path = dttd_files(tree)["meta"]
    edit_json(path, lambda m: m["object_poses"]["1"][row].__setitem__(col, value))
    with fault_case.expect_error(case, DatasetError, [path, "object 1"], match="non-finite"):
        dttd(tree)


def test_nan_in_intrinsic(fault_case, tree):
    path = dttd_files(tree)["meta"]
    edit_json(path, lambda m: m["intrinsic"][0].__setitem__(0, float("nan")))
    with fault_case.expect_error("NaN in meta 'intrinsic'", DatasetError, [path, "intrinsic"]):
        dttd(tree)


def test_nan_in_points(fault_case, tree):
    path = tree / "objects" / "mac_cheese_modified" / "points.xyz"
    path.write_text(path.read_text().replace("\n", "\nnan 0.0 0.0\n", 1))
    with fault_case.expect_error("NaN in points.xyz", DatasetError, [path], "non-finite"):
        dttd(tree)


# --------------------------------------------------------------------------------------------
# NaN in depth, objects without valid pixels


def test_nan_depth_written_is_missing(fault_case, tree):
    """A depth map with NaN / inf regions (the writer's input) is stored as 0 = no measurement:
    the instance keeps only its finite pixels, every sampled point is finite."""
    files = dttd_files(tree)
    meta = json.loads(files["meta"].read_text())
    rgb = cv2.cvtColor(cv2.imread(str(files["color"])), cv2.COLOR_BGR2RGB)
    label = _read_u16(files["label"])
    depth = _read_u16(files["depth"]).astype(np.float64) / 1000.0
    clean = _read_u16(files["depth_clean"]).astype(np.float64) / 1000.0
    rows = np.nonzero((label == 1).any(axis=1))[0]
    depth[rows[: len(rows) // 2]] = np.nan  # the top half of object 1
    depth[rows[-1]] = np.inf
    write_frame(
        tree,
        FRAME0,
        rgb=rgb,
        depth_m=depth,
        label=label,
        poses={int(k): np.array(v) for k, v in meta["object_poses"].items()},
        intrinsic=np.array(meta["intrinsic"]),
        depth_clean_m=clean,
    )
    ds = dttd(tree)
    rec = next(r for r in ds.records if r.obj_id == 0)
    expected = int(np.count_nonzero((label == 1) & np.isfinite(depth) & (depth > 0)))
    samples = [ds[i] for i in range(len(ds))]
    ok = (
        rec.n_valid == expected
        and all(bool(s["points"].isfinite().all()) for s in samples)
        and all(bool(s["depth_add"].isfinite()) for s in samples)
    )
    fault_case.recovered(
        "NaN / inf depth written: stored as missing",
        ok,
        f"object 1 keeps {rec.n_valid} of {int((label == 1).sum())} pixels (the finite ones); "
        "all points and depth-ADD finite",
    )


def test_nan_inf_depth_in_crop_never_sampled(fault_case):
    @PROPERTY
    @given(
        seed=st.integers(0, 2**16),
        bad_fraction=st.floats(0.0, 1.0),
        value=st.sampled_from([np.nan, np.inf, -np.inf, -1.0]),
    )
    def prop(seed, bad_fraction, value):
        rng = np.random.default_rng(seed)
        depth = rng.uniform(0.3, 1.5, (24, 24)).astype(np.float32)
        depth[rng.random((24, 24)) < bad_fraction] = value
        crop = CropData(
            rgb=rng.integers(0, 255, (24, 24, 3), dtype=np.uint8),
            depth_m=depth,
            mask=np.ones((24, 24), bool),
            box=(0, 24, 0, 24),
        )
        kwargs = dict(
            K=format_fixtures.DTTD_K, R=np.eye(3), t=np.array([0, 0, 0.5]), obj_id=0,
            model_points=np.zeros((5, 3), np.float32), frame="f", num_points=32,
            crop_size=16, rng=rng,
        )  # fmt: skip
        if not np.any(np.isfinite(depth) & (depth > 0)):
            with pytest.raises(ValueError, match="no pixel"):
                build_sample(crop, **kwargs)
            return
        sample = build_sample(crop, **kwargs)
        assert sample["points"].isfinite().all()

    run_property(
        fault_case,
        "NaN / inf / negative depth in a crop",
        prop,
        "random fractions of NaN, inf, negative depth: never sampled, all points finite (a crop "
        "with no valid pixel raises, and such instances are skipped at index time)",
        outcome="recovered",
    )


def test_object_without_valid_depth(fault_case, tree):
    files = dttd_files(tree)
    d, label = _read_u16(files["depth"]), _read_u16(files["label"])
    d[label == 2] = 0
    cv2.imwrite(str(files["depth"]), d)
    ds = dttd(tree, min_valid_pixels=0)
    fault_case.skipped(
        "object with no valid depth pixel",
        counted=ds.skipped.get("too_few_valid_pixels", 0),
        expected=1,
        detail=f"skipped even with min_valid_pixels=0, counted: {ds.skipped}",
    )


def test_object_below_min_valid_pixels(fault_case, tree):
    path = dttd_files(tree)["label"]
    label = _read_u16(path)
    keep = np.argwhere(label == 3)[:5]
    label[label == 3] = 0
    label[tuple(keep.T)] = 3
    cv2.imwrite(str(path), label)
    ds = dttd(tree, min_valid_pixels=10)
    fault_case.skipped(
        "object with fewer than min_valid_pixels",
        counted=ds.skipped.get("too_few_valid_pixels", 0),
        expected=1,
        detail=f"5 pixels < min_valid_pixels=10: skipped and counted {ds.skipped}",
    )


def test_every_instance_skipped(fault_case, tree):
    with fault_case.expect_error(
        "every instance skipped (empty index)", DatasetError, [tree / TRAIN], "no usable"
    ):
        dttd(tree, min_valid_pixels=10**6)


def test_skips_are_reported(fault_case, tree, caplog):
    edit_json(dttd_files(tree)["meta"], lambda m: m.__setitem__("objects", [1, 3]))
    with caplog.at_level(logging.WARNING, logger="dttd.data.instances"):
        dttd(tree)
    warned = [r for r in caplog.records if "not_in_meta_objects" in r.getMessage()]
    fault_case.recovered(
        "skips reported in the log",
        bool(warned),
        "a WARNING names the skip reasons and counts: "
        + (warned[0].getMessage()[-80:] if warned else "none"),
    )


# --------------------------------------------------------------------------------------------
# Split lists


def test_split_names_missing_frame(fault_case, tree):
    path = tree / "config" / "gap.txt"
    path.write_text("scene1/data/00000\nscene1/data/00042\n")
    with fault_case.expect_error(
        "split list names a missing frame", DatasetError, [path, "scene1/data/00042", "line 2"]
    ):
        dttd(tree, path)


def test_split_frame_without_colour(fault_case, tree):
    path = dttd_files(tree)["color"]
    path.unlink()
    with fault_case.expect_error("frame without its colour JPEG", DatasetError, [path], "missing"):
        dttd(tree)


def test_split_absolute_line(fault_case, tree):
    path = tree / "config" / "abs.txt"
    path.write_text(f"{tree / 'data' / FRAME0}\n")
    with fault_case.expect_error("split line is an absolute path", DatasetError, [path]):
        dttd(tree, path)


def test_split_missing(fault_case, tree):
    with fault_case.expect_error("split list missing", DatasetError, ["nope.txt"], "missing"):
        dttd(tree, "config/nope.txt")


def test_split_random_bytes(fault_case, tree):
    path = tree / "config" / "junk.txt"

    @PROPERTY
    @given(data=st.binary(min_size=1, max_size=64))
    def prop(data):
        path.write_bytes(data)
        named_error(lambda: dttd(tree, path), DatasetError, [path])

    run_property(
        fault_case,
        "split list of random bytes",
        prop,
        "random bytes (non-UTF-8, NUL, blank, junk frame ids): all refused naming the list",
    )


# --------------------------------------------------------------------------------------------
# Faults after indexing, caches


def test_file_damaged_after_indexing(fault_case, tree):
    ds = dttd(tree)
    path = dttd_files(tree)["color"]
    path.write_bytes(path.read_bytes()[:300])
    with fault_case.expect_error(
        "colour JPEG damaged after indexing (read in __getitem__)", DatasetError, [path]
    ):
        ds[0]


def test_index_cache_stale_after_edit(fault_case, tree):
    first = dttd(tree, index_cache=True)
    path = dttd_files(tree)["meta"]
    R = np.array(first.records[0].R) @ np.array([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]])
    _set_rotation(path, 1, R)
    again = dttd(tree, index_cache=True)
    got = np.array(next(r.R for r in again.records if r.obj_id == 0))
    fault_case.recovered(
        "meta edited after the index was cached",
        bool(np.allclose(got, R)),
        "the cache is keyed by the frame files' times and sizes: the edited pose is re-read",
    )


def test_index_cache_corrupted(fault_case, tree):
    first = dttd(tree, index_cache=True)
    caches = list((tree / ".dttd_cache").glob("index-*.json"))
    for c in caches:
        c.write_text(c.read_text()[:50])
    again = dttd(tree, index_cache=True)
    fault_case.recovered(
        "index cache file truncated",
        bool(caches) and again.records == first.records,
        "an unreadable cache is ignored (logged) and rebuilt",
    )


# --------------------------------------------------------------------------------------------
# Paths with spaces and unicode


@pytest.fixture
def unicode_tree(template, tmp_path):
    root = copy_tree(template, tmp_path / "my data ü 数据")
    (root / "data" / "scene1").rename(root / "data" / "scène 1 数据")
    for split in ("train", "test"):
        p = root / "config" / f"{split}_data_list.txt"
        p.write_text(p.read_text().replace("scene1/", "scène 1 数据/"), encoding="utf-8")
    return root


def test_unicode_paths_load(fault_case, template, unicode_tree):
    plain, fancy = dttd(template), dttd(unicode_tree, index_cache=True)
    cached = dttd(unicode_tree, index_cache=True)
    same = len(plain) == len(fancy) == len(cached) and all(
        bool((plain[i]["points"] == fancy[i]["points"]).all()) for i in range(len(plain))
    )
    fault_case.recovered(
        "paths with spaces and unicode (root and scene)",
        same and fancy[0]["frame"].startswith("scène 1 数据/"),
        f"a tree under {unicode_tree.name!r} with scene 'scène 1 数据' loads (index cache too), "
        "samples identical to the ASCII tree's",
    )


def test_unicode_path_in_error(fault_case, unicode_tree):
    path = unicode_tree / "data" / "scène 1 数据" / "data" / "00000_depth.png"
    path.write_bytes(path.read_bytes()[:100])
    with fault_case.expect_error(
        "error under a unicode path names it in full", DatasetError, [str(path)]
    ):
        dttd(unicode_tree)
