"""DenseFusion's iterative pose refiner (Wang et al., CVPR 2019, section 3.4; the release's
``PoseRefineNet``).

Given a pose estimate ``(R, t)`` of an instance, the observed points are mapped into the
estimate's object frame, ``R^T (x - t)``; per point they pass through two 1x1 convolutions
(``3 -> 64 -> 128``), the estimator's per-point colour embedding through two more (``d_rgb -> 64
-> 128``); the concatenation of both stages (``64 + 64 + 128 + 128 = 384`` channels) through
``384 -> 512 -> 1024``, averaged over the points into one global feature. Two per-class MLPs
(``1024 -> 512 -> 128``) predict a residual quaternion and translation, composed onto the
estimate: ``R' = R dR``, ``t' = R dt + t``. Iterating feeds the refined pose back in, each
iteration from the previous one's pose without gradient (as in the release, so every iteration
learns to correct the pose it is given).

At the release's widths and 21 classes the refiner has 1,941,331 parameters, the release's count
(``tests/models/test_refiner.py``). One difference: the rotation output's bias starts at the
identity quaternion, so that the first refinements leave the estimate nearly as it is instead of
turning it by a random rotation.
"""

from __future__ import annotations

from collections.abc import Sequence

import torch
import torch.nn.functional as F
from torch import nn

from dttd.geometry import quaternion_to_matrix

__all__ = ["PoseRefiner"]


class PoseRefiner(nn.Module):
    """Args (defaults = the release's): ``num_classes``; ``d_rgb`` the estimator's colour
    embedding width; ``point_widths`` the two per-point convolutions of each modality;
    ``fusion_widths`` the two on the concatenated per-point features (the second is the global
    feature's width); ``head_widths`` the hidden widths of the rotation and translation MLPs.
    """

    def __init__(
        self,
        num_classes: int,
        d_rgb: int = 32,
        point_widths: Sequence[int] = (64, 128),
        fusion_widths: Sequence[int] = (512, 1024),
        head_widths: Sequence[int] = (512, 128),
    ):
        super().__init__()
        if len(point_widths) != 2 or len(fusion_widths) != 2 or len(head_widths) != 2:
            raise ValueError(
                "the refiner's point_widths, fusion_widths and head_widths need two entries each, "
                f"got {list(point_widths)}, {list(fusion_widths)}, {list(head_widths)}"
            )
        w1, w2 = (int(w) for w in point_widths)
        f1, f2 = (int(w) for w in fusion_widths)
        h1, h2 = (int(w) for w in head_widths)
        self.num_classes = int(num_classes)
        self.point_conv1, self.point_conv2 = nn.Linear(3, w1), nn.Linear(w1, w2)
        self.colour_conv1, self.colour_conv2 = nn.Linear(d_rgb, w1), nn.Linear(w1, w2)
        self.fusion_conv1, self.fusion_conv2 = nn.Linear(2 * w1 + 2 * w2, f1), nn.Linear(f1, f2)
        self.rot_mlp = nn.Sequential(nn.Linear(f2, h1), nn.ReLU(), nn.Linear(h1, h2), nn.ReLU())
        self.trans_mlp = nn.Sequential(nn.Linear(f2, h1), nn.ReLU(), nn.Linear(h1, h2), nn.ReLU())
        self.rot_out = nn.Linear(h2, self.num_classes * 4)
        self.trans_out = nn.Linear(h2, self.num_classes * 3)
        with torch.no_grad():  # unlike the release, an untrained refiner starts near "no change"
            self.rot_out.bias.view(self.num_classes, 4).copy_(torch.tensor([1.0, 0, 0, 0]))

    def delta(
        self, local: torch.Tensor, colour: torch.Tensor, obj_id: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """``local (B, N, 3)`` points in the estimate's object frame (m), ``colour (B, N, d_rgb)``,
        ``obj_id (B,)`` -> the residual ``dR (B, 3, 3)`` and ``dt (B, 3)`` metres."""
        geo_1, col_1 = F.relu(self.point_conv1(local)), F.relu(self.colour_conv1(colour))
        geo_2, col_2 = F.relu(self.point_conv2(geo_1)), F.relu(self.colour_conv2(col_1))
        fused = torch.cat([geo_1, col_1, geo_2, col_2], dim=-1)
        glob = F.relu(self.fusion_conv2(F.relu(self.fusion_conv1(fused)))).mean(1)  # (B, f2)
        B = glob.shape[0]
        rows = torch.arange(B, device=glob.device)
        quat = self.rot_out(self.rot_mlp(glob)).view(B, self.num_classes, 4)[rows, obj_id]
        dt = self.trans_out(self.trans_mlp(glob)).view(B, self.num_classes, 3)[rows, obj_id]
        return quaternion_to_matrix(quat.float()), dt.float()

    def forward(
        self,
        points: torch.Tensor,
        colour: torch.Tensor,
        obj_id: torch.Tensor,
        R: torch.Tensor,
        t: torch.Tensor,
        iterations: int,
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Refine ``R (B, 3, 3)``, ``t (B, 3)`` (camera frame, m) ``iterations`` times from
        ``points (B, N, 3)`` (camera frame, m) and ``colour (B, N, d_rgb)``.

        Returns every iteration's pose, ``(B, iterations, 3, 3)`` and ``(B, iterations, 3)``;
        each iteration starts from the previous one's pose detached.
        """
        if iterations < 1:
            raise ValueError(f"refine iterations must be >= 1, got {iterations}")
        Rs, ts = [], []
        R, t = R.detach().float(), t.detach().float()
        points = points.float()
        for _ in range(iterations):
            local = (points - t[:, None]) @ R  # (B, N, 3): R^T (x - t)
            dR, dt = self.delta(local, colour, obj_id)
            R_new = R @ dR
            t_new = (R @ dt[..., None]).squeeze(-1) + t
            Rs.append(R_new)
            ts.append(t_new)
            R, t = R_new.detach(), t_new.detach()
        return torch.stack(Rs, dim=1), torch.stack(ts, dim=1)
