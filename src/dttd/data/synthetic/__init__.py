"""Synthetic iPhone-LiDAR RGB-D data in the DTTD-Mobile layout (docs/REFERENCE.md, "Synthetic data").

``objects`` builds the 18 DTTD-Mobile-like objects, ``render`` samples and ray-casts scenes,
``lidar_noise`` degrades the clean depth like an iPhone LiDAR, ``generate`` writes datasets,
``calibrate`` measures depth-ADD over a strength sweep. CLI: ``python -m dttd.data.synthetic``.
"""

from .generate import (
    GENERATOR_VERSION,
    SyntheticConfig,
    config_hash,
    dataset_is_complete,
    frame_id,
    frame_ids,
    generate_dataset,
    generate_frame,
)
from .lidar_noise import LidarNoiseConfig, LidarNoiseResult, apply_lidar_noise, depth_add
from .objects import OBJECTS, ObjectSpec, build_object_mesh, object_family, sample_cad_points

__all__ = [
    "GENERATOR_VERSION",
    "OBJECTS",
    "LidarNoiseConfig",
    "LidarNoiseResult",
    "ObjectSpec",
    "SyntheticConfig",
    "apply_lidar_noise",
    "build_object_mesh",
    "config_hash",
    "dataset_is_complete",
    "depth_add",
    "frame_id",
    "frame_ids",
    "generate_dataset",
    "generate_frame",
    "object_family",
    "sample_cad_points",
]
