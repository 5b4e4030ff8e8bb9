"""Committed snapshots of the sweep reports: ``docs/results/<scale>/``.

``python -m dttd.reports snapshot [SWEEP ...] --scale cpu`` builds the reports from the finished
jobs (as ``tables`` does) and copies the Markdown, CSV and PNG files into the snapshot folder,
each Markdown and CSV file with a header naming the commit, the command and the machine, so a
reader of the repository sees measured tables without running anything and can tell where they
come from. ``tests/reports/test_snapshot.py`` checks that the committed files still parse and
have the current table layout.
"""

from __future__ import annotations

import os
import platform
import shlex
import shutil
import subprocess
import tempfile
import time
from collections.abc import Callable, Sequence
from pathlib import Path

from dttd.reports.sweep import REPO

__all__ = [
    "SNAPSHOT_SUFFIXES",
    "cpu_name",
    "git_commit",
    "header_lines",
    "read_snapshot_csv",
    "write_snapshot",
]

#: What a snapshot keeps (LaTeX and PDF stay in reports/<scale>/).
SNAPSHOT_SUFFIXES = (".md", ".csv", ".png")
#: First characters of a header line in a snapshot's CSV files (csv readers skip them).
CSV_COMMENT = "# "


def git_commit(repo: Path = REPO) -> str:
    """``<short hash>`` of HEAD, ``+dirty`` when the working tree has uncommitted changes."""
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=repo, text=True,
                                capture_output=True, check=True).stdout.strip()  # fmt: skip
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"],
                               cwd=repo, text=True, capture_output=True).stdout.strip()  # fmt: skip
    except (OSError, subprocess.CalledProcessError):
        return "unknown (not a git checkout)"
    return commit + ("+dirty" if dirty else "")


def cpu_name() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def header_lines(command: Sequence[str], commit: str | None = None) -> list[str]:
    return [
        f"Snapshot of the sweep reports at commit {commit or git_commit()}, "
        f"{time.strftime('%Y-%m-%d')}, on {cpu_name()} ({os.cpu_count()} cores).",
        f"Command: `{' '.join(shlex.quote(c) for c in command)}`",
    ]


def write_snapshot(
    build: Callable[[Path], object],
    out_dir: Path,
    command: Sequence[str],
    commit: str | None = None,
) -> list[Path]:
    """``build(tmp)`` writes the reports into ``tmp``; the snapshot files go to ``out_dir``.

    Markdown files start with the header as a block quote, CSV files with it as ``# `` lines;
    the generated index becomes ``index.md`` (``README.md`` in a snapshot folder is prose).
    """
    header = header_lines(command, commit)
    written = []
    with tempfile.TemporaryDirectory() as tmp:
        build(Path(tmp))
        for path in sorted(Path(tmp).rglob("*")):
            if path.suffix not in SNAPSHOT_SUFFIXES or not path.is_file():
                continue
            rel = path.relative_to(tmp)
            if rel == Path("README.md"):
                rel = Path("index.md")
            target = out_dir / rel
            target.parent.mkdir(parents=True, exist_ok=True)
            if path.suffix == ".md":
                text = "".join(f"> {line}\n" for line in header) + "\n" + path.read_text()
                target.write_text(text, encoding="utf-8")
            elif path.suffix == ".csv":
                text = "".join(f"{CSV_COMMENT}{line}\n" for line in header) + path.read_text()
                target.write_text(text, encoding="utf-8")
            else:
                shutil.copyfile(path, target)
            written.append(target)
    return written


def read_snapshot_csv(path: Path) -> list[dict[str, str]]:
    """A snapshot CSV's rows, its ``# `` header lines skipped."""
    import csv

    lines = [line for line in path.read_text().splitlines() if not line.startswith(CSV_COMMENT)]
    return list(csv.DictReader(lines))
