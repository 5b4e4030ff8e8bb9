"""DTTD platform: robust 6DoF object pose estimation from RGB-D (DTTDNet)."""

__version__ = "0.1.0"
