"""DTTDNet's training losses (docs/REFERENCE.md section 1, "Losses").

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

from collections.abc import Mapping
from typing import Any, Literal

import torch

from dttd.geometry import equivalent_poses, quaternion_to_matrix, transform_points

__all__ = [
    "PoseLoss",
    "add_per_pose",
    "adds_per_pose",
    "chamfer_distance",
    "nearest_indices",
    "nearest_symmetric_target",
]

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
        R, t: ``(B, N, 3, 3)``, ``(B, N, 3)`` candidate poses; R_gt, t_gt: ``(B, 3, 3)``, ``(B, 3)``
            (one ground truth per instance) or ``(B, N, 3, 3)``, ``(B, N, 3)`` (one per candidate,
            e.g. the nearest symmetric copy of the ground truth).
        model_points: ``(B, M, 3)`` object-frame points, metres.
    Returns:
        ``(B, N)``: mean over the M points of ``||(R p + t) - (R_gt p + t_gt)||``, metres.
    """
    D = R - (R_gt[:, None] if R_gt.ndim == 3 else R_gt)  # (B, N, 3, 3)
    e = t - (t_gt[:, None] if t_gt.ndim == 2 else t_gt)  # (B, N, 3)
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


def nearest_symmetric_target(
    R: torch.Tensor,
    t: torch.Tensor,
    R_gt: torch.Tensor,
    t_gt: torch.Tensor,
    model_points: torch.Tensor,
    symmetries: torch.Tensor,
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """For each candidate pose, the symmetric copy of the ground truth it is closest to.

    The copies are ``(R_gt S_R, t_gt + R_gt S_t)`` for the transforms ``S`` of ``symmetries``;
    "closest" is the mean squared ADD over the model points, which is closed-form in their mean
    ``mu`` and second moment ``Sigma`` (``tr(D Sigma D^T) + 2 e.D mu + |e|^2`` with
    ``D = R - R_k``, ``e = t - t_k``, expanded into three matmuls), so K copies cost O(K) per
    candidate, not O(K M).
    No gradient flows through the choice.

    Args:
        R, t: ``(B, N, 3, 3)``, ``(B, N, 3)`` candidate poses; R_gt, t_gt: ``(B, 3, 3)``, ``(B, 3)``.
        model_points: ``(B, M, 3)`` object-frame points, metres.
        symmetries: ``(B, K, 4, 4)`` each instance's transforms (metres; identity included,
            padded with copies of it).
    Returns:
        ``(R_target (B, N, 3, 3), t_target (B, N, 3), index (B, N) int64)``: the copy of each
        candidate and its index into ``symmetries``.
    """
    with torch.no_grad():
        S = symmetries.to(R.dtype)
        R_k, t_k = equivalent_poses(R_gt, t_gt, S)  # (B, K, 3, 3), (B, K, 3)
        mu = model_points.mean(dim=1)  # (B, 3)
        sigma = model_points.transpose(1, 2) @ model_points / model_points.shape[1]  # (B, 3, 3)
        # Mean squared ADD to copy k, without the terms that do not depend on k (tr(R S R^T) is
        # tr(Sigma) for every rotation): -2 <R_k Sigma, R> - 2 t.(R_k mu + t_k) - 2 (R mu).t_k
        # + 2 t_k.(R_k mu) + |t_k|^2. Three small matmuls instead of (B, N, K, 3, 3) products.
        A = (R_k @ sigma[:, None]).flatten(2)  # (B, K, 9)
        b_k = (R_k @ mu[:, None, :, None]).squeeze(-1)  # (B, K, 3)
        Rmu = (R @ mu[:, None, :, None]).squeeze(-1)  # (B, N, 3)
        cost = -2 * R.flatten(2) @ A.transpose(1, 2)  # (B, N, K)
        cost = cost - 2 * t @ (b_k + t_k).transpose(1, 2) - 2 * Rmu @ t_k.transpose(1, 2)
        cost = cost + (2 * (t_k * b_k).sum(-1) + t_k.square().sum(-1))[:, None]
        best = cost.argmin(dim=-1)  # (B, N)
        b = torch.arange(R.shape[0], device=R.device)[:, None]
        return R_k[b, best], t_k[b, best], best


def canonical_symmetric_target(
    R_gt: torch.Tensor, t_gt: torch.Tensor, symmetries: torch.Tensor, valid: torch.Tensor | None
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """The copy of the ground truth closest to the camera's axes: ``argmax_k tr(R_gt S_R,k)``.

    A fixed rule of the ground truth alone (unlike :func:`nearest_symmetric_target`, which
    depends on the prediction): the regression then has one target per instance, and which copy
    that is can be told from the image (which side faces the camera), so a classifier can
    learn it. ``R_gt (B, 3, 3)``, ``t_gt (B, 3)``, ``symmetries (B, K, 4, 4)``, ``valid (B, K)``
    (padding excluded; None = all) -> ``(R (B, 3, 3), t (B, 3), index (B,))``.
    """
    with torch.no_grad():
        S = symmetries.to(R_gt.dtype)
        score = torch.einsum("bij,bkji->bk", R_gt, S[..., :3, :3])  # trace(R_gt S_k)
        if valid is not None:
            score = score.masked_fill(~valid, -torch.inf)
        k = score.argmax(dim=-1)
        b = torch.arange(R_gt.shape[0], device=R_gt.device)
        Sk = S[b, k]
        return R_gt @ Sk[:, :3, :3], t_gt + (R_gt @ Sk[:, :3, 3:]).squeeze(-1), k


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
    """``L = L_ADD + cdl_weight * L_CD`` (+ the auxiliary terms below, off by default).

    Args:
        w: weight of the confidence regulariser ``-w log c`` (0.015; the training schedule
            lowers it, and ``__call__`` accepts an override).
        cdl_weight: lambda of the Chamfer term (0.3).
        cdl_reference: what the reconstruction is compared with: ``"cad"`` = ``model_points``
            in the object frame (the paper's choice), ``"cad_posed"`` = ``target``,
            ``"depth"`` = the observed ``points``, ``"none"`` = no Chamfer term (reported as 0;
            the decoder output, if any, is ignored).
        symmetry_weight: weight of the cross-entropy that teaches a symmetry head
            (``out["sym_logits"]``) which copy of the ground truth each point's raw rotation
            matches (the copy the ADD term was measured to); used whenever the output has
            ``sym_logits``.
        symmetry_target: which copy the ADD is measured to when symmetries are given:
            ``"nearest"`` (to each point's prediction: the minimum) or ``"canonical"``.
        appearance_weight: weight of the colour-field fit of an appearance copy classifier
            (``out["copy_fit"] (B, K)``: the fit under each copy; the ground truth's copy is
            taken; or ``out["appearance_fit"] (B,)``, the fit under the ground-truth pose, where
            the network gives it), reported as ``appearance``. Only the field's weights receive it, so under
            Adam it sets the balance with the copy's cross-entropy, not a learning rate.
    """

    def __init__(
        self,
        w: float = 0.015,
        cdl_weight: float = 0.3,
        cdl_reference: CdlReference = "cad",
        symmetry_weight: float = 0.02,
        symmetry_target: str = "nearest",
        appearance_weight: float = 1.0,
    ):
        refs = ("cad", "cad_posed", "depth", "none")
        if cdl_reference not in refs:
            raise ValueError(f"cdl_reference must be one of {refs}, got {cdl_reference!r}")
        self.w, self.cdl_weight, self.cdl_reference = w, cdl_weight, cdl_reference
        self.symmetry_weight = float(symmetry_weight)
        if symmetry_target not in ("nearest", "canonical"):
            raise ValueError(
                f"symmetry_target must be nearest or canonical, got {symmetry_target!r}"
            )
        self.symmetry_target = symmetry_target
        self.appearance_weight = float(appearance_weight)

    def __call__(
        self,
        out: Mapping[str, Any],
        batch: Mapping[str, Any],
        symmetric: torch.Tensor | None = None,
        w: float | None = None,
        symmetries: torch.Tensor | None = None,
        symmetry_valid: torch.Tensor | None = None,
    ) -> dict[str, torch.Tensor]:
        """Args:
            out: network output (``quat`` or ``rot``, ``trans``, ``conf``, ``recon``).
            batch: needs ``model_points``, ``target``, ``R``, ``t`` (and ``points`` for
                ``cdl_reference="depth"``).
            symmetric: ``(B,)`` bool, ADD-S for those instances (None = none symmetric).
            w: overrides the constructor's ``w``.
            symmetries: ``(B, K, 4, 4)`` symmetry transforms per instance (identity included):
                each point's ADD is then measured to the symmetric copy of the ground truth
                nearest to its pose (the minimum over the set, as in ADD-S but exact), and
                ``symmetric`` is ignored. The symmetry-aware warm-up passes the shape symmetries.
                With ``symmetry_target="canonical"`` the copy is instead the one of
                :func:`canonical_symmetric_target` (one per instance).
            symmetry_valid: ``(B, K)`` bool, the real (not padding) entries of ``symmetries``.
        Returns:
            scalars ``loss``, ``add`` (L_ADD), ``chamfer`` (L_CD), ``dis`` (mean over the batch of
            the ADD(-S) of the most confident point, metres, detached).
        """
        w = self.w if w is None else w
        if "refine_rot" in out:  # a refining network: its estimator is frozen, the refiner learns
            return self._refine_loss(out, batch, symmetric)
        quat, trans = out["quat"].float(), out["trans"].float()
        conf = out["conf"].float()
        model_points, target = batch["model_points"].float(), batch["target"].float()
        R_gt, t_gt = batch["R"].float(), batch["t"].float()
        # A network with a symmetry head predicts its raw rotation up to a shape symmetry
        # (``rot_raw``/``trans_raw``) and the copy apart; ``rot``/``trans`` are corrected.
        if "rot_raw" in out:
            R, trans = out["rot_raw"].float(), out["trans_raw"].float()
        else:
            R = out["rot"].float() if "rot" in out else quaternion_to_matrix(quat)
        copy_index = None
        if symmetries is not None and self.symmetry_target == "canonical":
            R_gt, t_gt, k = canonical_symmetric_target(R_gt, t_gt, symmetries, symmetry_valid)
            copy_index = k[:, None].expand(-1, R.shape[1])
        elif symmetries is not None:
            R_gt, t_gt, copy_index = nearest_symmetric_target(
                R, trans, R_gt, t_gt, model_points, symmetries
            )
        dis = add_per_pose(R, trans, R_gt, t_gt, model_points)  # (B, N)
        if symmetries is None and symmetric is not None and bool(symmetric.any()):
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
        loss = add_loss + self.cdl_weight * chamfer
        parts = {"add": add_loss, "chamfer": chamfer, "dis": best_dis}
        if "sym_logits" in out:
            if copy_index is None or self.symmetry_target != "canonical":
                raise ValueError(
                    "a network with a symmetry head needs the symmetries argument and "
                    "symmetry_target='canonical' (one copy per instance)"
                )
            parts["symmetry"] = torch.nn.functional.cross_entropy(
                out["sym_logits"].float(), copy_index[:, 0]
            )
            loss = loss + self.symmetry_weight * parts["symmetry"]
            if "appearance_fit" in out:  # the field fitted under the ground-truth pose
                parts["appearance"] = out["appearance_fit"].float().mean()
                loss = loss + self.appearance_weight * parts["appearance"]
            elif "copy_fit" in out:
                fit = out["copy_fit"].float().gather(1, copy_index[:, :1])  # (B, 1)
                parts["appearance"] = fit.mean()
                loss = loss + self.appearance_weight * parts["appearance"]
        return {"loss": loss, **parts}

    @staticmethod
    def _refine_loss(out, batch, symmetric) -> dict[str, torch.Tensor]:
        """DenseFusion's refiner loss: the ADD (ADD-S for ``symmetric`` instances) of every
        iteration's pose (``refine_rot (B, K, 3, 3)``, ``refine_trans (B, K, 3)``), averaged;
        ``dis`` is the last iteration's."""
        Rs, ts = out["refine_rot"].float(), out["refine_trans"].float()
        model_points, target = batch["model_points"].float(), batch["target"].float()
        dis = add_per_pose(Rs, ts, batch["R"].float(), batch["t"].float(), model_points)
        if symmetric is not None and bool(symmetric.any()):
            sym = symmetric.to(device=dis.device, dtype=torch.bool)
            dis_sym = adds_per_pose(Rs[sym], ts[sym], target[sym], model_points[sym])
            dis = dis.index_put((sym.nonzero().squeeze(1),), dis_sym)
        refine = dis.mean()
        zero = refine.new_zeros(())
        return {"loss": refine, "add": refine, "chamfer": zero, "dis": dis[:, -1].mean().detach(),
                "refine": refine}  # fmt: skip
