"""notebooks/results.ipynb runs top to bottom on a tiny sweep (and is stored without outputs)."""

from __future__ import annotations

from pathlib import Path

import nbformat
import pytest
from nbclient import NotebookClient

NOTEBOOK = Path(__file__).resolve().parents[2] / "notebooks" / "results.ipynb"


@pytest.mark.slow
def test_results_notebook_executes(tiny_gff_sweep, tmp_path, monkeypatch):
    root, _, _, _ = tiny_gff_sweep
    nb = nbformat.read(NOTEBOOK, as_version=4)
    assert all(not c.get("outputs") for c in nb.cells if c.cell_type == "code"), (
        f"{NOTEBOOK} must be stored without outputs"
    )
    monkeypatch.setenv("DTTD_SWEEP_SCALE", "tiny")
    monkeypatch.setenv("DTTD_SWEEP_ROOT", str(root))
    monkeypatch.setenv("DTTD_SWEEPS", "ablation_gff")
    monkeypatch.setenv("DTTD_SWEEP_SET", "seed=0")
    monkeypatch.setenv("DTTD_REPORTS_DIR", str(tmp_path / "reports"))
    NotebookClient(nb, timeout=300, kernel_name="python3",
                   resources={"metadata": {"path": str(tmp_path)}}).execute()  # fmt: skip
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3  # accuracy curves, GFF histogram, attention maps
    markdown = "".join(o.get("data", {}).get("text/markdown", "") for o in outputs)
    assert "ADD AUC (published)" in markdown and "72.03" in markdown
    assert "per object" in markdown
