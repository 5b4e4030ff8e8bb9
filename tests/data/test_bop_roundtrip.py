"""The generator's BOP copy (``python -m dttd.data.synthetic --bop-root``) read back by the BOP
reader gives the native reader's instances, poses, masks, depth and samples."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from dttd.data.bop import BOPDataset
from dttd.data.dttd_mobile import DTTDMobileDataset
from dttd.data.synthetic import OBJECTS, build_object_mesh
from dttd.data.synthetic.__main__ import main as generator_cli
from dttd.data.synthetic.bop_export import EXPORT_RECORD, export_bop

OPTIONS = {"num_points": 64, "crop_size": 32, "num_model_points": 50, "min_valid_pixels": 10,
           "index_cache": False}  # fmt: skip
SPLITS = ("train", "val", "test")


@pytest.fixture(scope="module")
def generated(tmp_path_factory):
    """(native root, BOP root) of a tiny dataset written by the generator's command line."""
    base = tmp_path_factory.mktemp("generated")
    native, bop = base / "native", base / "bop"
    generator_cli(["--root", str(native), "--bop-root", str(bop), "--train", "3", "--val", "2",
                   "--test", "2", "--width", "128", "--height", "96", "--min-objects", "3",
                   "--max-objects", "5", "--workers", "1", "--no-progress"])  # fmt: skip
    return native, bop


@pytest.mark.parametrize("split", SPLITS)
def test_bop_copy_reads_back_as_the_native_dataset(generated, split):
    native_root, bop_root = generated
    native = DTTDMobileDataset(native_root, f"config/{split}_data_list.txt", **OPTIONS)
    bop = BOPDataset(bop_root, split, **OPTIONS)
    frame_map = json.loads((bop_root / EXPORT_RECORD).read_text())["frames"]
    assert len(bop) == len(native) > 0 and bop.skipped == native.skipped
    assert (
        bop.num_classes == native.num_classes
        and bop.class_names.keys() == native.class_names.keys()
    )
    assert bop.symmetric_classes == native.symmetric_classes
    assert bop.object_info == native.object_info  # diameters, both symmetry sets, families
    for i, (n, b) in enumerate(zip(native.records, bop.records)):
        assert frame_map[b.frame] == n.frame and b.obj_id == n.obj_id
        np.testing.assert_allclose(b.t, n.t, rtol=0, atol=1e-6)  # metres
        np.testing.assert_allclose(b.R, n.R, rtol=0, atol=1e-9)
        np.testing.assert_array_equal(b.K, n.K)
        assert (b.box, b.n_valid) == (n.box, n.n_valid)
        assert b.depth_add == pytest.approx(n.depth_add, abs=1e-9)  # from depth_clean/
        crop_n, crop_b = native.crop(i), bop.crop(i)
        np.testing.assert_array_equal(crop_b.mask, crop_n.mask)
        np.testing.assert_array_equal(crop_b.depth_m, crop_n.depth_m)
        np.testing.assert_array_equal(crop_b.rgb, crop_n.rgb)  # the JPEG copied as is
        sample_n, sample_b = native[i], bop[i]
        for key in ("points", "choose", "rgb"):
            assert np.array_equal(sample_b[key].numpy(), sample_n[key].numpy()), key


def test_bop_copy_has_models_in_mm_masks_and_targets(generated):
    native_root, bop_root = generated
    config = json.loads((native_root / "generator_config.json").read_text())["config"]
    for obj in config["object_ids"]:
        ply = trimesh.load(bop_root / "models" / f"obj_{obj:06d}.ply", process=False)
        expected = build_object_mesh(obj, config["texture_style"]).vertices * 1000.0
        np.testing.assert_allclose(ply.vertices, expected, atol=1e-3)  # float32 mm
    info = json.loads((bop_root / "models/models_info.json").read_text())
    assert sorted(int(k) for k in info) == sorted(config["object_ids"])
    assert set(OBJECTS) >= {int(k) for k in info}
    scene = bop_root / "test" / "000000"
    gt = json.loads((scene / "scene_gt.json").read_text())
    gt_info = json.loads((scene / "scene_gt_info.json").read_text())
    expected_targets = []
    for im_id, image_gt in gt.items():
        for k, (ann, stats) in enumerate(zip(image_gt, gt_info[im_id])):
            name = f"{int(im_id):06d}_{k:06d}.png"
            visib = cv2.imread(str(scene / "mask_visib" / name), cv2.IMREAD_UNCHANGED) > 0
            whole = cv2.imread(str(scene / "mask" / name), cv2.IMREAD_UNCHANGED) > 0
            assert not (visib & ~whole).any() and visib.sum() == stats["px_count_visib"]
            assert stats["px_count_all"] >= whole.sum() >= visib.sum()
            if stats["visib_fract"] >= 0.1:
                expected_targets.append((0, int(im_id), ann["obj_id"]))
    targets = json.loads((bop_root / "test_targets_bop19.json").read_text())
    assert sorted((t["scene_id"], t["im_id"], t["obj_id"]) for t in targets) == sorted(
        expected_targets
    )
    assert all(t["inst_count"] == 1 for t in targets)  # the generator places each object once
    with_targets = BOPDataset(bop_root, "test", targets_file="auto", **OPTIONS)
    read = sorted((0, int(r.frame.rsplit("/", 1)[1]), r.obj_id + 1) for r in with_targets.records)
    assert read == sorted(expected_targets)  # each target once, usable or as a failure


def test_export_is_not_redone_and_refuses_another_dataset(generated, tmp_path):
    native_root, bop_root = generated
    record = bop_root / EXPORT_RECORD
    before = record.stat().st_mtime_ns
    assert export_bop(native_root, bop_root, progress=False) == bop_root
    assert record.stat().st_mtime_ns == before
    other = tmp_path / "other"
    generator_cli(["--root", str(other), "--train", "1", "--val", "0", "--test", "0",
                   "--width", "64", "--height", "48", "--workers", "1", "--no-progress"])  # fmt: skip
    with pytest.raises(ValueError, match="holds the export of dataset"):
        export_bop(other, bop_root, progress=False)


def test_export_needs_a_generated_dataset(tmp_path):
    from dttd.data import DatasetError

    with pytest.raises(DatasetError, match=r"generator_config.json: not a generated dataset"):
        export_bop(tmp_path, tmp_path / "bop", progress=False)
    assert not Path(tmp_path / "bop").exists()
