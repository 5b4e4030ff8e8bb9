"""The table of reported figures matches what PoseMetrics computes, and its consumers read it."""

from __future__ import annotations

import pytest
import torch

from dttd.lit.module import METRIC_KEYS
from dttd.lit.outputs import COLUMNS, SUMMARY_KEYS, comparison_markdown
from dttd.metrics.spec import METRICS, PAPER_KEYS, SWEEP_EXTRA_KEYS, metric
from dttd.reports.published import METRICS as PAPER_COLUMNS
from dttd.reports.tables import EXTRA_METRICS

from .test_pose import make_eval, new_metric


def test_every_computed_figure_has_a_row_and_every_row_is_computed():
    model_points, batch, depth_add = make_eval()
    m = new_metric(model_points)
    n = batch["obj_id"].numel()
    # with the test stage's cameras and VSD errors: BOP's MSPD, VSD and AR are computed too
    K = torch.tensor([[500.0, 0.0, 320.0], [0.0, 500.0, 240.0], [0.0, 0.0, 1.0]]).expand(n, 3, 3)
    camera = {"K": K, "image_width": torch.full((n,), 640.0), "vsd": torch.rand(n, 10)}
    m.update(**batch, depth_add=depth_add, **camera)
    block = m.compute()["all"]
    assert set(block) == {spec.key for spec in METRICS}


def test_directions():
    for spec in METRICS:
        if spec.unit in ("deg", "m") and spec.key != "depth_add":
            assert spec.higher_is_better is False, spec.key
        if spec.unit in ("x100", "%"):
            assert spec.higher_is_better is True, spec.key
    assert metric("count").higher_is_better is None
    with pytest.raises(KeyError, match="known"):
        metric("add_auc_typo")


def test_consumers_read_the_table():
    assert set(METRIC_KEYS) == {m.key for m in METRICS if m.logged}
    assert [k for k, _ in COLUMNS] == [m.key for m in METRICS if m.per_object]
    assert all(metric(k).label == h for k, h in COLUMNS)
    assert "count" not in dict(SUMMARY_KEYS) and "depth_add" not in dict(SUMMARY_KEYS)
    assert [k for k, _ in PAPER_COLUMNS] == list(PAPER_KEYS)
    assert [k for k, _, _ in EXTRA_METRICS] == list(SWEEP_EXTRA_KEYS)
    # decimals come from the table: metres with 4, degrees with 1
    md = comparison_markdown({"trans_err_median": 0.012345, "rot_err_median": 12.345}, None)
    assert "| 0.0123 |" in md and "| 12.3 |" in md
