"""Loads ``format_fixtures.py`` (tiny DTTD-Mobile / YCB-Video trees) for the data tests.

pytest runs with ``--import-mode=importlib``, so test modules cannot import a sibling module;
the ``fx`` fixture hands it to them instead.
"""

from __future__ import annotations

import importlib.util
import sys
from pathlib import Path

import pytest

_spec = importlib.util.spec_from_file_location(
    "dttd_format_fixtures", Path(__file__).with_name("format_fixtures.py")
)
format_fixtures = importlib.util.module_from_spec(_spec)
sys.modules[_spec.name] = format_fixtures
_spec.loader.exec_module(format_fixtures)


@pytest.fixture
def fx():
    """The fixture-tree writers (module ``format_fixtures``)."""
    return format_fixtures


@pytest.fixture(scope="session")
def dttd_tree(tmp_path_factory) -> Path:
    """A read-mostly DTTD-Mobile tree shared by the tests of a session (clean depth)."""
    return format_fixtures.write_dttd_tree(tmp_path_factory.mktemp("dttd"), n_frames=3)


@pytest.fixture(scope="session")
def ycb_tree(tmp_path_factory) -> Path:
    """A read-mostly YCB-Video tree shared by the tests of a session."""
    return format_fixtures.write_ycb_tree(tmp_path_factory.mktemp("ycb"))
