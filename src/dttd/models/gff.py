"""Geometric feature filtering (GFF): a learnable global filter in the frequency domain along the
point axis (docs/REFERENCE.md section 1, step 4; the FMLP-Rec filter layer).

``y = LayerNorm(x + irfft(rfft(x) * W))`` with ``W`` complex ``(N//2 + 1, C)``, stored as a real
``(N//2 + 1, C, 2)`` parameter (``complex_weight``, as official; initialised ``0.02 * randn``).

Other point counts: a filter learned for ``num_points`` is resampled linearly along the frequency
axis (the relative frequency ``k / N`` is what the filter indexes), so inference works for any
``N``; at the configured ``N`` nothing is resampled.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

__all__ = ["GlobalFilter"]


class GlobalFilter(nn.Module):
    """``(B, N, C) -> (B, N, C)``.

    Args:
        num_points: N the filter is defined for (its ``N//2 + 1`` frequencies).
        dim: channel width C (``d_geo``, 256).
        dropout: dropout on the filtered signal before the residual (0.0, as official).
        init_std: scale of the random initial filter (0.02).
        eps: LayerNorm epsilon (1e-12, the official TF-style LayerNorm).
    """

    def __init__(
        self,
        num_points: int = 1000,
        dim: int = 256,
        dropout: float = 0.0,
        init_std: float = 0.02,
        eps: float = 1e-12,
    ):
        super().__init__()
        self.complex_weight = nn.Parameter(torch.randn(num_points // 2 + 1, dim, 2) * init_std)
        self.norm = nn.LayerNorm(dim, eps=eps)
        self.dropout = dropout

    def filter_weight(self, n: int) -> torch.Tensor:
        """Complex filter ``(n//2 + 1, C)`` for an ``n``-point signal (resampled if needed)."""
        w: torch.Tensor = self.complex_weight
        if w.shape[0] != n // 2 + 1:
            w = F.interpolate(
                w.permute(1, 2, 0).reshape(1, -1, w.shape[0]),
                size=n // 2 + 1,
                mode="linear",
                align_corners=True,
            )
            w = w.view(self.complex_weight.shape[1], 2, -1).permute(2, 0, 1)
        return torch.view_as_complex(w.contiguous())

    def filtered(self, x: torch.Tensor) -> torch.Tensor:
        """The filtered signal alone, before dropout, residual and normalisation."""
        n = x.shape[1]
        with torch.autocast(x.device.type, enabled=False):  # FFTs have no bf16 kernels
            spec = torch.fft.rfft(x.float(), dim=1, norm="ortho")
            return torch.fft.irfft(spec * self.filter_weight(n), n=n, dim=1, norm="ortho")

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = F.dropout(self.filtered(x), self.dropout, self.training)
        return self.norm(x.float() + y)
