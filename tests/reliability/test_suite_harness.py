"""The reliability harness itself: a case that is accepted silently or names nothing must fail."""

from __future__ import annotations

from pathlib import Path

import pytest

from .harness import _RESULTS, CaseResult, FaultCase, markdown_report


def _fresh() -> FaultCase:
    return FaultCase("harness", "harness")


def test_error_naming_the_file_is_clear():
    case = _fresh()
    with case.expect_error("names file", ValueError, mentions=[Path("/x/y/depth.png")]):
        raise ValueError("depth.png: truncated")
    assert _RESULTS[-1].outcome == "clear_error"
    _RESULTS.pop()


@pytest.mark.parametrize(
    "raiser",
    [lambda: None, lambda: (_ for _ in ()).throw(ValueError("bad")), lambda: 1 / 0],
    ids=["silent", "unnamed", "wrong-type"],
)
def test_silent_or_vague_or_wrong_type_fails(raiser):
    case = _fresh()
    with pytest.raises(pytest.fail.Exception):
        with case.expect_error("x", ValueError, mentions=["depth.png"]):
            raiser()
    assert _RESULTS[-1].outcome == "failed"
    _RESULTS.pop()


def test_skip_count_must_match():
    case = _fresh()
    with pytest.raises(pytest.fail.Exception):
        case.skipped("x", counted=1, expected=2)
    _RESULTS.pop()
    case.skipped("y", counted=2, expected=2)
    assert _RESULTS.pop().outcome == "skipped_counted"


def test_markdown_report_escapes_pipes():
    text = markdown_report([CaseResult("a", "c", "clear_error", "x | y", "t")])
    assert "x \\| y" in text and "caught with a clear error" in text
