"""Harness of the fault and bad-input suite: every attack is a *case* with a recorded outcome.

Each test states what it attacked and what happened through the ``fault_case`` fixture::

    def test_truncated_depth(fault_case, tmp_path):
        with fault_case.expect_error("data/depth truncated PNG", ValueError, mentions=[path]):
            load_depth(path)

Outcomes (one per case):

- ``clear_error``: the platform refused with an exception of the expected type whose message names
  what is wrong (the file, key or value), before doing wrong work;
- ``skipped_counted``: the bad item was skipped where the config allows it, and the skip was counted
  and reported;
- ``recovered``: the fault was survived with nothing lost (a resumed run, a retried sweep job);
- ``failed``: none of the above (a wrong number, a silent acceptance, an unhelpful message). The
  test also fails.

At the end of the session pytest prints one summary line (cases tried, caught with a clear error,
skipped and counted, recovered, failed), and ``--reliability-report PATH`` writes every case with
its result as a Markdown table (that is how docs/RELIABILITY.md's table is produced).
"""

from __future__ import annotations

import contextlib
import re
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import pytest

OUTCOMES = ("clear_error", "skipped_counted", "recovered", "failed")
_LABELS = {
    "clear_error": "caught with a clear error",
    "skipped_counted": "skipped and counted",
    "recovered": "recovered, nothing lost",
    "failed": "FAILED",
}


@dataclass
class CaseResult:
    area: str
    case: str
    outcome: str
    detail: str
    test: str


_RESULTS: list[CaseResult] = []


class FaultCase:
    """Records the outcome of each attack made by one test (see the module docstring)."""

    def __init__(self, test_id: str, area: str):
        self.test_id = test_id
        self.area = area

    def record(self, case: str, outcome: str, detail: str = "") -> None:
        if outcome not in OUTCOMES:
            raise ValueError(f"unknown outcome {outcome!r}; use one of {OUTCOMES}")
        _RESULTS.append(CaseResult(self.area, case, outcome, detail, self.test_id))
        if outcome == "failed":
            pytest.fail(f"reliability case {case!r} failed: {detail}")

    @contextlib.contextmanager
    def expect_error(
        self,
        case: str,
        exc_types: type[BaseException] | tuple[type[BaseException], ...] = Exception,
        mentions: Iterable[str | Path] = (),
        match: str | None = None,
    ) -> Iterator[None]:
        """The block must raise ``exc_types`` with a message naming every item of ``mentions``.

        ``mentions`` are plain substrings (paths are compared by their string form; a path also
        counts when only its file name appears). ``match`` is an optional regular expression.
        """
        try:
            yield
        except exc_types as exc:
            message = _full_message(exc)
            missing = [str(m) for m in mentions if not _mentioned(m, message)]
            if missing:
                self.record(case, "failed", f"message does not name {missing}: {message[:400]}")
            elif match is not None and not re.search(match, message, flags=re.IGNORECASE):
                self.record(case, "failed", f"message does not match {match!r}: {message[:400]}")
            else:
                self.record(case, "clear_error", _first_line(message))
        except BaseException as exc:
            self.record(case, "failed", f"unexpected {type(exc).__name__}: {_first_line(str(exc))}")
        else:
            self.record(case, "failed", "accepted silently (no error raised)")

    def skipped(self, case: str, counted: int, expected: int, detail: str = "") -> None:
        """The bad items were skipped; ``counted`` is what the platform reported."""
        if counted != expected:
            self.record(case, "failed", f"skip count {counted}, expected {expected}. {detail}")
        else:
            self.record(case, "skipped_counted", detail or f"{counted} skipped and reported")

    def recovered(self, case: str, ok: bool, detail: str) -> None:
        self.record(case, "recovered" if ok else "failed", detail)


def _full_message(exc: BaseException) -> str:
    """The message with its causes (a wrapper's message alone may not name the file)."""
    parts, seen = [], set()
    while exc is not None and id(exc) not in seen:
        seen.add(id(exc))
        parts.append(f"{type(exc).__name__}: {exc}")
        exc = exc.__cause__ or exc.__context__
    return "\n".join(parts)


def _mentioned(item: str | Path, message: str) -> bool:
    text = str(item)
    return text in message or (isinstance(item, Path) and item.name in message)


def _first_line(text: str) -> str:
    line = text.strip().splitlines()[0] if text.strip() else ""
    return line[:200]


def terminal_summary(terminalreporter, config) -> None:
    """Print the summary line and write the report (called from tests/conftest.py)."""
    if not _RESULTS:
        return
    counts = {o: sum(r.outcome == o for r in _RESULTS) for o in OUTCOMES}
    terminalreporter.write_sep(
        "=",
        f"reliability: {len(_RESULTS)} cases tried, {counts['clear_error']} caught with a clear "
        f"error, {counts['skipped_counted']} skipped and counted, {counts['recovered']} "
        f"recovered, {counts['failed']} failed",
    )
    report = config.getoption("--reliability-report")
    if report:
        Path(report).write_text(markdown_report(_RESULTS), encoding="utf-8")
        terminalreporter.write_line(f"reliability report: {report}")


def _short_paths(text: str) -> str:
    """Pytest's per-test temp dirs as ``<tmp>/`` (the report is read by people, not diffed)."""
    return re.sub(r"/tmp/pytest-of-[^/]+/pytest-\d+/[^/ ]+/", "<tmp>/", text)


def markdown_report(results: list[CaseResult]) -> str:
    lines = ["| area | case | result | detail |", "|---|---|---|---|"]
    for r in sorted(results, key=lambda r: (r.area, r.case)):
        detail = _short_paths(r.detail).replace("|", "\\|").replace("\n", " ")
        lines.append(f"| {r.area} | {r.case} | {_LABELS[r.outcome]} | {detail} |")
    return "\n".join(lines) + "\n"
