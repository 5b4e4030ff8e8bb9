"""The weights' moving average (``optim.ema_decay``, :class:`dttd.lit.callbacks.WeightEMA`)."""

from __future__ import annotations

from types import SimpleNamespace

import pytest
import torch
from torch import nn

from dttd.jobs.run import evaluate, train
from dttd.lit.callbacks import WeightEMA, weight_ema

from .test_module import _Interrupt, _same_weights


class _Holder(nn.Module):
    """A stand-in LightningModule: the callback averages ``.net``'s parameters only."""

    def __init__(self) -> None:
        super().__init__()
        self.net = nn.Linear(2, 1)
        self.register_buffer("table", torch.zeros(3))  # not learnt: never averaged


def _step(cb: WeightEMA, module: _Holder, trainer: SimpleNamespace, value: float) -> None:
    with torch.no_grad():
        module.net.weight.fill_(value)
    trainer.global_step += 1
    cb.on_train_batch_end(trainer, module, None, None, 0)


def test_average_follows_the_warmed_up_decay_and_swaps_for_validation():
    module, trainer = _Holder(), SimpleNamespace(global_step=0)
    with torch.no_grad():
        module.net.weight.fill_(0.0)
    cb = WeightEMA(decay=0.9, warmup=10.0)
    cb.on_fit_start(trainer, module)  # type: ignore[arg-type]
    expected = 0.0
    for n, value in enumerate([1.0, 2.0, 4.0]):
        _step(cb, module, trainer, value)
        d = min(0.9, (1 + n) / (10 + n))  # 0.1, 0.1818..., 0.25
        expected = d * expected + (1 - d) * value
    assert cb.updates == 3
    cb.on_train_batch_end(trainer, module, None, None, 0)  # no optimiser step: no update
    assert cb.updates == 3
    cb.on_validation_epoch_start(trainer, module)  # type: ignore[arg-type]
    assert module.net.weight.flatten().tolist() == pytest.approx([expected] * 2)
    cb.on_validation_epoch_end(trainer, module)  # type: ignore[arg-type]
    assert module.net.weight.flatten().tolist() == [4.0, 4.0]  # the raw weights train on
    checkpoint = {"state_dict": {k: v.clone() for k, v in module.state_dict().items()}}
    cb.on_save_checkpoint(trainer, module, checkpoint)  # type: ignore[arg-type]
    assert checkpoint["state_dict"]["net.weight"].flatten().tolist() == pytest.approx(
        [expected] * 2
    )
    assert checkpoint["ema_raw_parameters"]["net.weight"].flatten().tolist() == [4.0, 4.0]
    assert "table" not in checkpoint["ema_raw_parameters"]


@pytest.mark.parametrize("decay", [-0.1, 1.0, 1.5])
def test_decay_out_of_range_is_refused(decay):
    with pytest.raises(ValueError, match=r"optim.ema_decay must be in \(0, 1\)"):
        weight_ema(decay)


def test_zero_decay_means_no_callback():
    assert weight_ema(0.0) is None


def test_run_validates_checkpoints_and_tests_the_average(tiny_cfg, tmp_path):
    run = train(tiny_cfg("trainer.max_epochs=2", "optim.ema_decay=0.9", output_dir=tmp_path / "r"))
    ckpt = torch.load(run["last_ckpt"], weights_only=False)
    raw, state = ckpt["ema_raw_parameters"], ckpt["state_dict"]
    assert set(raw) == {k for k in state if k.startswith("net.")} & set(raw)
    assert any(not torch.equal(raw[k], state[k]) for k in raw)  # the average is not the raw
    assert ckpt["callbacks"]["WeightEMA"]["updates"] == ckpt["global_step"]
    # src/eval.py reads the checkpoint's state_dict: the figures the run tested.
    ev = evaluate(tiny_cfg(f"ckpt_path={run['best_ckpt']}", name="eval", output_dir=tmp_path / "e"))
    for key in ("test/add_auc", "test/adds_auc"):
        assert ev["metrics"][key] == pytest.approx(run["metrics"][key]), key


@pytest.mark.slow
def test_resume_averages_as_an_uninterrupted_run(tiny_cfg, tmp_path):
    threads, mkldnn = torch.get_num_threads(), torch.backends.mkldnn.enabled
    torch.set_num_threads(1)  # bit-for-bit: see test_module's bitwise_deterministic
    torch.backends.mkldnn.enabled = False
    try:
        overrides = ("trainer.max_epochs=2", "test_ckpt=last", "optim.ema_decay=0.9")
        full = train(tiny_cfg(*overrides, output_dir=tmp_path / "full"))
        with pytest.raises(RuntimeError, match="simulated interruption"):
            train(
                tiny_cfg(*overrides, output_dir=tmp_path / "cut"), extra_callbacks=[_Interrupt(1)]
            )
        last = tmp_path / "cut" / "checkpoints" / "last.ckpt"
        resumed = train(tiny_cfg(*overrides, f"ckpt_path={last}", output_dir=tmp_path / "x"))
    finally:
        torch.set_num_threads(threads)
        torch.backends.mkldnn.enabled = mkldnn
    final = torch.load(resumed["last_ckpt"], weights_only=False)
    reference = torch.load(full["last_ckpt"], weights_only=False)
    assert _same_weights(final["state_dict"], reference["state_dict"])
    assert _same_weights(final["ema_raw_parameters"], reference["ema_raw_parameters"])
    assert final["callbacks"]["WeightEMA"] == reference["callbacks"]["WeightEMA"]
