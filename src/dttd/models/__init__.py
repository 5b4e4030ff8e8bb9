"""DTTDNet and its losses (docs/REFERENCE.md section 1; interface in docs/ARCHITECTURE.md)."""

from dttd.models.dttdnet import CPU_PRESET, VARIANTS, DTTDNet, select_pose
from dttd.models.losses import PoseLoss, add_per_pose, adds_per_pose, chamfer_distance
from dttd.models.rgb_encoder import load_imagenet_weights

__all__ = [
    "CPU_PRESET",
    "VARIANTS",
    "DTTDNet",
    "PoseLoss",
    "add_per_pose",
    "adds_per_pose",
    "chamfer_distance",
    "load_imagenet_weights",
    "select_pose",
]
