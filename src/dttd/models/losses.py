"""DTTDNet's training losses (DESIGN.md section 1, "Losses").

* ADD with confidence: ``L_ADD = mean_i(c_i dis_i - w log c_i)`` over the N per-point poses, with
  ``dis_i`` the ADD (ADD-S for symmetric instances) of point i's pose over the M model points.
* Chamfer distance (the paper's equation, squared distances, both directions) between the
  decoder's reconstruction and a reference set.
* ``L = L_ADD + cdl_weight * L_CD``.

Cost: the ADD of every per-point pose is ``||D_i m + e_i||`` with ``D_i = R_i - R_gt`` and
``e_i = t_i - t_gt``. Its square is a quadratic form in ``m``, so all ``(B, N, M)`` squared
distances come from ONE matmul of 10 per-pose coefficients with 10 per-model-point monomials;
nothing of size ``(B, N, M, 3)`` is materialised, in the forward or the backward pass. Nearest
neighbours (ADD-S, Chamfer) are searched without gradient, then only the matched pairs are
differentiated.
"""

from __future__ import annotations

from typing import Literal

import torch

from dttd.geometry import quaternion_to_matrix, transform_points

__all__ = ["PoseLoss", "add_per_pose", "adds_per_pose", "chamfer_distance", "nearest_indices"]

CdlReference = Literal["cad", "cad_posed", "depth", "none"]
_EPS_SQ = 1e-20  # floor of squared distances before sqrt: finite gradients at exact poses


def _sqrt(sq: torch.Tensor) -> torch.Tensor:
    return sq.clamp_min(_EPS_SQ).sqrt()


def add_per_pose(
    R: torch.Tensor,
    t: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    model_points: torch.Tensor,
) -> torch.Tensor:
    """ADD of many candidate poses per instance.

    Args:
        R, t: ``(B, N, 3, 3)``, ``(B, N, 3)`` candidate poses; R_gt, t_gt: ``(B, 3, 3)``, ``(B, 3)``.
        model_points: ``(B, M, 3)`` object-frame points, metres.
    Returns:
        ``(B, N)``: mean over the M points of ``||(R p + t) - (R_gt p + t_gt)||``, metres.
    """
    D = R - R_gt[:, None]  # (B, N, 3, 3)
    e = t - t_gt[:, None]  # (B, N, 3)
    G = D.transpose(-1, -2) @ D  # (B, N, 3, 3): ||D p + e||^2 = p'Gp + 2 (D'e).p + e.e
    De = (D.transpose(-1, -2) @ e[..., None]).squeeze(-1)
    coef = torch.stack(
        [
            G[..., 0, 0], G[..., 1, 1], G[..., 2, 2],
            2 * G[..., 0, 1], 2 * G[..., 0, 2], 2 * G[..., 1, 2],
            2 * De[..., 0], 2 * De[..., 1], 2 * De[..., 2],
            (e * e).sum(-1),
        ],
        dim=-1,
    )  # fmt: skip
    x, y, z = model_points.unbind(-1)
    mono = torch.stack(
        [x * x, y * y, z * z, x * y, x * z, y * z, x, y, z, torch.ones_like(x)], dim=-1
    )
    sq = coef @ mono.transpose(1, 2)  # (B, N, M)
    return _sqrt(sq).mean(dim=-1)


