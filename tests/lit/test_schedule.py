"""The warm-up + cosine schedule, the DenseFusion decay and atomic checkpoint writes."""

from __future__ import annotations

import io
import itertools
import math
from pathlib import Path
from types import SimpleNamespace

import pytest
import torch

from dttd.lit.baseline import centroid_baseline
from dttd.lit.callbacks import AtomicCheckpointIO, DenseFusionDecay
from dttd.lit.schedule import WarmupCosineLR, scaled_param_groups, warmup_cosine


def _optimizer(lr=1.0):
    return torch.optim.AdamW([torch.nn.Parameter(torch.zeros(2))], lr=lr)


def _run(scheduler, steps):
    lrs = []
    for _ in range(steps):
        lrs.append(scheduler.optimizer.param_groups[0]["lr"])
        scheduler.optimizer.step()
        scheduler.step()
    return lrs


def test_warmup_from_zero_then_cosine_to_min():
    sched = WarmupCosineLR(_optimizer(), max_lr=1e-3, min_lr=1e-5, warmup_steps=10, total_steps=50)
    lrs = _run(sched, 51)
    assert lrs[0] == 0.0
    assert lrs[5] == pytest.approx(5e-4)
    assert lrs[10] == pytest.approx(1e-3)
    assert lrs[30] == pytest.approx(1e-5 + 0.5 * (1e-3 - 1e-5) * (1 + math.cos(math.pi * 0.5)))
    assert lrs[50] == pytest.approx(1e-5)
    assert all(a <= b + 1e-12 for a, b in itertools.pairwise(lrs[:11]))  # rising in the warm-up
    assert all(a >= b - 1e-12 for a, b in itertools.pairwise(lrs[10:51]))  # falling afterwards


def test_decay_scales_lr_and_min_lr_and_survives_state_dict():
    sched = WarmupCosineLR(_optimizer(), max_lr=1.0, min_lr=0.1, warmup_steps=2, total_steps=20)
    _run(sched, 5)
    before = sched.optimizer.param_groups[0]["lr"]
    sched.decay(0.3)
    assert sched.optimizer.param_groups[0]["lr"] == pytest.approx(0.3 * before)
    tail = _run(sched, 30)
    assert tail[-1] == pytest.approx(0.3 * 0.1)  # min lr decayed too

    fresh = WarmupCosineLR(_optimizer(), max_lr=1.0, min_lr=0.1, warmup_steps=2, total_steps=20)
    fresh.load_state_dict(sched.state_dict())
    assert fresh.scale == pytest.approx(0.3) and fresh.last_epoch == sched.last_epoch
    assert fresh.current() == pytest.approx(sched.current())


def test_a_time_budget_ends_the_cosine_when_it_runs_out_first():
    clock = {"used": 0.0}
    sched = WarmupCosineLR(_optimizer(), max_lr=1.0, min_lr=0.1, warmup_steps=2, total_steps=102,
                           progress=lambda: clock["used"])  # fmt: skip
    _run(sched, 2)
    assert sched.current() == pytest.approx(1.0)  # warm-up done, neither budget used
    _run(sched, 10)  # 10 % of the steps
    clock["used"] = 0.5  # but half the time
    assert sched.current() == pytest.approx(0.1 + 0.45 * (1 + math.cos(math.pi * 0.5)))
    clock["used"] = 0.05  # the steps lead: they set the curve
    assert sched.current() == pytest.approx(0.1 + 0.45 * (1 + math.cos(math.pi * 0.1)))
    clock["used"] = 1.3  # past the limit (the last steps of a run): the minimum, no further
    assert sched.current() == pytest.approx(0.1)
    # The clock is not state: a checkpoint holds no callable, and a resumed run keeps its own.
    state = sched.state_dict()
    assert "progress" not in state
    torch.save(state, buf := io.BytesIO())
    buf.seek(0)
    resumed = WarmupCosineLR(_optimizer(), max_lr=1.0, min_lr=0.1, warmup_steps=2,
                             total_steps=102, progress=lambda: 0.5)  # fmt: skip
    resumed.load_state_dict(torch.load(buf, weights_only=True))
    assert resumed.last_epoch == sched.last_epoch
    assert resumed.current() == pytest.approx(0.1 + 0.45 * (1 + math.cos(math.pi * 0.5)))


def _two_part_net():
    net = torch.nn.Module()
    net.body = torch.nn.Linear(2, 2)
    net.field = torch.nn.Sequential(torch.nn.Linear(2, 2), torch.nn.Linear(2, 1))
    return net


def test_scaled_groups_follow_the_curve_times_their_factor():
    """``optim.lr_scale``: the named submodule's parameters in a group of their own that runs
    the same warm-up, cosine and decay at the factor times the rest's rate."""
    net = _two_part_net()
    groups, unmatched = scaled_param_groups(net, {"field": 10.0})
    assert [g["lr_scale"] for g in groups] == [1.0, 10.0] and unmatched == []
    assert {id(p) for p in groups[0]["params"]} == {id(p) for p in net.body.parameters()}
    assert {id(p) for p in groups[1]["params"]} == {id(p) for p in net.field.parameters()}
    opt = torch.optim.AdamW(groups, lr=1.0)
    sched = WarmupCosineLR(opt, max_lr=1e-3, min_lr=1e-5, warmup_steps=4, total_steps=20)
    for _ in range(12):
        body, field = (g["lr"] for g in opt.param_groups)
        assert field == pytest.approx(10.0 * body) and body == pytest.approx(sched.current())
        opt.step()
        sched.step()
    assert opt.param_groups[0]["lr"] > 0
    sched.decay(0.3)
    body, field = (g["lr"] for g in opt.param_groups)
    assert field == pytest.approx(10.0 * body) and body == pytest.approx(sched.current())
    # Without a scale every parameter is in the one group, as before.
    (only,), _ = scaled_param_groups(net, {})
    assert len(only["params"]) == len(list(net.parameters())) and only["lr_scale"] == 1.0


