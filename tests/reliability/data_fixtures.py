"""Helpers of the data part of the reliability suite: tiny trees to attack, and a way to run a
hypothesis property as one recorded case.

The trees are those of ``tests/data/format_fixtures.py`` (loaded the way ``tests/data/conftest.py``
loads it, under the same module name, so both suites share one copy): written once per session
as templates and copied per test (copying is much cheaper than rendering).
"""

from __future__ import annotations

import importlib.util
import json
import shutil
import sys
from collections.abc import Callable, Iterable
from pathlib import Path

import scipy.io

from dttd.data import DTTDMobileDataset, YCBVideoDataset
from dttd.data.dttd_mobile import frame_paths

_NAME = "dttd_format_fixtures"
if _NAME not in sys.modules:
    _spec = importlib.util.spec_from_file_location(
        _NAME, Path(__file__).resolve().parents[1] / "data" / "format_fixtures.py"
    )
    _module = importlib.util.module_from_spec(_spec)
    sys.modules[_NAME] = _module
    _spec.loader.exec_module(_module)
format_fixtures = sys.modules[_NAME]

TRAIN = "config/train_data_list.txt"
KEYFRAMES = "image_sets/keyframe.txt"
FRAME0 = "scene1/data/00000"
YCB_FRAME = "data/0048/000001"
SMALL = {
    "num_points": 64,
    "crop_size": 32,
    "num_model_points": 50,
    "min_valid_pixels": 10,
    "index_cache": False,
    "index_workers": 1,
    "progress": False,
}


def dttd(root: Path, split: str | Path = TRAIN, **kw) -> DTTDMobileDataset:
    """A small-option DTTD-Mobile dataset (no index cache unless asked)."""
    return DTTDMobileDataset(root, split, **(SMALL | kw))


def ycb(root: Path, split: str | Path = KEYFRAMES, **kw) -> YCBVideoDataset:
    """A small-option YCB-Video dataset on the keyframes (no index cache unless asked)."""
    return YCBVideoDataset(root, split, **(SMALL | kw))


def copy_tree(template: Path, dest: Path) -> Path:
    shutil.copytree(template, dest, ignore=shutil.ignore_patterns(".dttd_cache"))
    return dest


def dttd_files(root: Path, frame: str = FRAME0) -> dict[str, Path]:
    return frame_paths(root, frame)


def ycb_files(root: Path, frame: str = YCB_FRAME) -> dict[str, Path]:
    base = root / frame
    return {
        "color": Path(f"{base}-color.png"),
        "depth": Path(f"{base}-depth.png"),
        "label": Path(f"{base}-label.png"),
        "meta": Path(f"{base}-meta.mat"),
    }


def edit_json(path: Path, change: Callable[[dict], object]) -> None:
    """Apply ``change`` to the parsed JSON of ``path`` in place (its return value is ignored)
    and write it back (NaN and Infinity become JSON literals, as Python's json writes them)."""
    doc = json.loads(path.read_text())
    change(doc)
    path.write_text(json.dumps(doc))


def edit_mat(path: Path, **changes) -> dict:
    """Rewrite a ``.mat`` file with ``changes`` (a value of None deletes the key)."""
    meta = {k: v for k, v in scipy.io.loadmat(path).items() if not k.startswith("__")}
    for k, v in changes.items():
        if v is None:
            meta.pop(k, None)
        else:
            meta[k] = v
    scipy.io.savemat(path, meta)
    return meta


def named_error(fn: Callable[[], object], exc_types, mentions: Iterable[str | Path]) -> str:
    """Run ``fn``; it must raise ``exc_types`` whose message names every item of ``mentions``
    (a path also counts by its file name). Returns the message; raises AssertionError otherwise
    (inside a hypothesis property, so that hypothesis shrinks to the smallest bad input)."""
    try:
        fn()
    except exc_types as e:
        message = str(e)
        for m in mentions:
            text = str(m)
            if not (text in message or (isinstance(m, Path) and m.name in message)):
                raise AssertionError(f"message does not name {text!r}: {message[:300]}") from e
        return message
    raise AssertionError("accepted silently (no error raised)")


def run_property(
    fault_case,
    case: str,
    prop: Callable[[], None],
    detail: str | Callable[[], str],
    outcome: str = "clear_error",
) -> None:
    """Run a hypothesis-decorated ``prop`` and record ONE case: ``outcome`` with ``detail``
    when the property held for every example, ``failed`` (with the falsifying reason) when not."""
    try:
        prop()
    except Exception as e:  # the falsifying example's failure, after shrinking
        fault_case.record(case, "failed", f"{type(e).__name__}: {str(e)[:300]}")
    else:
        fault_case.record(case, outcome, detail() if callable(detail) else detail)
