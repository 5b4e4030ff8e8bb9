"""SIGKILL during training and during a checkpoint write, then resume: nothing lost or corrupt.

The killed runs are real ``src/train.py`` processes of the tiny preset (one thread, seeded), the
kill comes from ``train_chaos.KillAt``; every resume goes into the same run directory from its
``last.ckpt``, as a user would after a crash, and the final figures must equal an uninterrupted
in-process run's bit for bit (one thread and torch's native kernels make seeded CPU runs exact).
"""

from __future__ import annotations

import random

import pytest
import torch

from dttd.jobs.run import train

from .train_support import (
    compose_train,
    one_thread,  # noqa: F401  (fixture)
    read_test_metrics,
    run_train_cli,
    same_weights,
    stray_temporaries,
    tiny_data,
    weights,
)

EPOCHS = 3  # 3 training batches per epoch of the tiny preset's own frames: steps 0..8
# The low-noise set (data.extra_sets) not trained on, so the epochs stay that short.
COMMON = (f"trainer.max_epochs={EPOCHS}", "test_ckpt=last", "optim.decay_margin=10.0",
          "data.extra_sets.low_noise.train=false")  # fmt: skip
CHAOS = "+callbacks.chaos._target_=train_chaos.KillAt"
FIGURES = ("add_auc", "adds_auc", "add_or_adds_auc", "add_lt_2cm", "adds_lt_2cm", "count")


@pytest.fixture
def reference(tmp_path_factory, one_thread):  # noqa: F811
    """An uninterrupted run (in-process): its test figures and last weights."""
    data = tiny_data(tmp_path_factory)
    out = tmp_path_factory.mktemp("reference")
    summary = train(compose_train(COMMON, out, data))
    return data, read_test_metrics(out), weights(summary["last_ckpt"])


def _killed(proc) -> bool:
    return proc.returncode == -9


def _assert_same_as_reference(fault_case, case, run_dir, reference, proc):
    _, ref_metrics, ref_weights = reference
    assert proc.returncode == 0, proc.stderr[-3000:]
    got = read_test_metrics(run_dir)
    last = run_dir / "checkpoints" / "last.ckpt"
    diff = {k: (got[k], ref_metrics[k]) for k in FIGURES if got[k] != ref_metrics[k]}
    same = same_weights(weights(last), ref_weights)
    fault_case.recovered(
        case,
        not diff and same and not stray_temporaries(run_dir),
        f"resumed run's test figures {'equal' if not diff else f'differ {diff}'}, weights "
        f"{'bit-equal' if same else 'differ'}, temp files left: {stray_temporaries(run_dir)}",
    )


@pytest.mark.slow
def test_sigkill_mid_epoch_and_mid_checkpoint_write_then_resume(fault_case, tmp_path, reference):
    data = reference[0]
    run_dir = tmp_path / "run"
    last = run_dir / "checkpoints" / "last.ckpt"
    # 1. Killed during epoch 1 (before optimiser step 4): epoch 0's last.ckpt is on disk.
    proc = run_train_cli(run_dir, data, *COMMON, CHAOS, "+callbacks.chaos.step=4")
    assert _killed(proc), (proc.returncode, proc.stderr[-3000:])
    assert torch.load(last, weights_only=True)["epoch"] == 0
    # 2. Resumed, then killed half-way through writing epoch 1's last.ckpt.
    proc = run_train_cli(
        run_dir, data, *COMMON, f"ckpt_path={last}", CHAOS, "+callbacks.chaos.save_epoch=1"
    )
    assert _killed(proc), (proc.returncode, proc.stderr[-3000:])
    left = stray_temporaries(run_dir)
    epoch = torch.load(last, weights_only=True)["epoch"]
    fault_case.recovered(
        "SIGKILL while writing last.ckpt: previous checkpoint intact",
        epoch == 0 and len(left) == 1,
        f"last.ckpt still loads (epoch {epoch}); the half-written {left[0].name if left else '?'} "
        "is a separate temp file",
    )
    # 3. Resumed again: the stale temp file is cleaned up, the run finishes as if never killed.
    proc = run_train_cli(run_dir, data, *COMMON, f"ckpt_path={last}")
    _assert_same_as_reference(
        fault_case, "SIGKILL mid-epoch and mid-write, resumed twice", run_dir, reference, proc
    )
    # The plain progress lines (stdout is a pipe here, not a terminal) are in the log.
    assert f"epoch {EPOCHS}/{EPOCHS} done" in proc.stdout, proc.stdout[-2000:]
    assert "val ADD AUC" in proc.stdout and "train loss" in proc.stdout


@pytest.mark.slow
def test_random_sigkills_then_resume_matches_uninterrupted(fault_case, tmp_path, reference):
    """Five kills at random steps or checkpoint writes (seeded); resume after each."""
    data = reference[0]
    rng = random.Random(7)
    run_dir = tmp_path / "run"
    last = run_dir / "checkpoints" / "last.ckpt"
    kills = []
    step = 0  # the first optimiser step the next run will take
    for _ in range(5):
        resume = (f"ckpt_path={last}",) if last.is_file() else ()
        if rng.random() < 0.4:
            epoch = rng.randrange(step // 3, EPOCHS)
            chaos = (CHAOS, f"+callbacks.chaos.save_epoch={epoch}")
            kills.append(f"write@{epoch}")
        else:
            at = rng.randrange(step, 3 * EPOCHS)
            chaos = (CHAOS, f"+callbacks.chaos.step={at}")
            kills.append(f"step {at}")
        proc = run_train_cli(run_dir, data, *COMMON, *resume, *chaos)
        assert _killed(proc), (kills, proc.returncode, proc.stderr[-3000:])
        if last.is_file():  # every kill leaves a loadable last.ckpt (or none before the first)
            step = torch.load(last, weights_only=True)["global_step"]
    proc = run_train_cli(
        run_dir, data, *COMMON, *((f"ckpt_path={last}",) if last.is_file() else ())
    )
    _assert_same_as_reference(
        fault_case, f"5 random SIGKILLs ({', '.join(kills)}), resumed", run_dir, reference, proc
    )