def test_parts_are_named_by_path_or_class_and_a_missing_one_is_reported():
    net = _two_part_net()
    # By class: both Linear layers of the field and the body's one; the outer name wins.
    groups, _ = scaled_param_groups(net, {"field": 3.0, "Linear": 2.0})
    assert [(g["lr_scale"], len(g["params"])) for g in groups] == [(1.0, 0), (3.0, 4), (2.0, 2)]
    # A dotted path selects a part of a part; "fiel" is no part (not a prefix match).
    groups, unmatched = scaled_param_groups(net, {"field.1": 2.0, "fiel": 5.0})
    assert len(groups[1]["params"]) == 2 and unmatched == ["fiel"]
    assert len(groups) == 2  # no empty group for the missing part
    with pytest.raises(ValueError, match="must be > 0"):
        scaled_param_groups(net, {"field": 0.0})


def test_schedule_rejects_bad_bounds():
    with pytest.raises(ValueError, match="min_lr"):
        WarmupCosineLR(_optimizer(), max_lr=1e-5, min_lr=1e-3, warmup_steps=0, total_steps=5)
    assert warmup_cosine(0, max_lr=1.0, min_lr=0.0, warmup_steps=0, total_steps=4) == 1.0


def _trainer(value, sched, epoch=0):
    return SimpleNamespace(
        sanity_checking=False,
        callback_metrics={"val/add_mean": torch.tensor(value)},
        lr_scheduler_configs=[SimpleNamespace(scheduler=sched)],
        current_epoch=epoch,
        is_global_zero=True,
    )


def test_densefusion_decay_multiplies_lr_min_lr_and_w_and_shrinks_margin():
    sched = WarmupCosineLR(_optimizer(), max_lr=1.0, min_lr=0.1, warmup_steps=0, total_steps=10)
    module = SimpleNamespace(loss_fn=SimpleNamespace(w=0.015))
    decay = DenseFusionDecay(margin=0.033, factor=0.3, margin_factor=0.8)

    decay.on_validation_end(_trainer(0.05, sched), module)  # above the margin: nothing
    assert sched.scale == 1.0 and module.loss_fn.w == 0.015 and decay.margin == 0.033

    decay.on_validation_end(_trainer(0.03, sched, epoch=3), module)
    assert sched.scale == pytest.approx(0.3)
    assert module.loss_fn.w == pytest.approx(0.015 * 0.3)
    assert decay.margin == pytest.approx(0.033 * 0.8)
    decay.on_validation_end(_trainer(0.03, sched, epoch=4), module)  # 0.03 > 0.0264: no decay
    assert sched.scale == pytest.approx(0.3) and decay.decay_epochs == [3]

    restored = DenseFusionDecay(margin=0.033)
    restored.load_state_dict(decay.state_dict())
    assert restored.margin == pytest.approx(decay.margin) and restored.decay_epochs == [3]


def test_decay_ignores_sanity_check():
    sched = WarmupCosineLR(_optimizer(), max_lr=1.0, min_lr=0.1, warmup_steps=0, total_steps=10)
    trainer = _trainer(0.001, sched)
    trainer.sanity_checking = True
    DenseFusionDecay().on_validation_end(trainer, SimpleNamespace(loss_fn=SimpleNamespace(w=1.0)))
    assert sched.scale == 1.0


def test_atomic_checkpoint_write_leaves_no_partial_file(tmp_path, monkeypatch):
    io = AtomicCheckpointIO()
    target = tmp_path / "ck" / "last.ckpt"
    io.save_checkpoint({"a": torch.ones(2)}, target)
    assert torch.equal(io.load_checkpoint(target)["a"], torch.ones(2))

    def broken_save(obj, f):
        Path(f).write_bytes(b"partial")
        raise OSError("disk full")

    monkeypatch.setattr(torch, "save", broken_save)
    with pytest.raises(OSError, match="disk full"):
        io.save_checkpoint({"a": torch.zeros(2)}, target)
    monkeypatch.undo()
    assert torch.equal(io.load_checkpoint(target)["a"], torch.ones(2))  # old file intact
    assert sorted(p.name for p in target.parent.iterdir()) == ["last.ckpt"]


def test_centroid_baseline():
    points = torch.tensor([[[0.0, 0.0, 1.0], [0.2, 0.0, 1.0]], [[1.0, 1.0, 1.0], [1.0, 1.0, 3.0]]])
    R, t = centroid_baseline(points)
    assert torch.equal(R, torch.eye(3).expand(2, 3, 3))
    assert torch.allclose(t, torch.tensor([[0.1, 0.0, 1.0], [1.0, 1.0, 2.0]]))
    with pytest.raises(ValueError, match=r"\(B, N, 3\)"):
        centroid_baseline(torch.zeros(4, 3))
