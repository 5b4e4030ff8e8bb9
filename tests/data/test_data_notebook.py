"""notebooks/data.ipynb runs top to bottom on a few freshly generated frames (and is stored
without outputs)."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[2] / "notebooks" / "data.ipynb"


@pytest.mark.slow
def test_data_notebook_executes(tmp_path, monkeypatch):
    nb = nbformat.read(NOTEBOOK, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), (
        f"{NOTEBOOK} must be stored without outputs"
    )
    monkeypatch.delenv("DTTD_NOTEBOOK_DATA", raising=False)  # generate, never read a big root
    NotebookClient(nb, timeout=120, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()  # fmt: skip
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3  # frame panels, sampled points, error histograms
    text = "".join(o.get("text", "") for o in outputs)
    assert "depth-ADD" in text and "| strength |" in text
