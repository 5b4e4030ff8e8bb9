"""DTTDMobileDataset on tiny fixture trees: geometry, sampling, skips, augmentation, bad input."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch
from torch.utils.data import DataLoader, default_collate

from dttd.data import DatasetError, DTTDMobileDataset, validate_sample
from dttd.data.dttd_mobile import frame_paths
from dttd.data.transforms import IMAGENET_MEAN, IMAGENET_STD
from dttd.geometry import transform_points

TRAIN = "config/train_data_list.txt"
TEST = "config/test_data_list.txt"


def _ds(root, split=TRAIN, **kw):
    kw = {"num_points": 128, "crop_size": 48, "num_model_points": 100, "min_valid_pixels": 20} | kw
    return DTTDMobileDataset(root, split, **kw)


def test_attributes(dttd_tree, fx):
    ds = _ds(dttd_tree)
    assert ds.class_names == {i - 1: n for i, n in fx.DTTD_NAMES.items()}
    assert ds.num_classes == 3 and ds.symmetric_classes == []
    assert {c: p.shape for c, p in ds.eval_model_points.items()} == {c: (2000, 3) for c in range(3)}
    assert len(ds) == 6 and ds.skipped == {}
    assert sorted({int(ds[i]["obj_id"]) for i in range(len(ds))}) == [0, 1, 2]


def test_geometry_round_trip(dttd_tree, fx):
    ds = _ds(dttd_tree)
    for i in range(len(ds)):
        s = ds[i]
        validate_sample(s)
        obj = int(s["obj_id"]) + 1
        R, t = s["R"].double(), s["t"].double()
        # observed points lie on the posed ellipsoid (depth is quantised to 1 mm)
        p_obj = ((s["points"].double() - t) @ R).numpy()
        assert fx.ellipsoid_residual(p_obj, obj).max() < 1.5e-3
        assert torch.allclose(s["target"], transform_points(s["R"], s["t"], s["model_points"]))
        # model points are a subset of the full CAD set, the same in every sample of the class
        full = ds.eval_model_points[obj - 1]
        assert torch.cdist(s["model_points"], full).min(dim=1).values.max() < 1e-4
        assert np.isclose(float(s["depth_add"]), 0.0)  # clean depth == reference
        # choose lands on the object's pixels of the resized crop: its uniform colour shows
        rgb = (s["rgb"].permute(1, 2, 0).numpy() * IMAGENET_STD + IMAGENET_MEAN) * 255
        seen = rgb.reshape(-1, 3)[s["choose"].numpy()]
        colour = np.median(seen, axis=0)
        on_object = np.mean(np.abs(seen - colour).max(axis=1) < 30)
        anywhere = np.mean(np.abs(rgb.reshape(-1, 3) - colour).max(axis=1) < 30)
        assert on_object > 0.7 and on_object > anywhere + 0.3  # edges blend (bilinear, JPEG)


def test_model_point_subset_fixed_per_class(dttd_tree):
    ds = _ds(dttd_tree)
    by_class = {}
    for i in range(len(ds)):
        s = ds[i]
        c = int(s["obj_id"])
        if c in by_class:
            assert torch.equal(by_class[c], s["model_points"])
        by_class[c] = s["model_points"]
    other_seed = _ds(dttd_tree, seed=1)[0]["model_points"]
    assert not torch.equal(other_seed, ds[0]["model_points"])


def test_sampling_with_replacement_and_skip_counts(dttd_tree):
    ds = _ds(dttd_tree, num_points=3000, min_valid_pixels=1)
    occluded = min(range(len(ds)), key=lambda i: ds.records[i].n_valid)
    n_valid = ds.records[occluded].n_valid
    s = ds[occluded]
    assert n_valid < 3000 and s["points"].shape == (3000, 3)
    assert len(torch.unique(s["points"], dim=0)) <= n_valid
    strict = _ds(dttd_tree, min_valid_pixels=n_valid + 1)
    assert len(strict) == len(ds) - 1
    assert strict.skipped == {"too_few_valid_pixels": 1}


def test_eval_deterministic_train_augmented(dttd_tree):
    ev = _ds(dttd_tree)
    a, b = ev[0], ev[0]
    for k in ("rgb", "points", "choose", "t"):
        assert torch.equal(a[k], b[k])
    tr = _ds(dttd_tree, augment=True)
    torch.manual_seed(1)
    c, d = tr[0], tr[0]
    assert not torch.equal(c["rgb"], d["rgb"]) and not torch.equal(c["points"], d["points"])
    for s in (c, d):
        shift = s["t"] - a["t"]
        assert 0 < shift.abs().max() <= 0.02 + 1e-6
        # the shift is shared: target and the pose stay consistent
        assert torch.allclose(s["target"], transform_points(s["R"], s["t"], s["model_points"]))
        assert torch.allclose(s["target"] - shift, a["target"], atol=1e-6)
    torch.manual_seed(1)
    assert torch.equal(tr[0]["rgb"], c["rgb"])  # augmentation follows torch's seed


def test_caches_give_identical_samples(dttd_tree):
    plain = _ds(dttd_tree)
    lazy = _ds(dttd_tree, cache_crops=True)
    pre = _ds(dttd_tree, cache_crops="preload")
    assert pre.cache_nbytes > 0 and lazy.cache_nbytes == 0
    for i in range(len(plain)):
        for k in ("rgb", "points", "choose"):
            assert torch.equal(plain[i][k], lazy[i][k]) and torch.equal(plain[i][k], pre[i][k])
    assert lazy.cache_nbytes == pre.cache_nbytes


def test_index_cache_reused_and_keyed(tmp_path, fx, monkeypatch):
    root = fx.write_dttd_tree(tmp_path, n_frames=2)
    first = _ds(root)
    assert list((root / ".dttd_cache").glob("index-*.json"))

    def boom(self):
        raise AssertionError("index rebuilt although cached")

    monkeypatch.setattr(DTTDMobileDataset, "_scan_frames", boom)
    again = _ds(root)
    assert again.records == first.records
    with pytest.raises(AssertionError, match=r"rebuilt"):
        _ds(root, min_valid_pixels=7)  # another option -> another key
    monkeypatch.undo()
    assert len(_ds(root, index_cache=False)) == len(first)


def test_split_paths_and_objects_next_to_split(dttd_tree, tmp_path):
    other = tmp_path / "lists"
    other.mkdir()
    (other / "mine.txt").write_text("scene1/data/00001\n\n")
    (other / "objectids.csv").write_text("id,name\n1,mac_cheese_modified\n2,tomato_can_modified\n"
                                         "3,tuna_can_modified\n5,unused\n")  # fmt: skip
    ds = _ds(dttd_tree, other / "mine.txt", index_cache=False)
    assert ds.num_classes == 5 and ds.class_names[4] == "unused"
    assert {r.frame for r in ds.records} == {"scene1/data/00001"}


def test_dataloader_batches(dttd_tree):
    ds = _ds(dttd_tree, augment=True)
    batch = next(iter(DataLoader(ds, batch_size=4, shuffle=True, collate_fn=default_collate)))
    assert batch["rgb"].shape == (4, 3, 48, 48) and batch["points"].shape == (4, 128, 3)
    assert batch["choose"].dtype == torch.int64 and batch["obj_id"].shape == (4,)
    assert isinstance(batch["frame"], list) and batch["valid"].all()


def test_workers_draw_distinct_augmentations(dttd_tree):
    # The classic bug: forked workers sharing one numpy seed return identical "random" samples.
    ds = _ds(dttd_tree, augment=True, cache_crops="preload")
    loader = DataLoader(ds, batch_size=1, sampler=[0] * 6, num_workers=2)
    shifts = torch.cat([b["t"] - torch.as_tensor(ds.records[0].t) for b in loader])
    assert len(torch.unique(shifts, dim=0)) == 6


def test_depth_add_measures_the_noise(tmp_path, fx):
    root = fx.write_dttd_tree(tmp_path, n_frames=2, noise=0.01)
    ds = _ds(root)
    da = np.array([float(ds[i]["depth_add"]) for i in range(len(ds))])
    # E|N(0, 1 cm)| = 0.798 cm (plus mm rounding)
    assert np.all(np.abs(da - 0.00798) < 0.0015)


# --------------------------------------------------------------------------------------------
# Bad input: every case names the file and the problem


@pytest.fixture
def tree(tmp_path, fx):
    return fx.write_dttd_tree(tmp_path, n_frames=2)


def _frame(root):
    return frame_paths(root, "scene1/data/00000")


def test_missing_and_empty_split(tree):
    with pytest.raises(DatasetError, match=r"nope.txt: split list is missing"):
        _ds(tree, "config/nope.txt")
    (tree / "config" / "empty.txt").write_text("\n  \n")
    with pytest.raises(DatasetError, match=r"empty.txt: split list is empty"):
        _ds(tree, "config/empty.txt")


def test_split_names_missing_frame(tree):
    (tree / "config" / "bad.txt").write_text("scene1/data/00000\nscene9/data/00042\n")
    with pytest.raises(DatasetError, match=r"bad.txt: line 2 names frame 'scene9/data/00042'"):
        _ds(tree, "config/bad.txt")


@pytest.mark.parametrize("key", ["label", "depth", "color"])
def test_truncated_images(tree, key):
    p = _frame(tree)[key]
    p.write_bytes(p.read_bytes()[: p.stat().st_size // 2])
    with pytest.raises(DatasetError, match=rf"{p.name}: truncated"):
        _ds(tree)


def test_missing_label(tree):
    _frame(tree)["label"].unlink()
    with pytest.raises(DatasetError, match=r"00000_label.png: file is missing"):
        _ds(tree)


def test_bad_meta(tree):
    meta = _frame(tree)["meta"]
    good = json.loads(meta.read_text())
    meta.write_text(meta.read_text()[:40])
    with pytest.raises(DatasetError, match=r"00000_meta.json: unreadable or truncated"):
        _ds(tree)
    del good["object_poses"]["2"]
    meta.write_text(json.dumps(good))
    with pytest.raises(DatasetError, match=r"00000_meta.json: no pose for labelled object 2"):
        _ds(tree)


def test_pose_not_rotation(tree):
    meta = _frame(tree)["meta"]
    m = json.loads(meta.read_text())
    T = np.array(m["object_poses"]["1"])
    T[:3, :3] *= 1.5
    m["object_poses"]["1"] = T.tolist()
    meta.write_text(json.dumps(m))
    with pytest.raises(DatasetError, match=r"00000_meta.json \(object 1\): pose is not a rotation"):
        _ds(tree)


@pytest.mark.parametrize("scale", [1000.0, 0.001])
def test_depth_wrong_units(tree, scale):
    import cv2

    p = _frame(tree)["depth"]
    d = cv2.imread(str(p), cv2.IMREAD_UNCHANGED).astype(np.float64) * scale
    cv2.imwrite(str(p), np.clip(np.round(d), 0, 65535).astype(np.uint16))
    with pytest.raises(
        DatasetError, match=r"00000_depth.png \(object \d\): depth units look wrong"
    ):
        _ds(tree, min_valid_pixels=0)


def test_missing_model_points_and_unknown_label(tree):
    shutil.rmtree(tree / "objects" / "tomato_can_modified")
    with pytest.raises(DatasetError, match=r"no model points.*tomato_can_modified"):
        _ds(tree)
    (tree / "config" / "objectids.csv").write_text("id,name\n1,mac_cheese_modified\n")
    with pytest.raises(
        DatasetError, match=r"00000_label.png: object id 2 is not in .*objectids.csv"
    ):
        _ds(tree)


def test_missing_root(tmp_path):
    with pytest.raises(DatasetError, match=r"not a directory"):
        DTTDMobileDataset(tmp_path / "none", TRAIN)


# --------------------------------------------------------------------------------------------
# Round trip through the synthetic generator


@pytest.fixture(scope="module")
def synthetic_sweep(tmp_path_factory):
    synthetic = pytest.importorskip("dttd.data.synthetic")
    roots = {}
    for strength in (0.0, 0.5, 1.5):
        cfg = synthetic.SyntheticConfig.from_dict(
            {
                "num_train_frames": 3,
                "num_val_frames": 1,
                "num_test_frames": 1,
                "width": 160,
                "height": 120,
                "lidar": {"strength": strength},
            }
        )
        out = tmp_path_factory.mktemp(f"syn{strength}")
        roots[strength] = synthetic.generate_dataset(out, cfg, workers=1, progress=False)
    return roots


def test_synthetic_round_trip_geometry_and_depth_add(synthetic_sweep):
    import cv2

    from dttd.data.synthetic import depth_add as generator_depth_add

    mean_da = {}
    for strength, root in synthetic_sweep.items():
        ds = _ds(root)
        assert len(ds) > 5
        da = []
        for i in range(len(ds)):
            s = ds[i]
            validate_sample(s)
            da.append(float(s["depth_add"]))
            if strength == 0.0:
                # clean depth: every observed point within CAD point spacing + 1 mm rounding
                full = ds.eval_model_points[int(s["obj_id"])]
                posed = transform_points(s["R"], s["t"], full)
                assert torch.cdist(s["points"], posed).min(dim=1).values.median() < 3e-3
        mean_da[strength] = float(np.nanmean(da))
        # per-instance depth-ADD agrees with the generator's own helper on the full frame
        rec = ds.records[0]
        paths = frame_paths(root, rec.frame)
        depth, clean, label = (
            cv2.imread(str(paths[k]), cv2.IMREAD_UNCHANGED)
            for k in ("depth", "depth_clean", "label")
        )
        mask = label == rec.extra["label_id"]
        expected = generator_depth_add(depth / 1000.0, clean / 1000.0, mask)
        assert rec.depth_add == pytest.approx(expected, rel=1e-5, abs=1e-9)
    assert mean_da[0.0] == 0.0
    assert mean_da[0.0] < mean_da[0.5] < mean_da[1.5]  # grows with the noise knob
