"""Every script in tools/ still imports and parses its options (``--help``), and tools/README.md
lists each one."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

TOOLS = Path(__file__).resolve().parents[1] / "tools"
#: Imported by the other tools, not run.
LIBRARIES = {"scoring.py"}
SCRIPTS = sorted(p.name for p in TOOLS.glob("*.py") if p.name not in LIBRARIES)


@pytest.mark.parametrize("script", SCRIPTS)
def test_tool_answers_help(script):
    proc = subprocess.run(
        [sys.executable, str(TOOLS / script), "--help"],
        capture_output=True, text=True, timeout=120, cwd=TOOLS.parent,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "usage" in proc.stdout.lower()


def test_tools_readme_lists_every_script():
    readme = (TOOLS / "README.md").read_text(encoding="utf-8")
    listed = {p.name for p in TOOLS.iterdir() if p.suffix in (".py", ".sh")} - LIBRARIES
    missing = sorted(name for name in listed if f"`{name}`" not in readme)
    assert not missing, f"tools/README.md does not list {missing}"
