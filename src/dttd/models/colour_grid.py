"""A colour grid per object: the appearance copy classifier's field as a table, not an MLP.

Each class owns a ``G x G x G`` grid of colours over its model's bounding box (from the model
points, plus a margin), read by trilinear interpolation. A grid cell is a free parameter that
the pixels landing near it pull towards their colour, so the field learns a print in as many
steps as each part of the object is seen, independently of every other part and object; a
small shared MLP (the classifier's default field) must fit every object's print with the same
few weights and learns it slowly (``tools/probe_vote_translation.py``'s ``gt_pose`` oracle
measures how well a field alone picks the copy).

The interpolation is 8 gathers (``index_select``) and a weighted sum: it exports to ONNX with any
opset, unlike a 5-D ``grid_sample``.
"""

from __future__ import annotations

from collections.abc import Mapping

import torch
from torch import nn

__all__ = ["ColourGrid"]

#: the 8 corners of a cell, (8, 3) offsets in cells
_CORNERS = torch.tensor([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])


class ColourGrid(nn.Module):
    """``colour_at(x (B, M, 3) object frame, m; obj_id (B,))`` -> ``(B, M, 3)`` colours.

    ``size`` cells per axis (at least 2); ``half_extent`` (m): the box ``[-h, h]^3`` of a class
    whose bounds were not set (:meth:`set_bounds`). Points outside a class's box read its
    border (they are background or flying pixels, whatever colour they get). The colours start
    at 0 (the mean of ImageNet-normalised colours).
    """

    lower: torch.Tensor
    upper: torch.Tensor
    corner_offsets: torch.Tensor

    def __init__(self, num_classes: int, size: int = 24, half_extent: float = 0.15):
        super().__init__()
        if size < 2 or num_classes < 1 or not half_extent > 0:
            raise ValueError(
                f"need size >= 2, num_classes >= 1, half_extent > 0, got {size}, "
                f"{num_classes}, {half_extent}"
            )
        self.size, self.num_classes = int(size), int(num_classes)
        self.colours = nn.Parameter(torch.zeros(num_classes * size**3, 3))
        self.register_buffer("lower", torch.full((num_classes, 3), -float(half_extent)))
        self.register_buffer("upper", torch.full((num_classes, 3), float(half_extent)))
        # each corner's offset in the flat table from its cell's lower corner (fixed by the
        # size: not saved with the weights)
        step = torch.tensor([size * size, size, 1])
        self.register_buffer("corner_offsets", (_CORNERS * step).sum(-1), persistent=False)

    def set_bounds(self, model_points: Mapping[int, torch.Tensor], margin: float = 0.005) -> None:
        """Each class's box from its model points ``{class: (M, 3) metres}``, ``margin`` (m)
        beyond them on every side; classes left out keep theirs."""
        with torch.no_grad():
            for c, pts in model_points.items():
                if not 0 <= int(c) < self.num_classes or len(pts) == 0:
                    continue
                pts = torch.as_tensor(pts).to(self.lower)
                self.lower[int(c)] = pts.amin(0) - margin
                self.upper[int(c)] = pts.amax(0) + margin

    def colour_at(self, x: torch.Tensor, obj_id: torch.Tensor) -> torch.Tensor:
        G = self.size
        lo, hi = self.lower[obj_id][:, None], self.upper[obj_id][:, None]  # (B, 1, 3)
        u = ((x - lo) / (hi - lo)).clamp(0.0, 1.0) * (G - 1)  # (B, M, 3) in cells
        cell = u.detach().floor().clamp(max=G - 2)
        frac = u - cell  # (B, M, 3) in [0, 1]
        i = cell.long()
        base = (i[..., 0] * G + i[..., 1]) * G + i[..., 2] + (obj_id * G**3)[:, None]  # (B, M)
        flat = base[..., None] + self.corner_offsets  # (B, M, 8)
        ax = torch.stack([1 - frac, frac], dim=-1)  # (B, M, 3, 2): lower, upper corner weights
        w = ax[..., 0, :, None, None] * ax[..., 1, None, :, None] * ax[..., 2, None, None, :]
        w = w.flatten(-3)  # (B, M, 8) in _CORNERS' order (x slowest)
        # index_select's backward (index_add) is several times faster on CPU than embedding's
        values = self.colours.index_select(0, flat.flatten()).view(*flat.shape, 3)  # (B, M, 8, 3)
        return (w[..., None, :].to(values.dtype) @ values).squeeze(-2)
