"""Fixtures of the fault and bad-input suite (the harness is in harness.py)."""

from __future__ import annotations

import pytest

from .harness import FaultCase


@pytest.fixture
def fault_case(request) -> FaultCase:
    """A :class:`FaultCase` for this test; its area is the test module's name."""
    area = request.module.__name__.rsplit(".", 1)[-1].removeprefix("test_")
    return FaultCase(request.node.nodeid, area)
