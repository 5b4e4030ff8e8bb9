"""The table of data sources: what ``data.source`` can name and what each needs.

Adding a source = its dataset class (an :class:`~dttd.data.instances.InstanceDataset`) + one
row here + one ``conf/data/<name>.yaml`` (which inherits ``conf/data/default.yaml``).
"""

from __future__ import annotations

import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

__all__ = ["SOURCES", "DataSource", "get_source", "synthetic_dataset_dir"]


@dataclass(frozen=True)
class DataSource:
    """One data source.

    name: the ``data.source`` value.
    dataset: ``"module:Class"`` of its dataset (imported when first used).
    splits: default split files relative to the root; ``None`` = the source has no such list
        (validation is then a fixed-seed subset of the test frames).
    root_env_var: the environment variable its ``conf/data`` file reads the root from
        (``None``: no root needed, the data is generated).
    required_layout: directories the root must hold (any one of each tuple), checked before any
        work so that a wrong path fails at once.
    generated: the data is generated on first use into ``synthetic_dataset_dir``.
    options: dataset keyword arguments only this source takes (the DataModule passes them).
    split_kind: what a split names: ``"file"`` (a frame list) or ``"directory"`` (BOP: a
        directory of scenes).
    """

    name: str
    dataset: str
    splits: Mapping[str, str | None]
    root_env_var: str | None = None
    required_layout: tuple[tuple[str, ...], ...] = ()
    generated: bool = False
    options: tuple[str, ...] = ()
    split_kind: str = "file"

    def dataset_class(self) -> type:
        import importlib

        module, name = self.dataset.split(":")
        return getattr(importlib.import_module(module), name)


_DTTD_SPLITS = {"train": "config/train_data_list.txt", "test": "config/test_data_list.txt"}

SOURCES: dict[str, DataSource] = {
    source.name: source
    for source in (
        DataSource(
            "synthetic",
            "dttd.data.dttd_mobile:DTTDMobileDataset",
            {**_DTTD_SPLITS, "val": "config/val_data_list.txt"},
            generated=True,
        ),
        DataSource(
            "dttd_mobile",
            "dttd.data.dttd_mobile:DTTDMobileDataset",
            {**_DTTD_SPLITS, "val": None},
            root_env_var="DTTD_MOBILE_ROOT",
            required_layout=(("data",), ("config",)),
        ),
        DataSource(
            "ycb_video",
            "dttd.data.ycb_video:YCBVideoDataset",
            {"train": "image_sets/train.txt", "val": None, "test": "image_sets/keyframe.txt"},
            root_env_var="YCB_VIDEO_ROOT",
            required_layout=(("data", "data_syn"),),
            options=("mask_source",),
        ),
        DataSource(
            "bop",
            "dttd.data.bop:BOPDataset",
            {"train": "train_pbr", "val": None, "test": "test"},
            root_env_var="BOP_ROOT",
            required_layout=(("models",),),
            options=("targets_file",),
            split_kind="directory",
        ),
    )
}


def get_source(name: str) -> DataSource:
    """The row of ``name``; a ``ValueError`` lists the known sources."""
    try:
        return SOURCES[name]
    except KeyError:
        raise ValueError(f"data.source must be one of {tuple(SOURCES)}, got {name!r}") from None


def synthetic_dataset_dir(data_dir: str | os.PathLike, synthetic: Mapping[str, Any] | None) -> Path:
    """``<data_dir>/synthetic-<hash>``: where the generator config ``synthetic``
    (:class:`~dttd.data.synthetic.SyntheticConfig` fields) is generated and cached; the hash
    changes with any field, so a changed config never reuses stale data."""
    from dttd.data.synthetic import SyntheticConfig, config_hash

    cfg = SyntheticConfig.from_dict(dict(synthetic or {}))
    return Path(data_dir) / f"synthetic-{config_hash(cfg)}"
