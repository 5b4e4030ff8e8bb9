"""Pre-fitting the appearance copy classifier's colour field (``optim.copy_prefit_steps``)."""

from __future__ import annotations

import pytest
import torch

from dttd.jobs.run import train
from dttd.lit.prefit import copy_field_prefit, prefit_copy_field
from dttd.models import DTTDNet
from dttd.models.heads import AppearanceCopyClassifier

RECIPE = ("model.rotation_repr=6d", "model.symmetry_copies=72", "loss.symmetry_target=canonical",
          "model.copy_classifier=appearance", "model.copy_fit_pose=gt")  # fmt: skip


def _batches(n: int, B: int = 4, N: int = 16, S: int = 16):
    """Batches whose pixel colour is a fixed function of the object coordinates, so a field
    can fit it: red = x / 5 cm under the ground truth."""
    g = torch.Generator().manual_seed(0)
    out = []
    for _ in range(n):
        local = (torch.rand(B, N, 3, generator=g) - 0.5) * 0.1
        t = torch.tensor([0.0, 0.0, 0.5]).expand(B, 3)
        R = torch.eye(3).expand(B, 3, 3)
        rgb = torch.zeros(B, 3, S, S)
        choose = torch.randperm(S * S, generator=g)[:N].expand(B, N).clone()
        flat = rgb.flatten(2)
        flat[:, 0].scatter_(1, choose, local[..., 0] / 0.05)
        out.append({"rgb": flat.view(B, 3, S, S), "choose": choose, "points": local + t[:, None],
                    "R": R, "t": t, "obj_id": torch.zeros(B, dtype=torch.long)})  # fmt: skip
    return out


def test_prefit_lowers_the_fit_and_leaves_the_vote_scale_alone():
    head = AppearanceCopyClassifier(num_classes=2, width=16, frequencies=2, points=16)
    scale = head.log_scale.detach().clone()
    batches = _batches(5)
    before = float(head.fit_at(**{k: batches[0][k] for k in ("points", "R", "t", "obj_id")},
                               colours=_colours(batches[0])).mean())  # fmt: skip
    first, last = prefit_copy_field(head, batches, steps=150, lr=1e-2)
    assert first <= before * 1.01  # the first tenth of the steps already learns
    assert last < 0.3 * before
    assert torch.equal(head.log_scale, scale)
    with pytest.raises(ValueError, match="copy_prefit_steps"):
        prefit_copy_field(head, batches, steps=0, lr=1e-2)


def _colours(batch):
    rgb, choose = batch["rgb"], batch["choose"]
    return torch.gather(rgb.flatten(2), 2, choose[:, None].expand(-1, 3, -1)).transpose(1, 2)


def test_only_a_ground_truth_fitted_field_is_prefitted():
    kw = dict(num_points=16, symmetry_copies=8, rotation_repr="6d", copy_classifier="appearance")
    assert copy_field_prefit(DTTDNet(2, copy_fit_pose="gt", **kw)) is not None
    assert copy_field_prefit(DTTDNet(2, copy_fit_pose="raw", **kw)) is None
    assert copy_field_prefit(DTTDNet(2, num_points=16)) is None


def test_a_run_prefits_once_and_a_resume_does_not(tiny_cfg, tmp_path, caplog):
    with caplog.at_level("INFO", logger="dttd.progress"):
        run = train(tiny_cfg(*RECIPE, "optim.copy_prefit_steps=5", "trainer.max_epochs=1",
                             output_dir=tmp_path / "run"))  # fmt: skip
    assert sum("[copy field] pre-fitted for 5 batches" in r.message for r in caplog.records) == 1
    caplog.clear()
    with caplog.at_level("INFO", logger="dttd.progress"):
        train(tiny_cfg(*RECIPE, "optim.copy_prefit_steps=5", "trainer.max_epochs=2",
                       f"ckpt_path={run['last_ckpt']}", output_dir=tmp_path / "again"))  # fmt: skip
    assert not any("[copy field]" in r.message for r in caplog.records)
