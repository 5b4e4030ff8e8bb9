"""Small DTTDNet builders and random batches for the model tests (CPU, seconds)."""

from __future__ import annotations

import pytest
import torch

from dttd.geometry import random_rotation, transform_points

# A deliberately tiny network: every structural feature of the paper's model, few parameters.
TINY = dict(
    rgb_base_width=8,
    psp_channels=16,
    up_channels=(16, 8, 8),
    d_rgb=16,
    point_widths=(8, 16),
    point_global_width=32,
    point_code_dim=16,
    decoder_widths=(16, 32),
    modality_d_model=16,
    modality_heads=2,
    modality_ffn=32,
    pointwise_d_model=32,
    pointwise_heads=4,
    pointwise_ffn=32,
    head_widths=(32, 16, 16),
)


def make_batch(
    B: int = 3, S: int = 32, N: int = 48, M: int = 40, num_classes: int = 5, seed: int = 0
) -> dict:
    """A random batch in the sample contract's layout (object about 0.7 m in front)."""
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


@pytest.fixture
def tiny() -> dict:
    """Keyword arguments of a tiny DTTDNet."""
    return dict(TINY)


@pytest.fixture(name="make_batch")
def make_batch_fixture():
    """The :func:`make_batch` factory (conftest modules are not importable by the tests)."""
    return make_batch
