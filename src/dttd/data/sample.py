"""The sample contract: what every dataset yields for one object instance (docs/REFERENCE.md section 2).

A batch is the same dict with a leading batch dimension on every tensor (``frame`` becomes a
list of strings); ``torch.utils.data.default_collate`` builds it, so no custom collate is needed
as long as every dataset uses a fixed crop size ``S``, point count ``N`` and model-point count ``M``.
"""

from __future__ import annotations

from typing import TypedDict

import torch

from dttd.geometry import random_rotation, transform_points

__all__ = ["SAMPLE_KEYS", "Sample", "random_batch", "validate_sample"]


class Sample(TypedDict):
    rgb: torch.Tensor  # float32 (3, S, S), ImageNet-normalised on the 0-1 scale
    points: torch.Tensor  # float32 (N, 3), observed points, camera frame, metres
    choose: torch.Tensor  # int64 (N,), flat indices into the S x S crop
    model_points: torch.Tensor  # float32 (M, 3), CAD points, object frame, metres
    target: torch.Tensor  # float32 (M, 3), model_points under the ground-truth pose
    R: torch.Tensor  # float32 (3, 3)
    t: torch.Tensor  # float32 (3,)
    obj_id: torch.Tensor  # int64 (), 0-based class index
    depth_add: torch.Tensor  # float32 (), metres; NaN where no reference depth exists
    frame: str  # frame id, e.g. "scene38/data/00001"
    valid: torch.Tensor  # bool (), False for an instance whose detection was lost (YCB-Video with
    #   PoseCNN masks): its inputs are placeholders and the metrics count it as a failure


SAMPLE_KEYS = tuple(Sample.__annotations__)


def validate_sample(sample: dict) -> None:
    """Raise ``ValueError`` naming the offending key when ``sample`` breaks the contract."""
    missing = [k for k in SAMPLE_KEYS if k not in sample]
    if missing:
        raise ValueError(f"sample is missing keys {missing}")
    rgb, pts, choose = sample["rgb"], sample["points"], sample["choose"]
    if (
        rgb.dtype != torch.float32
        or rgb.ndim != 3
        or rgb.shape[0] != 3
        or rgb.shape[1] != rgb.shape[2]
    ):
        raise ValueError(f"rgb must be float32 (3, S, S), got {rgb.dtype} {tuple(rgb.shape)}")
    if pts.dtype != torch.float32 or pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"points must be float32 (N, 3), got {pts.dtype} {tuple(pts.shape)}")
    if choose.dtype != torch.int64 or choose.shape != (pts.shape[0],):
        raise ValueError(f"choose must be int64 (N,), got {choose.dtype} {tuple(choose.shape)}")
    S = rgb.shape[1]
    if choose.numel() and (int(choose.min()) < 0 or int(choose.max()) >= S * S):
        raise ValueError(f"choose indexes outside the {S}x{S} crop")
    mp, tg = sample["model_points"], sample["target"]
    if mp.ndim != 2 or mp.shape[1] != 3 or tg.shape != mp.shape:
        raise ValueError(
            f"model_points/target must be (M, 3), got {tuple(mp.shape)} / {tuple(tg.shape)}"
        )
    if sample["R"].shape != (3, 3) or sample["t"].shape != (3,):
        raise ValueError("R must be (3, 3) and t (3,)")
    if sample["valid"].dtype != torch.bool or sample["valid"].ndim != 0:
        raise ValueError("valid must be a bool scalar tensor")
    if sample["obj_id"].dtype != torch.int64 or sample["obj_id"].ndim != 0:
        raise ValueError("obj_id must be an int64 scalar tensor")


def random_batch(
    B: int = 3, S: int = 32, N: int = 48, M: int = 40, num_classes: int = 5, seed: int = 0
) -> dict:
    """A random batch in the sample contract's layout, for tests and benchmarks (no data):
    ``B`` instances of a random ``(M, 3)`` object 0.1 m across, about 0.7 m in front of the
    camera under a random pose; ``N`` observed points drawn from its posed model points with
    3 mm noise; a random ``S x S`` crop and ``choose``; classes ``0..num_classes-1`` in turn."""
    g = torch.Generator().manual_seed(seed)
    model_points = (torch.rand(B, M, 3, generator=g) - 0.5) * 0.1
    R = random_rotation(B, generator=g)
    t = torch.tensor([0.0, 0.0, 0.7]) + 0.05 * torch.randn(B, 3, generator=g)
    target = transform_points(R, t, model_points)
    idx = torch.randint(0, M, (B, N), generator=g)
    points = target.gather(1, idx[..., None].expand(-1, -1, 3)) + 0.003 * torch.randn(
        B, N, 3, generator=g
    )
    return {
        "rgb": torch.randn(B, 3, S, S, generator=g),
        "points": points,
        "choose": torch.randint(0, S * S, (B, N), generator=g),
        "model_points": model_points,
        "target": target,
        "R": R,
        "t": t,
        "obj_id": torch.arange(B) % num_classes,
    }
