"""DTTDDataModule: every source, the synthetic cache keyed by the generator config, configs."""

from __future__ import annotations

import inspect
import json
from pathlib import Path

import pytest
import torch
from hydra.utils import instantiate
from omegaconf import OmegaConf

from dttd.data import DatasetError, validate_sample
from dttd.data.datamodule import DTTDDataModule

CONF = Path(__file__).resolve().parents[2] / "conf" / "data"
SMALL = {"num_points": 64, "crop_size": 32, "num_model_points": 50, "min_valid_pixels": 10}
TINY_SYNTHETIC = {"num_train_frames": 3, "num_val_frames": 2, "num_test_frames": 2,
                  "width": 128, "height": 96}  # fmt: skip


def test_dttd_mobile_source(dttd_tree):
    dm = DTTDDataModule("dttd_mobile", root=dttd_tree, batch_size=3, val_size=1, **SMALL)
    dm.setup("fit")
    assert dm.test_dataset is None and len(dm.train_dataset) == 6
    # no val list in the release: one test frame's instances, without augmentation
    assert {dm.val_dataset[i]["frame"] for i in range(len(dm.val_dataset))} == {"scene1/data/00002"}
    assert dm.train_dataset.augment and not dm.val_dataset.dataset.augment
    batch = next(iter(dm.train_dataloader()))
    assert batch["rgb"].shape == (3, 3, 32, 32) and batch["points"].shape == (3, 64, 3)
    assert dm.num_classes == 3 and dm.symmetric_classes == [] and len(dm.class_names) == 3
    assert set(dm.eval_model_points) == {0, 1, 2}
    dm.setup("test")
    assert len(next(iter(dm.test_dataloader()))["frame"]) == 3


def test_ycb_source_posecnn_test_gt_val(ycb_tree):
    dm = DTTDDataModule("ycb_video", root=ycb_tree, train_split="train_list.txt",
                        mask_source="posecnn", val_size=5, index_cache=False, **SMALL)  # fmt: skip
    dm.setup()
    assert dm.test_dataset.lost_detections == 1
    assert all(bool(dm.val_dataset[i]["valid"]) for i in range(len(dm.val_dataset)))
    assert dm.symmetric_classes == [2, 3] and dm.num_classes == 4
    batch = next(iter(dm.test_dataloader()))
    assert (~batch["valid"]).sum() == 1


def test_missing_root_names_key_and_env(tmp_path):
    with pytest.raises(DatasetError, match=r"data.root=.*DTTD_MOBILE_ROOT"):
        DTTDDataModule("dttd_mobile", root=tmp_path / "nope")
    with pytest.raises(DatasetError, match=r"\(not set\).*YCB_VIDEO_ROOT"):
        DTTDDataModule("ycb_video")
    with pytest.raises(ValueError, match="source"):
        DTTDDataModule("kitti")
    with pytest.raises(ValueError, match="posecnn"):
        DTTDDataModule("synthetic", mask_source="posecnn")


def test_setup_before_prepare_is_an_error(tmp_path):
    dm = DTTDDataModule("synthetic", data_dir=tmp_path, synthetic=TINY_SYNTHETIC)
    with pytest.raises(DatasetError, match="prepare_data"):
        dm.setup("fit")
    with pytest.raises(RuntimeError, match="setup"):
        _ = dm.num_classes


def test_synthetic_generated_once_and_keyed_by_config(tmp_path, monkeypatch):
    import dttd.data.synthetic as synthetic

    dm = DTTDDataModule("synthetic", data_dir=tmp_path, synthetic=TINY_SYNTHETIC,
                        batch_size=2, generator_workers=1, progress=False, **SMALL)  # fmt: skip
    dm.prepare_data()
    root = dm.synthetic_root()
    cfg = synthetic.SyntheticConfig.from_dict(TINY_SYNTHETIC)
    assert root == tmp_path / f"synthetic-{synthetic.config_hash(cfg)}"
    assert json.loads((root / "generator_config.json").read_text())["complete"] is True
    dm.setup()
    for split in (dm.train_dataset, dm.val_dataset, dm.test_dataset):
        assert len(split) > 0
    validate_sample(dm.val_dataset[0])
    assert torch.isfinite(dm.val_dataset[0]["depth_add"])  # synthetic frames have clean depth
    ids = [int(ln.split(",")[0]) for ln in (root / "config/objectids.csv").read_text().split()[1:]]
    assert dm.num_classes == max(ids) and len(dm.class_names) == len(ids)

    calls = []
    monkeypatch.setattr(synthetic, "generate_dataset", lambda *a, **k: calls.append(a))
    DTTDDataModule("synthetic", data_dir=tmp_path, synthetic=TINY_SYNTHETIC).prepare_data()
    assert calls == []  # complete: reused
    other = DTTDDataModule("synthetic", data_dir=tmp_path, synthetic={**TINY_SYNTHETIC, "seed": 5})
    other.prepare_data()
    assert len(calls) == 1 and calls[0][0] != root  # a changed config never reuses stale data


def test_synthetic_incomplete_dataset_is_regenerated(tmp_path, monkeypatch):
    import dttd.data.synthetic as synthetic

    dm = DTTDDataModule("synthetic", data_dir=tmp_path, synthetic=TINY_SYNTHETIC)
    root = dm.synthetic_root()
    root.mkdir(parents=True)
    (root / "generator_config.json").write_text(json.dumps({"complete": False}))
    calls = []
    monkeypatch.setattr(synthetic, "generate_dataset", lambda *a, **k: calls.append(a))
    dm.prepare_data()
    assert len(calls) == 1


@pytest.mark.parametrize("name", ["synthetic", "dttd_mobile", "ycb_video"])
def test_hydra_configs_match_constructor(name, tmp_path, monkeypatch, dttd_tree, ycb_tree):
    from hydra import compose, initialize_config_dir

    import dttd.lit.config  # noqa: F401  (registers the config schemas)

    monkeypatch.setenv("DTTD_MOBILE_ROOT", str(dttd_tree))
    monkeypatch.setenv("YCB_VIDEO_ROOT", str(ycb_tree))
    with initialize_config_dir(config_dir=str(CONF.parent), version_base="1.3"):
        composed = compose("train", overrides=[f"data={name}", f"paths.data_dir={tmp_path}"])
    cfg = composed.data  # conf/data/<name>.yaml on top of conf/data/default.yaml
    params = inspect.signature(DTTDDataModule.__init__).parameters
    assert set(cfg) - {"_target_"} == set(params) - {"self"}
    root = OmegaConf.create(
        {"paths": {"data_dir": str(tmp_path)}, "data": OmegaConf.to_container(cfg)}
    )
    if name == "ycb_video":
        root.data.train_split = "train_list.txt"
    dm = instantiate(root.data)
    assert isinstance(dm, DTTDDataModule) and dm.source == name
    if name != "synthetic":
        assert dm.root == (dttd_tree if name == "dttd_mobile" else ycb_tree)
    else:
        assert dm.synthetic_config["lidar"] == {"strength": 1.0}
        assert dm.synthetic_root().parent == tmp_path
