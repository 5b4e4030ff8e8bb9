"""The committed snapshot of the sweep reports (docs/results/cpu/): its files carry their origin,
still parse, and have the layout the current table code writes, so `make ablation-tables` output
and the committed tables cannot drift apart unnoticed."""

from __future__ import annotations

from pathlib import Path

import pytest

from dttd.reports.results import EXTRA_METRICS
from dttd.reports.snapshot import read_snapshot_csv, write_snapshot
from dttd.reports.sweep import SWEEPS_DIR, load_sweep
from dttd.reports.tables import BASELINE_LABEL, CLAIM_CSV_FIELDS, csv_fields

REPO = Path(__file__).resolve().parents[2]
SNAPSHOT = REPO / "docs" / "results" / "cpu"
SWEEPS = sorted(p.stem for p in SWEEPS_DIR.glob("*.yaml"))


def test_write_snapshot_keeps_tables_and_figures_with_a_header(tmp_path):
    def build(out: Path) -> None:
        (out / "figures").mkdir()
        (out / "t.md").write_text("## T\n")
        (out / "t.csv").write_text("a,b\n1,2\n")
        (out / "t.tex").write_text("\\begin{table}")
        (out / "README.md").write_text("# index\n")
        (out / "figures" / "f.png").write_bytes(b"\x89PNG")
        (out / "figures" / "f.pdf").write_bytes(b"%PDF")

    files = write_snapshot(
        build, tmp_path / "snap", ["python", "-m", "dttd.reports", "snapshot"], "abc1234"
    )
    names = sorted(str(p.relative_to(tmp_path / "snap")) for p in files)
    assert names == ["figures/f.png", "index.md", "t.csv", "t.md"]
    md = (tmp_path / "snap" / "t.md").read_text()
    assert md.startswith("> Snapshot of the sweep reports at commit abc1234") and "## T" in md
    assert "`python -m dttd.reports snapshot`" in md
    assert read_snapshot_csv(tmp_path / "snap" / "t.csv") == [{"a": "1", "b": "2"}]


def _committed_tables() -> list[tuple[str, Path]]:
    return [
        (name, SNAPSHOT / f"{name}.csv") for name in SWEEPS if (SNAPSHOT / f"{name}.csv").is_file()
    ]


def test_a_snapshot_is_committed_with_its_origin():
    tables = _committed_tables()
    assert tables, f"no committed sweep table in {SNAPSHOT}"
    for name, path in tables:
        header = path.read_text().splitlines()[0]
        assert header.startswith("# Snapshot of the sweep reports at commit"), path
        md = (SNAPSHOT / f"{name}.md").read_text()
        assert md.startswith("> Snapshot of the sweep reports at commit") and "> Command: `" in md


@pytest.mark.parametrize("name", SWEEPS)
def test_committed_tables_have_the_current_layout(name):
    path = SNAPSHOT / f"{name}.csv"
    if not path.is_file():
        pytest.skip(f"{name} is not in the committed snapshot")
    spec = load_sweep(name).at("cpu")  # the snapshot's scale: its rows and claims
    rows = read_snapshot_csv(path)
    assert rows, path
    columns = list(rows[0])
    params = columns[columns.index("variant") + 1 : columns.index("seeds_finished")]
    current = csv_fields(params, spec.published_table is not None)
    # A snapshot taken before a reported figure existed lacks its columns (its jobs did not
    # compute it); every column it has is a current one, in the current order.
    assert [c for c in current if c in columns] == columns, path
    missing = {c.rsplit("_", 1)[0].removesuffix("_ci") for c in current if c not in columns}
    assert missing <= {key for key, _, _ in EXTRA_METRICS}, (path, missing)
    labels = {r.label for r in spec.rows} | {BASELINE_LABEL}
    assert {r["variant"] for r in rows} <= labels, path
    for row in rows:
        if row["state"] == "done" and row["add_auc_ci_lo"]:
            assert (
                float(row["add_auc_ci_lo"])
                <= float(row["add_auc_mean"])
                <= float(row["add_auc_ci_hi"])
            )
    claims = SNAPSHOT / f"{name}_claims.csv"
    if spec.claims:
        assert claims.is_file(), f"{claims}: the sweep has claims, the snapshot none"
        claim_rows = read_snapshot_csv(claims)
        assert list(claim_rows[0]) == list(CLAIM_CSV_FIELDS)
        assert {r["claim"] for r in claim_rows} <= {c.claim for c in spec.claims}
