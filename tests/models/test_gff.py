"""GFF: identity filter = identity before the residual / normalisation, for any point count."""

from __future__ import annotations

import pytest
import torch

from dttd.models.gff import GlobalFilter


@pytest.mark.parametrize("n", [1000, 999, 64, 37, 2500])
def test_identity_filter_is_identity_for_any_n(n):
    gff = GlobalFilter(num_points=1000, dim=8)
    with torch.no_grad():
        gff.complex_weight.zero_()
        gff.complex_weight[..., 0] = 1.0  # 1 + 0i at every frequency
    x = torch.randn(2, n, 8)
    torch.testing.assert_close(gff.filtered(x), x, atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(gff(x), gff.norm(2 * x), atol=1e-5, rtol=1e-5)


def test_filter_acts_per_frequency():
    gff = GlobalFilter(num_points=16, dim=3)
    with torch.no_grad():
        gff.complex_weight.zero_()
        gff.complex_weight[0, :, 0] = 1.0  # keep only the DC component
    x = torch.randn(2, 16, 3)
    torch.testing.assert_close(
        gff.filtered(x), x.mean(dim=1, keepdim=True).expand_as(x), atol=1e-5, rtol=1e-5
    )


def test_resampled_filter_keeps_its_endpoints():
    gff = GlobalFilter(num_points=100, dim=4)
    w = gff.filter_weight(40)
    assert w.shape == (21, 4) and w.is_complex()
    full = torch.view_as_complex(gff.complex_weight.detach())
    torch.testing.assert_close(w[0].detach(), full[0])
    torch.testing.assert_close(w[-1].detach(), full[-1])
