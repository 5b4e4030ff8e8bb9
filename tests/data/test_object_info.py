"""Object info (diameter, symmetries, family) as the loaders see it: from ``models_info.json``
where a release has one, estimated from the CAD points (and cached) where it has not."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest

from dttd.data.checks import DatasetError
from dttd.data.dttd_mobile import MODELS_INFO, DTTDMobileDataset, write_models_info_file
from dttd.data.synthetic import generate_dataset
from dttd.data.synthetic.objects import OBJECTS, object_info
from dttd.data.ycb_video import YCBVideoDataset
from dttd.symmetry import ObjectInfo, Symmetries, read_models_info, symmetry_transforms

OPTIONS = dict(num_points=32, crop_size=32, num_model_points=50, progress=False)


@pytest.fixture
def dttd_copy(dttd_tree, tmp_path):
    root = tmp_path / "dttd"
    shutil.copytree(dttd_tree, root, ignore=shutil.ignore_patterns(".dttd_cache"))
    return root


def test_without_models_info_shape_symmetries_are_estimated_and_cached(dttd_copy, monkeypatch):
    ds = DTTDMobileDataset(dttd_copy, "config/train_data_list.txt", **OPTIONS)
    assert sorted(ds.object_info) == [0, 1, 2]
    for info in ds.object_info.values():
        # The fixture objects are ellipsoids with three different axes: the three half turns.
        assert len(symmetry_transforms(info.shape)) == 4
        assert info.appearance.trivial  # DTTD-Mobile lists no symmetric object
        assert 0.05 < info.diameter < 0.2
    assert ds.symmetric_classes == []
    cache = dttd_copy / ".dttd_cache" / "estimated_models_info.json"
    assert cache.is_file()
    import dttd.data.object_info as object_info_module

    def no_estimate(*args, **kwargs):
        raise AssertionError("estimated again instead of reading the cache")

    monkeypatch.setattr(object_info_module, "object_info_from_points", no_estimate)
    again = DTTDMobileDataset(dttd_copy, "config/test_data_list.txt", **OPTIONS)
    for c, info in ds.object_info.items():
        assert again.object_info[c].diameter == pytest.approx(info.diameter, rel=1e-6)
        np.testing.assert_allclose(symmetry_transforms(again.object_info[c].shape),
                                   symmetry_transforms(info.shape), atol=1e-6)  # fmt: skip


def test_models_info_is_read_and_sets_the_adds_classes(dttd_copy):
    turn = Symmetries.of([np.diag([-1.0, -1.0, 1.0])])
    infos = {1: ObjectInfo(0.1, turn, turn, "box"), 2: ObjectInfo(0.08, family="can"),
             3: ObjectInfo(0.07)}  # fmt: skip
    points = {i: np.random.default_rng(i).normal(size=(20, 3)) * 0.02 for i in infos}
    write_models_info_file(dttd_copy, infos, points)
    ds = DTTDMobileDataset(dttd_copy, "config/train_data_list.txt", **OPTIONS)
    assert ds.object_info[0].family == "box" and ds.object_info[0].diameter == pytest.approx(0.1)
    assert ds.symmetric_classes == [0]  # the class with an appearance symmetry
    forced = DTTDMobileDataset(dttd_copy, "config/train_data_list.txt", symmetric_classes=[2],
                               **OPTIONS)  # fmt: skip
    assert forced.symmetric_classes == [2]


def test_a_broken_models_info_names_the_file(dttd_copy):
    (dttd_copy / MODELS_INFO).write_text(json.dumps({"1": {"size_x": 3.0}}))
    with pytest.raises(DatasetError, match=r"models_info\.json.*diameter"):
        DTTDMobileDataset(dttd_copy, "config/train_data_list.txt", **OPTIONS)


def test_ycb_listed_symmetric_objects_get_appearance_symmetries(ycb_tree, tmp_path):
    root = tmp_path / "ycb"
    shutil.copytree(ycb_tree, root, ignore=shutil.ignore_patterns(".dttd_cache"))
    ds = YCBVideoDataset(root, "image_sets/keyframe.txt", **OPTIONS)
    names = ds.class_names
    for c, info in ds.object_info.items():
        listed = names[c] in ("024_bowl", "061_foam_brick")
        assert info.appearance.trivial != listed, names[c]
        assert not info.shape.trivial
    assert [names[c] for c in ds.symmetric_classes] == ["024_bowl", "061_foam_brick"]


def test_generated_data_carries_the_declared_symmetries(tmp_path):
    from dttd.data.synthetic import SyntheticConfig

    cfg = SyntheticConfig(num_train_frames=1, num_val_frames=1, num_test_frames=1, width=96,
                          height=72, num_cad_points=200, texture_style="distinct")  # fmt: skip
    root = generate_dataset(tmp_path / "synth", cfg, workers=1, progress=False)
    on_disk = read_models_info(root / MODELS_INFO)
    assert sorted(on_disk) == sorted(OBJECTS)
    for obj_id, info in on_disk.items():
        declared = object_info(obj_id, "distinct")
        assert info.family == declared.family
        assert info.diameter == pytest.approx(declared.diameter, rel=1e-6)
        np.testing.assert_allclose(
            symmetry_transforms(info.shape, 12), symmetry_transforms(declared.shape, 12), atol=1e-6
        )
        np.testing.assert_allclose(
            symmetry_transforms(info.appearance, 12),
            symmetry_transforms(declared.appearance, 12),
            atol=1e-6,
        )
    ds = DTTDMobileDataset(root, "config/test_data_list.txt", **OPTIONS)
    assert ds.symmetric_classes == [OBJECTS[15].id - 1]  # the pear: revolution, faint print
