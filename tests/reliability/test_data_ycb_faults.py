"""Data faults, YCB-Video layout: truncated / empty / damaged MAT and PNG files, missing keys,
wrong shapes and units, NaN and non-rotation poses, unlisted classes, PoseCNN results.

Each test is one case of the reliability harness (``fault_case``).
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import scipy.io
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from dttd.data import DatasetError

from .data_fixtures import (
    copy_tree,
    edit_mat,
    format_fixtures,
    named_error,
    run_property,
    ycb,
    ycb_files,
)

PROPERTY = settings(
    max_examples=12,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)
POSECNN0 = "results_PoseCNN_RSS2018/000000.mat"


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    return format_fixtures.write_ycb_tree(tmp_path_factory.mktemp("ycb-template"))


@pytest.fixture
def tree(template, tmp_path):
    return copy_tree(template, tmp_path / "tree")


def _meta(tree):
    return scipy.io.loadmat(ycb_files(tree)["meta"])


# --------------------------------------------------------------------------------------------
# Truncated, empty


def test_meta_truncated_at_random_lengths(fault_case, tree):
    path = ycb_files(tree)["meta"]
    original = path.read_bytes()

    @PROPERTY
    @given(n=st.integers(0, len(original) - 1))
    def prop(n):
        path.write_bytes(original[:n])
        try:
            named_error(lambda: ycb(tree), DatasetError, [path])
        finally:
            path.write_bytes(original)

    run_property(
        fault_case,
        "YCB meta.mat truncated at random lengths",
        prop,
        "every truncation refused naming the .mat file (unreadable, or a key lost)",
    )


@pytest.mark.parametrize("key", ["color", "depth", "label"])
def test_png_truncated(fault_case, tree, key):
    path = ycb_files(tree)[key]
    path.write_bytes(path.read_bytes()[: path.stat().st_size * 2 // 3])
    name = {"color": "colour", "depth": "depth", "label": "label"}[key]
    with fault_case.expect_error(f"YCB {name} PNG truncated", DatasetError, [path], "truncated"):
        ycb(tree)


@pytest.mark.parametrize("key", ["meta", "depth"])
def test_empty(fault_case, tree, key):
    path = ycb_files(tree)[key]
    path.write_bytes(b"")
    with fault_case.expect_error(f"YCB {key} file empty (0 bytes)", DatasetError, [path]):
        ycb(tree)


def test_classes_not_utf8(fault_case, tree):
    path = tree / "image_sets" / "classes.txt"
    path.write_bytes(b"\xff\xfe\x00garbage\x81\n")
    with fault_case.expect_error("YCB classes.txt not UTF-8", DatasetError, [path]):
        ycb(tree)


# --------------------------------------------------------------------------------------------
# Missing keys, shapes, ids


@pytest.mark.parametrize("key", ["poses", "cls_indexes", "factor_depth"])
def test_meta_missing_key(fault_case, tree, key):
    path = ycb_files(tree)["meta"]
    edit_mat(path, **{key: None})
    with fault_case.expect_error(f"YCB meta.mat missing '{key}'", DatasetError, [path, key]):
        ycb(tree)


def test_poses_count_mismatch(fault_case, tree):
    path = ycb_files(tree)["meta"]
    edit_mat(path, poses=_meta(tree)["poses"][:, :, :2])
    with fault_case.expect_error(
        "YCB 'poses' fewer than 'cls_indexes'", DatasetError, [path, "poses"]
    ):
        ycb(tree)


@pytest.mark.parametrize(
    ("case", "value"),
    [
        ("YCB 'cls_indexes' with NaN", np.array([[1.0], [np.nan], [4.0]])),
        ("YCB 'cls_indexes' not integers", np.array([[1.0], [3.5], [4.0]])),
        ("YCB 'cls_indexes' a string", "abc"),
    ],
)
def test_bad_cls_indexes(fault_case, tree, case, value):
    path = ycb_files(tree)["meta"]
    edit_mat(path, cls_indexes=value)
    with fault_case.expect_error(case, DatasetError, [path, "cls_indexes"]):
        ycb(tree)


def test_label_class_not_in_meta(fault_case, tree):
    path = ycb_files(tree)["meta"]
    m = _meta(tree)
    edit_mat(path, cls_indexes=m["cls_indexes"][:2], poses=m["poses"][:, :, :2])
    with fault_case.expect_error(
        "YCB label class without a pose in the meta", DatasetError, [path, "[4]"]
    ):
        ycb(tree)


def test_meta_class_not_in_classes(fault_case, tree):
    path = ycb_files(tree)["meta"]
    names = format_fixtures.YCB_NAMES[:3]  # class 4 (061_foam_brick) is in the frame
    (tree / "image_sets" / "classes.txt").write_text("\n".join(names))
    with fault_case.expect_error(
        "YCB meta class not in classes.txt", DatasetError, [path, "class 4", "classes.txt"]
    ):
        ycb(tree)


def test_depth_other_size(fault_case, tree):
    path = ycb_files(tree)["depth"]
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    cv2.imwrite(str(path), d[:, :600])
    with fault_case.expect_error("YCB depth PNG of another size", DatasetError, [path, "label"]):
        ycb(tree)


def test_colour_other_size(fault_case, tree):
    path = ycb_files(tree)["color"]
    cv2.imwrite(str(path), cv2.imread(str(path))[:400])
    with fault_case.expect_error("YCB colour PNG of another size", DatasetError, [path]):
        ycb(tree)


def test_depth_float_image(fault_case, tree):
    path = ycb_files(tree)["depth"]
    exr = path.with_suffix(".tiff")
    d = cv2.imread(str(path), cv2.IMREAD_UNCHANGED).astype(np.float32) / 10000.0
    cv2.imwrite(str(exr), d)
    path.write_bytes(exr.read_bytes())  # float TIFF content under the PNG name
    with fault_case.expect_error("YCB depth float32, not uint16", DatasetError, [path]):
        ycb(tree)


# --------------------------------------------------------------------------------------------
# Units, NaN, poses


@pytest.mark.parametrize(
    ("case", "factor"),
    [
        ("YCB factor_depth 1000 instead of 10000 (x10)", 1000.0),
        ("YCB factor_depth 10 (x1000)", 10.0),
        ("YCB factor_depth 100000 (x0.1)", 100000.0),
    ],
)
def test_factor_depth_wrong(fault_case, tree, case, factor):
    depth = ycb_files(tree)["depth"]
    edit_mat(ycb_files(tree)["meta"], factor_depth=np.array([[factor]]))
    with fault_case.expect_error(case, DatasetError, [depth], match="units"):
        ycb(tree)


@pytest.mark.parametrize("value", [0.0, np.inf, np.nan])
def test_factor_depth_invalid(fault_case, tree, value):
    path = ycb_files(tree)["meta"]
    edit_mat(path, factor_depth=np.array([[value]]))
    with fault_case.expect_error(
        f"YCB factor_depth = {value}", DatasetError, [path, "factor_depth"]
    ):
        ycb(tree)


def test_nan_pose(fault_case, tree):
    path = ycb_files(tree)["meta"]
    poses = _meta(tree)["poses"].copy()
    poses[0, 3, 1] = np.nan
    edit_mat(path, poses=poses)
    with fault_case.expect_error(
        "YCB NaN in a pose", DatasetError, [path, "class 3"], match="non-finite"
    ):
        ycb(tree)


def test_reflection_pose(fault_case, tree):
    path = ycb_files(tree)["meta"]
    poses = _meta(tree)["poses"].copy()
    poses[:, 2, 2] *= -1  # det -1
    edit_mat(path, poses=poses)
    with fault_case.expect_error(
        "YCB pose a reflection (det -1)", DatasetError, [path, "class 4"], "not a rotation"
    ):
        ycb(tree)


def test_nan_intrinsic(fault_case, tree):
    path = ycb_files(tree)["meta"]
    K = _meta(tree)["intrinsic_matrix"].copy()
    K[1, 2] = np.nan
    edit_mat(path, intrinsic_matrix=K)
    with fault_case.expect_error(
        "YCB NaN in 'intrinsic_matrix'", DatasetError, [path, "intrinsic_matrix"]
    ):
        ycb(tree)


def test_object_without_valid_depth(fault_case, tree):
    files = ycb_files(tree)
    d = cv2.imread(str(files["depth"]), cv2.IMREAD_UNCHANGED)
    d[cv2.imread(str(files["label"]), cv2.IMREAD_UNCHANGED) == 3] = 0
    cv2.imwrite(str(files["depth"]), d)
    ds = ycb(tree)
    fault_case.skipped(
        "YCB object with no valid depth pixel",
        counted=ds.skipped.get("too_few_valid_pixels", 0),
        expected=1,
        detail=f"skipped and counted {ds.skipped}",
    )


# --------------------------------------------------------------------------------------------
# PoseCNN results, splits, models


def test_posecnn_lost_detection_counted(fault_case, tree):
    ds = ycb(tree, mask_source="posecnn")
    fault_case.skipped(
        "YCB PoseCNN lost detection",
        counted=ds.lost_detections,
        expected=1,
        detail="kept as a valid=False sample (a failure for the metrics), counted in "
        "dataset.lost_detections",
    )


def test_posecnn_truncated(fault_case, tree):
    path = tree / POSECNN0
    path.write_bytes(path.read_bytes()[:200])
    with fault_case.expect_error("PoseCNN result truncated", DatasetError, [path]):
        ycb(tree, mask_source="posecnn")


def test_posecnn_missing_file(fault_case, tree):
    path = tree / POSECNN0
    path.unlink()
    with fault_case.expect_error(
        "PoseCNN result missing for a keyframe", DatasetError, [path], "missing"
    ):
        ycb(tree, mask_source="posecnn")


@pytest.mark.parametrize(
    ("case", "change"),
    [
        ("PoseCNN result without 'rois'", {"rois": None}),
        ("PoseCNN 'rois' with 1 column", {"rois": np.array([[1.0], [4.0]])}),
        ("PoseCNN 'labels' of another size", {"labels": np.zeros((240, 320))}),
    ],
)
def test_posecnn_bad(fault_case, tree, case, change):
    path = tree / POSECNN0
    edit_mat(path, **change)
    with fault_case.expect_error(case, DatasetError, [path]):
        ycb(tree, mask_source="posecnn")


def test_split_missing_frame(fault_case, tree):
    path = tree / "image_sets" / "gap.txt"
    path.write_text("0048/000001\n0048/000099\n")
    with fault_case.expect_error(
        "YCB split names a missing frame", DatasetError, [path, "0048/000099"]
    ):
        ycb(tree, path)


def test_missing_models(fault_case, tree):
    (tree / "models" / "024_bowl" / "points.xyz").unlink()
    with fault_case.expect_error(
        "YCB points.xyz missing for a class", DatasetError, ["024_bowl", "classes.txt"]
    ):
        ycb(tree)


def test_frame_id_not_ycb(fault_case, tree):
    path = tree / "image_sets" / "odd.txt"
    path.write_text("video48/frame1\n")
    with fault_case.expect_error("YCB split line not NNNN/NNNNNN", DatasetError, [path]):
        ycb(tree, path)
