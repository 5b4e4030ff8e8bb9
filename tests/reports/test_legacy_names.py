"""Job outputs written before ADD(S) was renamed from ``add_s`` to ``add_or_adds`` (per-instance
column ``add_s``, figure keys ``add_s_auc``, ``add_s_lt_1cm``, ``add_s_lt_2cm``) still load in
the reports, under the new names and with the same figures."""

from __future__ import annotations

import csv

import numpy as np

from dttd.reports.legacy_names import LEGACY_NAMES, current_name, upgrade_keys
from dttd.reports.results import TableRow, read_job
from dttd.reports.stats import read_per_instance
from dttd.reports.sweep import Job

from .fake_jobs import block, write_done_job


def _figures(add_auc: float) -> dict:
    return {**block(add_auc, 80.0, 10.0, 50.0), "add_or_adds_auc": add_auc + 5.0,
            "add_or_adds_lt_1cm": 12.0, "add_or_adds_lt_2cm": 30.0}  # fmt: skip


def _write_job(root, job: Job, rng) -> None:
    """A finished job whose ADD(S) differs from its ADD (a symmetric object's instances)."""
    write_done_job(root, job, _figures(60.0), per_object={"bowl": _figures(55.0)},
                   baseline=_figures(5.0))  # fmt: skip
    path = root / "jobs" / job.key / "test" / "per_instance.csv"
    add = rng.exponential(0.03, 40)
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["frame", "obj_id", "name", "add", "adds", "add_or_adds", "depth_add"])
        for i in range(40):
            w.writerow([f"f{i:04d}", 1, "bowl", add[i], add[i] / 3, add[i] / 2, 0.2])


def _rename_to_old(directory) -> None:
    """Rewrite a job's files as the code before the rename wrote them."""
    for name in ("metrics.json", "per_object.json", "per_instance.csv"):
        path = directory / "test" / name
        path.write_text(path.read_text().replace("add_or_adds", "add_s"))


def test_old_named_outputs_load_with_the_same_figures(tmp_path):
    rng = np.random.default_rng(0)
    new_job = Job("ablation_gff", "M8P4", (), "0", ("seed=0",), "new")
    old_job = Job("ablation_gff", "M8P4", (), "0", ("seed=0",), "old")
    _write_job(tmp_path, new_job, rng)
    _write_job(tmp_path, old_job, np.random.default_rng(0))
    old_dir = tmp_path / "jobs" / "old"
    _rename_to_old(old_dir)
    old_text = (old_dir / "test" / "metrics.json").read_text()
    assert '"add_s_auc"' in old_text and "add_or_adds" not in old_text
    header = (old_dir / "test" / "per_instance.csv").read_text().splitlines()[0]
    assert header.split(",")[5] == "add_s"

    new, old = read_job(new_job, tmp_path), read_job(old_job, tmp_path)
    assert new.done and old.done
    assert old.metrics == new.metrics  # every block: all, per_object, baseline, ...
    assert old.metrics["all"]["add_or_adds_auc"] == 65.0
    assert old.metrics["baseline"]["all"]["add_or_adds_lt_2cm"] == 30.0
    assert old.metrics["per_object"]["bowl"]["add_or_adds_auc"] == 60.0
    assert old.per_object == new.per_object
    assert old.instances is not None and new.instances is not None
    assert list(old.instances) == list(new.instances)
    for column, values in new.instances.items():
        np.testing.assert_array_equal(old.instances[column], values)

    rows = {name: TableRow(name, (), None, results=[r]) for name, r in (("new", new), ("old", old))}
    for key in ("add_or_adds_auc", "add_or_adds_lt_1cm", "add_or_adds_lt_2cm"):
        assert rows["old"].stat(key) == rows["new"].stat(key)
        assert rows["old"].interval(key) == rows["new"].interval(key)
        assert rows["old"].interval(key) is not None
    interval = rows["old"].interval("add_or_adds_auc")
    assert interval is not None and interval.mean != rows["old"].interval("add_auc").mean


def test_read_per_instance_maps_the_old_column(tmp_path):
    new, old = tmp_path / "new.csv", tmp_path / "old.csv"
    header = "frame,obj_id,name,add,adds,add_or_adds,depth_add"
    new.write_text(f"{header}\nf0,1,bowl,0.03,0.01,0.02,0.2\n")
    old.write_text(new.read_text().replace("add_or_adds", "add_s"))
    a, b = read_per_instance(new), read_per_instance(old)
    assert list(a) == list(b)
    assert b["add_or_adds"][0] == 0.02 and "add_s" not in b


def test_legacy_names_cover_add_or_adds_only():
    assert current_name("add_s_auc") == "add_or_adds_auc"
    assert current_name("adds_auc") == "adds_auc"  # ADD-S keeps its name
    assert current_name("add_or_adds") == "add_or_adds"
    assert all(old.startswith("add_s") and new.startswith("add_or_adds")
               for old, new in LEGACY_NAMES.items())  # fmt: skip
    # a key under its current name wins over a stale old one; nested blocks and rows are mapped
    assert upgrade_keys({"add_s_auc": 1.0, "add_or_adds_auc": 2.0}) == {"add_or_adds_auc": 2.0}
    assert upgrade_keys([{"add_s": {"add_s": 3}}]) == [{"add_or_adds": {"add_or_adds": 3}}]
