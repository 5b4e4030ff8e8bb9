"""Atomic writes: the target is the old file or the new one, and no temporary is left."""

from __future__ import annotations

import os

import pytest

from dttd.utils.io import (
    atomic_path,
    atomic_write_bytes,
    atomic_write_text,
    remove_temporaries,
    temporary_path,
)


def test_write_replaces_and_leaves_nothing(tmp_path):
    target = tmp_path / "sub" / "table.md"
    atomic_write_text(target, "old\r\n")
    assert target.read_bytes() == b"old\r\n"  # newlines as given
    atomic_write_bytes(target, b"new")
    assert target.read_bytes() == b"new"
    assert sorted(p.name for p in target.parent.iterdir()) == ["table.md"]


def test_failed_write_keeps_the_old_file(tmp_path):
    target = tmp_path / "metrics.json"
    atomic_write_text(target, "{}")
    with pytest.raises(RuntimeError, match="interrupted"), atomic_path(target) as tmp:
        tmp.write_text("{half")
        raise RuntimeError("interrupted")
    assert target.read_text() == "{}"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["metrics.json"]


def test_temporaries_keep_the_suffix_and_are_found(tmp_path):
    target = tmp_path / "learning_curve.png"
    tmp = temporary_path(target)
    assert tmp.parent == tmp_path and tmp.suffix == ".png" and tmp.name.startswith(".")
    assert str(os.getpid()) in tmp.name
    tmp.write_bytes(b"killed mid-write")
    (tmp_path / ".other.png.1.tmp.png").write_bytes(b"not ours")
    assert remove_temporaries(target) == [tmp]
    assert not tmp.exists() and (tmp_path / ".other.png.1.tmp.png").exists()


def test_fsync_write(tmp_path):
    target = tmp_path / "last.ckpt"
    with atomic_path(target, fsync=True) as tmp:
        tmp.write_bytes(b"weights")
    assert target.read_bytes() == b"weights"