def nearest_indices(query: torch.Tensor, ref: torch.Tensor, chunk: int = 2**22) -> torch.Tensor:
    """Index into ``ref`` of each query point's nearest neighbour, without gradient.

    ``query (..., Q, 3)``, ``ref (..., K, 3)`` (same leading dims) -> ``(..., Q)`` int64. Works in
    chunks of about ``chunk`` distances so memory stays bounded.
    """
    with torch.no_grad():
        lead = query.shape[:-2]
        q = query.reshape(-1, *query.shape[-2:]).float()
        r = ref.reshape(-1, *ref.shape[-2:]).float()
        per = max(1, chunk // max(1, q.shape[1] * r.shape[1]))
        idx = [
            torch.cdist(q[i : i + per], r[i : i + per]).argmin(-1)
            for i in range(0, q.shape[0], per)
        ]
        return torch.cat(idx).reshape(*lead, query.shape[-2])


def adds_per_pose(
    R: torch.Tensor, t: torch.Tensor, target: torch.Tensor, model_points: torch.Tensor
) -> torch.Tensor:
    """ADD-S of many candidate poses per instance (the metric's direction: for each ground-truth
    point, the distance to the nearest predicted point).

    ``R (B,N,3,3)``, ``t (B,N,3)``, ``target (B,M,3)`` (model points under the GT pose),
    ``model_points (B,M,3)`` -> ``(B, N)`` metres.
    """
    pred = transform_points(R, t, model_points[:, None])  # (B, N, M, 3)
    tgt = target[:, None].expand_as(pred)
    nn = nearest_indices(tgt, pred)  # (B, N, M)
    matched = pred.gather(2, nn[..., None].expand(*nn.shape, 3))
    return _sqrt((matched - tgt).square().sum(-1)).mean(-1)


def chamfer_distance(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """Chamfer distance (the paper's equation): mean over ``a`` of the squared distance to the
    nearest point of ``b``, plus the same from ``b`` to ``a``.

    ``a (B, N, 3)``, ``b (B, M, 3)`` -> ``(B,)``, square metres.
    """
    nn_ab = nearest_indices(a, b)
    nn_ba = nearest_indices(b, a)
    d_ab = (a - b.gather(1, nn_ab[..., None].expand(-1, -1, 3))).square().sum(-1).mean(-1)
    d_ba = (b - a.gather(1, nn_ba[..., None].expand(-1, -1, 3))).square().sum(-1).mean(-1)
    return d_ab + d_ba


class PoseLoss:
    """``L = L_ADD + cdl_weight * L_CD``.

    Args:
        w: weight of the confidence regulariser ``-w log c`` (0.015; the training schedule
            lowers it, and ``__call__`` accepts an override).
        cdl_weight: lambda of the Chamfer term (0.3).
        cdl_reference: what the reconstruction is compared with: ``"cad"`` = ``model_points``
            in the object frame (the paper's choice), ``"cad_posed"`` = ``target``,
            ``"depth"`` = the observed ``points``, ``"none"`` = no Chamfer term (reported as 0;
            the decoder output, if any, is ignored).
    """

    def __init__(
        self, w: float = 0.015, cdl_weight: float = 0.3, cdl_reference: CdlReference = "cad"
    ):
        refs = ("cad", "cad_posed", "depth", "none")
        if cdl_reference not in refs:
            raise ValueError(f"cdl_reference must be one of {refs}, got {cdl_reference!r}")
        self.w, self.cdl_weight, self.cdl_reference = w, cdl_weight, cdl_reference

    def __call__(
        self, out: dict, batch: dict, symmetric: torch.Tensor | None = None, w: float | None = None
    ) -> dict[str, torch.Tensor]:
        """Args:
            out: DTTDNet output (``quat``, ``trans``, ``conf``, ``recon``).
            batch: needs ``model_points``, ``target``, ``R``, ``t`` (and ``points`` for
                ``cdl_reference="depth"``).
            symmetric: ``(B,)`` bool, ADD-S for those instances (None = none symmetric).
            w: overrides the constructor's ``w``.
        Returns:
            scalars ``loss``, ``add`` (L_ADD), ``chamfer`` (L_CD), ``dis`` (mean over the batch of
            the ADD(-S) of the most confident point, metres, detached).
        """
        w = self.w if w is None else w
        quat, trans = out["quat"].float(), out["trans"].float()
        conf = out["conf"].float()
        model_points, target = batch["model_points"].float(), batch["target"].float()
        R_gt, t_gt = batch["R"].float(), batch["t"].float()
        R = quaternion_to_matrix(quat)
        dis = add_per_pose(R, trans, R_gt, t_gt, model_points)  # (B, N)
        if symmetric is not None and bool(symmetric.any()):
            sym = symmetric.to(device=dis.device, dtype=torch.bool)
            dis_sym = adds_per_pose(R[sym], trans[sym], target[sym], model_points[sym])
            dis = dis.index_put((sym.nonzero().squeeze(1),), dis_sym)
        add_loss = (conf * dis - w * torch.log(conf.clamp_min(1e-12))).mean()
        best = conf.argmax(dim=1, keepdim=True)
        best_dis = dis.gather(1, best).mean().detach()
        chamfer = add_loss.new_zeros(())
        if self.cdl_reference != "none":
            if "recon" not in out:
                raise ValueError(
                    f"cdl_reference={self.cdl_reference!r} needs out['recon'] (a model with a decoder)"
                )
            ref = {"cad": model_points, "cad_posed": target}.get(self.cdl_reference)
            ref = batch["points"].float() if ref is None else ref
            chamfer = chamfer_distance(out["recon"].float(), ref).mean()
        return {
            "loss": add_loss + self.cdl_weight * chamfer,
            "add": add_loss,
            "chamfer": chamfer,
            "dis": best_dis,
        }
