"""Small DTTDNet builders and random batches for the model tests (CPU, seconds)."""

from __future__ import annotations

import pytest

from dttd.data.sample import random_batch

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


#: A random batch in the sample contract's layout (the package's own helper).
make_batch = random_batch


@pytest.fixture
def tiny() -> dict:
    """Keyword arguments of a tiny DTTDNet."""
    return dict(TINY)


@pytest.fixture(name="make_batch")
def make_batch_fixture():
    """The :func:`make_batch` factory (conftest modules are not importable by the tests)."""
    return make_batch
