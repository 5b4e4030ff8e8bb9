"""The pose networks and their losses. The contract every network meets: dttd.models.contract
(and docs/ARCHITECTURE.md); the networks: DTTDNet (the paper's) and DenseFusion (its baseline)."""

from dttd.models.contract import full_model_config, model_label, select_pose
from dttd.models.densefusion import DenseFusion
from dttd.models.dttdnet import DTTDNet
from dttd.models.losses import PoseLoss, add_per_pose, adds_per_pose, chamfer_distance
from dttd.models.rgb_encoder import load_imagenet_weights

__all__ = [
    "DTTDNet",
    "DenseFusion",
    "PoseLoss",
    "add_per_pose",
    "adds_per_pose",
    "chamfer_distance",
    "full_model_config",
    "load_imagenet_weights",
    "model_label",
    "select_pose",
]
