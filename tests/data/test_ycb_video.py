"""YCBVideoDataset on a tiny fixture tree: both cameras, data_syn, prefixes, PoseCNN, bad input."""

from __future__ import annotations

import shutil

import numpy as np
import pytest
import scipy.io
import torch
from torch.utils.data import DataLoader

from dttd.data import DatasetError, YCBVideoDataset, validate_sample
from dttd.data.ycb_video import camera_for_frame, normalize_frame
from dttd.geometry import transform_points

KEY = "image_sets/keyframe.txt"


def _ds(root, split=KEY, **kw):
    kw = {"num_points": 128, "crop_size": 48, "num_model_points": 100, "index_cache": False} | kw
    return YCBVideoDataset(root, split, **kw)


def test_frame_ids_and_cameras():
    assert normalize_frame("0048/000001") == "data/0048/000001"
    assert normalize_frame("data/0048/000001\n") == "data/0048/000001"
    assert normalize_frame("data_syn/000001") == "data_syn/000001"
    assert [camera_for_frame(f) for f in ("data/0059/000001", "data/0060/000001")] == [1, 2]
    assert camera_for_frame("data_syn/004242") == 1


def test_attributes(ycb_tree, fx):
    ds = _ds(ycb_tree)
    assert ds.class_names == dict(enumerate(fx.YCB_NAMES))  # classes.txt without final newline
    assert ds.num_classes == 4
    assert ds.symmetric_classes == [2, 3]  # 024_bowl, 061_foam_brick
    assert ds.eval_model_points[0].shape == (2600, 3)
    assert _ds(ycb_tree, symmetric_classes=["003_cracker_box", 0]).symmetric_classes == [0, 1]


@pytest.mark.parametrize("split", [KEY, "train_list.txt"])
def test_geometry_both_cameras_and_prefixes(ycb_tree, fx, split):
    ds = _ds(ycb_tree, split)
    frames = {r.frame for r in ds.records}
    want = {"data/0048/000001", "data/0060/000001"} if split == KEY else {
        "data/0048/000002", "data_syn/000001"}  # fmt: skip
    assert frames == want and len(ds) == 6
    for i in range(len(ds)):
        s = ds[i]
        validate_sample(s)
        R, t = s["R"].double(), s["t"].double()
        p_obj = ((s["points"].double() - t) @ R).numpy()
        # 0.1 mm depth steps; the 0060 frame has no intrinsics in its meta: camera 2 is used
        assert fx.ellipsoid_residual(p_obj, int(s["obj_id"]) + 1).max() < 1e-3
        assert torch.allclose(s["target"], transform_points(s["R"], s["t"], s["model_points"]))
        assert torch.isnan(s["depth_add"]) and bool(s["valid"])


def test_posecnn_lost_detection_kept(ycb_tree):
    gt = _ds(ycb_tree)
    ds = _ds(ycb_tree, mask_source="posecnn")
    assert len(ds) == len(gt) and ds.lost_detections == 1
    lost = [i for i in range(len(ds)) if not bool(ds[i]["valid"])]
    assert len(lost) == 1
    s = ds[lost[0]]
    validate_sample(s)
    assert s["frame"] == "data/0048/000001" and int(s["obj_id"]) == 2
    assert s["rgb"].shape == (3, 48, 48) and s["points"].shape == (128, 3)
    assert torch.allclose(s["target"], transform_points(s["R"], s["t"], s["model_points"]))
    batch = next(iter(DataLoader(ds, batch_size=len(ds))))
    assert batch["valid"].sum() == len(ds) - 1
    # the detected instances use the segmentation masks: same objects, same geometry
    ok = [i for i in range(len(ds)) if i not in lost]
    assert torch.allclose(ds[ok[0]]["target"], gt[ok[0]]["target"])


def test_intrinsics_mismatch_is_counted(tmp_path, fx):
    root = fx.write_ycb_tree(tmp_path)
    meta_path = root / "data/0048/000001-meta.mat"
    meta = {k: v for k, v in scipy.io.loadmat(meta_path).items() if not k.startswith("__")}
    meta["intrinsic_matrix"] = meta["intrinsic_matrix"] * np.array([[1.1], [1.1], [1]])
    scipy.io.savemat(meta_path, meta)
    assert _ds(root, min_valid_pixels=0).intrinsics_mismatch == 1


# --------------------------------------------------------------------------------------------
# Bad input


@pytest.fixture
def tree(tmp_path, fx):
    return fx.write_ycb_tree(tmp_path)


def _edit_meta(root, **changes):
    p = root / "data/0048/000001-meta.mat"
    meta = {k: v for k, v in scipy.io.loadmat(p).items() if not k.startswith("__")}
    meta.update(changes)
    scipy.io.savemat(p, meta)
    return meta


def test_meta_without_pose_for_labelled_object(tree):
    meta = scipy.io.loadmat(tree / "data/0048/000001-meta.mat")
    _edit_meta(tree, cls_indexes=meta["cls_indexes"][:2], poses=meta["poses"][:, :, :2])
    with pytest.raises(
        DatasetError, match=r"000001-meta.mat: no pose for labelled object\(s\) \[4\]"
    ):
        _ds(tree)


def test_depth_wrong_factor(tree):
    _edit_meta(tree, factor_depth=np.array([[10.0]]))  # objects ~700 m away
    with pytest.raises(
        DatasetError, match=r"000001-depth.png \(class \d\): depth units look wrong"
    ):
        _ds(tree)


def test_pose_not_rotation(tree):
    meta = scipy.io.loadmat(tree / "data/0048/000001-meta.mat")
    poses = meta["poses"].copy()
    poses[:, :3, 1] = np.eye(3)[[0, 0, 2]]
    _edit_meta(tree, poses=poses)
    with pytest.raises(DatasetError, match=r"000001-meta.mat \(class 3\): pose is not a rotation"):
        _ds(tree)


def test_truncated_meta_and_missing_frame(tree):
    p = tree / "data/0060/000001-meta.mat"
    p.write_bytes(p.read_bytes()[:100])
    with pytest.raises(DatasetError, match=r"0060/000001-meta.mat: unreadable or truncated"):
        _ds(tree)
    (tree / "image_sets" / "gap.txt").write_text("0048/000001\n0048/000099")
    with pytest.raises(DatasetError, match=r"gap.txt: line 2 names frame 'data/0048/000099'"):
        _ds(tree, "image_sets/gap.txt")


def test_missing_posecnn_and_models(tree):
    shutil.rmtree(tree / "results_PoseCNN_RSS2018")
    with pytest.raises(DatasetError, match=r"results_PoseCNN_RSS2018: PoseCNN results"):
        _ds(tree, mask_source="posecnn")
    shutil.rmtree(tree / "models" / "024_bowl")
    with pytest.raises(DatasetError, match=r"no model points .*024_bowl"):
        _ds(tree)
