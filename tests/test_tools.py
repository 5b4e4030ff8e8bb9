"""Every script in tools/ still imports and parses its options (``--help``), tools/README.md
lists each one (and the retired ones apart), and mypy checks each one typed throughout."""

from __future__ import annotations

import re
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


def _readme_parts() -> tuple[str, str]:
    """tools/README.md before its "## Retired" section (the index) and from it."""
    readme = (TOOLS / "README.md").read_text(encoding="utf-8")
    index, _, retired = readme.partition("\n## Retired\n")
    return index, retired


def _table_scripts(text: str) -> set[str]:
    """The scripts a Markdown table names in its first column (``| `name.py` | ...``)."""
    return set(re.findall(r"^\| `([\w.-]+\.(?:py|sh))` \|", text, flags=re.MULTILINE))


def test_tools_readme_lists_every_script():
    index, retired = _readme_parts()
    present = {p.name for p in TOOLS.iterdir() if p.suffix in (".py", ".sh")} - LIBRARIES
    missing = sorted(present - _table_scripts(index))
    assert not missing, f"tools/README.md does not list {missing}"
    gone = sorted(_table_scripts(index) - present)
    assert not gone, f"tools/README.md lists {gone}, which are not in tools/ (retired?)"
    back = sorted(_table_scripts(retired) & present)
    assert not back, f"tools/README.md lists {back} as retired, but they are in tools/"


def test_mypy_checks_every_tool_typed():
    tomllib = pytest.importorskip("tomllib")  # Python 3.11+
    config = tomllib.loads((TOOLS.parent / "pyproject.toml").read_text(encoding="utf-8"))
    mypy = config["tool"]["mypy"]
    assert "tools" in mypy["files"]
    strict = [o for o in mypy.get("overrides", []) if o.get("disallow_untyped_defs")]
    typed = {
        m for o in strict for m in ([o["module"]] if isinstance(o["module"], str) else o["module"])
    }
    scripts = {p.stem for p in TOOLS.glob("*.py")}
    assert scripts <= typed, f"[[tool.mypy.overrides]] does not type {sorted(scripts - typed)}"
