"""Atomic file writes: a reader sees the old file or the new one, never half of one.

Every file the platform writes whole (tables, metrics, checkpoints, frames, caches) goes to a
temporary sibling first (:func:`temporary_path`: hidden, same directory, same suffix so that
writers that pick the format from the name still work) and is renamed over the target with
``os.replace``. An interrupted write leaves the previous file intact and at most a temporary,
which :func:`remove_temporaries` deletes.
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

__all__ = [
    "atomic_path",
    "atomic_write_bytes",
    "atomic_write_text",
    "remove_temporaries",
    "temporary_path",
]


def temporary_path(path: str | os.PathLike) -> Path:
    """``<dir>/.<name>.<pid>.tmp<suffix>``: unique per process, hidden, same suffix."""
    path = Path(path)
    return path.with_name(f".{path.name}.{os.getpid()}.tmp{path.suffix}")


def remove_temporaries(path: str | os.PathLike) -> list[Path]:
    """Delete the temporaries that interrupted writes of ``path`` left behind; return them."""
    path = Path(path)
    stale = sorted(path.parent.glob(f".{path.name}.*.tmp{path.suffix}"))
    for tmp in stale:
        tmp.unlink(missing_ok=True)
    return stale


def _fsync_dir(directory: Path) -> None:
    try:
        fd = os.open(directory, os.O_RDONLY)
    except OSError:  # some filesystems do not open directories
        return
    try:
        os.fsync(fd)
    except OSError:
        pass
    finally:
        os.close(fd)


@contextmanager
def atomic_path(path: str | os.PathLike, *, fsync: bool = False) -> Iterator[Path]:
    """Yield the temporary to write; on a clean exit it replaces ``path``, on an error it is
    deleted and ``path`` is untouched. ``fsync``: flush the file and the directory to disk (for
    files a crash must not lose: checkpoints). Creates the parent directory."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = temporary_path(path)
    try:
        yield tmp
        if fsync:
            with open(tmp, "rb+") as f:
                os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    if fsync:
        _fsync_dir(path.parent)


def atomic_write_text(path: str | os.PathLike, text: str, *, encoding: str = "utf-8") -> Path:
    """Write ``text`` to ``path`` atomically (newlines as given); return ``path``."""
    with atomic_path(path) as tmp, open(tmp, "w", encoding=encoding, newline="") as f:
        f.write(text)
    return Path(path)


def atomic_write_bytes(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically; return ``path``."""
    with atomic_path(path) as tmp:
        tmp.write_bytes(data)
    return Path(path)
