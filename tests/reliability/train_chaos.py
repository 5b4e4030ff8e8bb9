"""Kill the training process with SIGKILL at a chosen point (the reliability suite's chaos).

Used by ``src/train.py`` runs of the suite with ``tests/reliability`` on ``PYTHONPATH``::

    +callbacks.chaos._target_=train_chaos.KillAt +callbacks.chaos.step=4
    +callbacks.chaos._target_=train_chaos.KillAt +callbacks.chaos.save_epoch=1

``step``: die before optimiser step ``step`` (``trainer.global_step``; absolute, so it also
applies to a resumed run). ``save_epoch``: die in the middle of writing ``save_name`` at the end of
that epoch (half of the serialised checkpoint is on disk, fsynced, when the process dies).
"""

from __future__ import annotations

import io
import os
import signal
import sys
from pathlib import Path

import lightning.pytorch as pl
import torch


def _die() -> None:
    sys.stdout.flush()
    sys.stderr.flush()
    os.kill(os.getpid(), signal.SIGKILL)


class KillAt(pl.Callback):
    def __init__(self, step: int = -1, save_epoch: int = -1, save_name: str = "last.ckpt") -> None:
        self.step = step
        self.save_epoch = save_epoch
        self.save_name = save_name

    def on_train_batch_start(self, trainer, pl_module, batch, batch_idx) -> None:
        if trainer.global_step == self.step:
            _die()

    def setup(self, trainer, pl_module, stage) -> None:
        if self.save_epoch < 0:
            return
        from dttd.lit.callbacks import AtomicCheckpointIO

        original = AtomicCheckpointIO.save_checkpoint
        chaos = self

        def save(io_self, checkpoint, path, storage_options=None):
            if Path(path).name == chaos.save_name and checkpoint.get("epoch") == chaos.save_epoch:
                real_save = torch.save

                def half_save(obj, f, *args, **kwargs):
                    buffer = io.BytesIO()
                    real_save(obj, buffer)
                    data = buffer.getvalue()
                    with open(f, "wb") as out:  # the atomic writer's temporary file
                        out.write(data[: len(data) // 2])
                        out.flush()
                        os.fsync(out.fileno())
                    _die()

                torch.save = half_save
            return original(io_self, checkpoint, path, storage_options)

        AtomicCheckpointIO.save_checkpoint = save
