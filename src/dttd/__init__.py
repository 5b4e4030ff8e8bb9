"""DTTD platform: robust 6DoF object pose estimation from RGB-D (DTTDNet)."""

from typing import Any

__version__ = "0.1.0"
__all__ = ["PosePredictor", "__version__"]


def __getattr__(name: str) -> Any:
    # ``from dttd import PosePredictor`` without importing torch for ``import dttd`` alone
    if name == "PosePredictor":
        from dttd.inference.predictor import PosePredictor

        return PosePredictor
    raise AttributeError(f"module 'dttd' has no attribute {name!r}")
