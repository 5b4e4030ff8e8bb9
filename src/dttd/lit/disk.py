"""The run's output directory on disk: checked before any work, and a full disk reported with
the directory, the file and the checkpoints that are still intact."""

from __future__ import annotations

import contextlib
import os
from collections.abc import Iterator
from pathlib import Path

from dttd.lit.config import ConfigError

__all__ = ["MIN_FREE_MB", "DiskFullError", "OutputDirError", "check_output_dir", "disk_errors"]


class OutputDirError(ConfigError):
    """The run's output directory cannot hold the run: not creatable, not writable, disk full."""


class DiskFullError(OSError):
    """The disk filled up while the run wrote its outputs (the message names the directory)."""


#: A run refuses to start with less free space than this (MB) on its output directory's disk;
#: the environment variable DTTD_MIN_FREE_MB overrides it (0: no check).
MIN_FREE_MB = 100


def check_output_dir(output_dir: Path) -> None:
    """Create ``output_dir`` and make sure it is writable and has room, before any work starts."""
    import shutil
    import tempfile

    try:
        output_dir.mkdir(parents=True, exist_ok=True)
        fd, probe = tempfile.mkstemp(prefix=".write-test-", dir=output_dir)
        try:
            os.write(fd, b"x")
            os.fsync(fd)
        finally:
            os.close(fd)
            os.unlink(probe)
    except OSError as err:
        raise OutputDirError(
            f"the output directory {output_dir} is not writable: {err.strerror or err} "
            f"({err.filename or output_dir}). Choose another with hydra.run.dir=... (or "
            "paths.output_dir=...)."
        ) from None
    minimum = float(os.environ.get("DTTD_MIN_FREE_MB", MIN_FREE_MB))
    free_mb = shutil.disk_usage(output_dir).free / 2**20
    if minimum > 0 and free_mb < minimum:
        raise OutputDirError(
            f"the disk of the output directory {output_dir} is (nearly) full: {free_mb:.0f} MB "
            f"free, a run needs at least {minimum:.0f} MB for its checkpoints and tables. Free "
            "some space or choose another directory (DTTD_MIN_FREE_MB sets the minimum)."
        )


@contextlib.contextmanager
def disk_errors(output_dir: str | os.PathLike) -> Iterator[None]:
    """Turn "no space left on device" (and quota) errors into :class:`DiskFullError` naming the
    output directory, the file being written and the checkpoints that are still intact."""
    import errno
    import shutil

    try:
        yield
    except OSError as err:
        if err.errno not in (errno.ENOSPC, errno.EDQUOT) or isinstance(err, DiskFullError):
            raise
        out = Path(output_dir)
        try:
            free = f"{shutil.disk_usage(out).free / 2**20:.0f} MB free now"
        except OSError:
            free = "free space unknown"
        intact = sorted(str(p) for p in (out / "checkpoints").glob("*.ckpt"))
        kept = f"checkpoints written before, intact: {intact}" if intact else "no checkpoint yet"
        where = f" writing {err.filename}" if err.filename else ""
        raise DiskFullError(
            err.errno,
            f"disk full (no space left on device){where} while the run wrote its outputs under "
            f"{out} ({free}); the run stopped. The {kept}. Free some space and resume with "
            f"ckpt_path={out / 'checkpoints' / 'last.ckpt'}",
        ) from err
