"""Data faults at the configuration level: dataset roots that are missing, not set, or without
the release's layout, and split files that do not exist. Each must give a clear message before
any work starts (before any frame is indexed).

Each test is one case of the reliability harness (``fault_case``).
"""

from __future__ import annotations

import pytest

from dttd.data import DatasetError, DTTDMobileDataset, YCBVideoDataset
from dttd.data.datamodule import DTTDDataModule

from .data_fixtures import copy_tree, format_fixtures

OPTIONS = {"num_points": 32, "crop_size": 16, "num_model_points": 20, "min_valid_pixels": 5,
           "index_cache": False, "progress": False}  # fmt: skip


@pytest.fixture(scope="module")
def template(tmp_path_factory):
    return format_fixtures.write_dttd_tree(tmp_path_factory.mktemp("root-template"), n_frames=2)


@pytest.fixture
def no_indexing(monkeypatch):
    """Any attempt to index a frame fails loudly (the error must come before that)."""

    def boom(self):
        raise AssertionError("a dataset was indexed before the configuration error")

    monkeypatch.setattr(DTTDMobileDataset, "_scan_frames", boom)
    monkeypatch.setattr(YCBVideoDataset, "_scan_frames", boom)


@pytest.mark.parametrize("source", ["dttd_mobile", "ycb_video"])
def test_root_does_not_exist(fault_case, tmp_path, source):
    root = tmp_path / "nowhere"
    with fault_case.expect_error(
        f"{source} root does not exist", DatasetError, [root, "data.root"]
    ):
        DTTDDataModule(source, root=root, **OPTIONS)


@pytest.mark.parametrize("source", ["dttd_mobile", "ycb_video"])
def test_root_not_set(fault_case, monkeypatch, source):
    env = {"dttd_mobile": "DTTD_MOBILE_ROOT", "ycb_video": "YCB_VIDEO_ROOT"}[source]
    monkeypatch.delenv(env, raising=False)
    with fault_case.expect_error(
        f"{source} root not set", DatasetError, ["data.root", env, "not set"]
    ):
        DTTDDataModule(source, root=None, **OPTIONS)


def test_root_is_a_file(fault_case, tmp_path):
    root = tmp_path / "tree.tar"
    root.write_bytes(b"not a directory")
    with fault_case.expect_error("dttd_mobile root is a file", DatasetError, [root]):
        DTTDDataModule("dttd_mobile", root=root, **OPTIONS)


@pytest.mark.parametrize(
    ("source", "keep"),
    [("dttd_mobile", None), ("dttd_mobile", "data"), ("ycb_video", "image_sets")],
    ids=["dttd-empty", "dttd-no-config", "ycb-no-data"],
)
def test_root_without_layout(fault_case, tmp_path, source, keep):
    root = tmp_path / "some folder"
    root.mkdir()
    if keep:
        (root / keep).mkdir()
    missing = "config/" if keep == "data" else "data/"
    with fault_case.expect_error(f"{source} root without {missing}", DatasetError, [root, missing]):
        DTTDDataModule(source, root=root, **OPTIONS)


def test_root_one_level_too_deep(fault_case, template, tmp_path):
    root = copy_tree(template, tmp_path / "tree")
    with fault_case.expect_error(
        "dttd_mobile root pointing at data/ inside the tree", DatasetError, [root / "data"]
    ):
        DTTDDataModule("dttd_mobile", root=root / "data", **OPTIONS)


@pytest.mark.parametrize("stage", ["fit", "test"])
def test_missing_split_before_indexing(fault_case, template, tmp_path, no_indexing, stage):
    root = copy_tree(template, tmp_path / "tree")
    dm = DTTDDataModule("dttd_mobile", root=root, test_split="config/nope.txt", **OPTIONS)
    with fault_case.expect_error(
        f"test split missing, setup('{stage}') fails before indexing",
        DatasetError,
        ["nope.txt", "test_split"],
    ):
        dm.setup(stage)


def test_missing_train_split_before_indexing(fault_case, template, tmp_path, no_indexing):
    root = copy_tree(template, tmp_path / "tree")
    (root / "config" / "train_data_list.txt").unlink()
    dm = DTTDDataModule("dttd_mobile", root=root, **OPTIONS)
    with fault_case.expect_error(
        "train split missing, setup() fails before indexing",
        DatasetError,
        ["train_data_list.txt", "train_split"],
    ):
        dm.setup()


def test_synthetic_root_not_generated(fault_case, tmp_path):
    root = tmp_path / "synthetic-given"
    root.mkdir()
    dm = DTTDDataModule("synthetic", root=root, **OPTIONS)
    with fault_case.expect_error(
        "synthetic root given but not generated", DatasetError, [root, "generator_config.json"]
    ):
        dm.prepare_data()


def test_valid_root_with_unicode(fault_case, template, tmp_path):
    root = copy_tree(template, tmp_path / "données ü 数据 x")
    dm = DTTDDataModule("dttd_mobile", root=root, val_size=1, batch_size=2, **OPTIONS)
    dm.setup()
    batch = next(iter(dm.train_dataloader()))
    fault_case.recovered(
        "datamodule on a root with spaces and unicode",
        len(dm.train_dataset) == 3 and bool(batch["points"].isfinite().all()),
        f"root {root.name!r}: train / val / test built, a batch loads",
    )
