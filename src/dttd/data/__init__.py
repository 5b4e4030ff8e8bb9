"""Datasets of object instances (DTTD-Mobile, YCB-Video, synthetic) and the DataModule."""

from dttd.data.checks import DatasetError
from dttd.data.dttd_mobile import DTTDMobileDataset
from dttd.data.sample import SAMPLE_KEYS, Sample, validate_sample
from dttd.data.ycb_video import YCBVideoDataset

__all__ = [
    "SAMPLE_KEYS",
    "DTTDMobileDataset",
    "DatasetError",
    "Sample",
    "YCBVideoDataset",
    "validate_sample",
]
