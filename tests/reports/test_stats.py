"""The sweep tables' statistics: the bootstrap's figures equal the metric code's, its intervals
behave like intervals (cover, shrink with data, collapse without variation), pairing removes
what two variants share, and the verdicts read the interval's side of 0."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dttd.metrics import functional as F
from dttd.reports.stats import (
    FIGURES,
    Interval,
    align_runs,
    auc_rows,
    bootstrap_difference,
    bootstrap_difference_of_differences,
    bootstrap_figure,
    instance_mssd_recall,
    read_per_instance,
    verdict,
)


def _run(rng, n=200, scale=0.03, shift=0.0, frames=None):
    add = rng.exponential(scale, n) + shift
    adds = add * 0.5
    frames = frames if frames is not None else np.array([f"f{i:04d}" for i in range(n)], object)
    return {
        "frame": frames,
        "obj_id": np.zeros(n, dtype=np.int64),
        "add": add,
        "adds": adds,
        "add_or_adds": add,
        "rot_err_sym_deg": rng.uniform(0, 180, n),
        "trans_err": add * 0.3,
    }


def test_auc_rows_equals_the_metric_auc_with_failures_ties_and_the_threshold():
    rng = np.random.default_rng(0)
    rows = [
        rng.uniform(0, 0.15, 50),
        np.array([0.01, 0.01, 0.01, 0.1, 0.1000001, np.inf, np.nan, 0.05]),
        np.full(7, np.inf),
        np.zeros(5),
        np.array([0.1, 0.1, 0.2]),
    ]
    for row in rows:
        got = auc_rows(row[None, :])[0]
        assert got == pytest.approx(F.auc(torch.as_tensor(row)), abs=1e-9), row
    assert np.isnan(auc_rows(np.zeros((2, 0)))).all()
    with pytest.raises(ValueError, match="must be"):
        auc_rows(np.zeros(3))


def test_every_figure_equals_the_metric_functions_on_the_same_instances():
    rng = np.random.default_rng(1)
    run = _run(rng, n=101)
    run["add"][3] = np.nan  # a failed instance counts as a miss everywhere
    batch = {k: v[None, :] for k, v in run.items() if k not in ("frame",)}
    expect = {
        "add_auc": F.auc(torch.as_tensor(run["add"])),
        "adds_auc": F.auc(torch.as_tensor(run["adds"])),
        "add_lt_1cm": F.rate(torch.as_tensor(run["add"]), 0.01),
        "add_lt_2cm": F.rate(torch.as_tensor(run["add"]), 0.02),
        "adds_lt_1cm": F.rate(torch.as_tensor(run["adds"]), 0.01),
        "rot_err_sym_median": F.median(torch.as_tensor(run["rot_err_sym_deg"])),
        "trans_err_median": F.median(torch.as_tensor(run["trans_err"])),
    }
    for key, value in expect.items():
        assert FIGURES[key](batch)[0] == pytest.approx(value, abs=1e-9), key


def test_interval_surrounds_the_seed_mean_and_shrinks_with_more_instances():
    rng = np.random.default_rng(2)
    small = [_run(rng, n=100) for _ in range(3)]
    large = [_run(rng, n=1600) for _ in range(3)]
    a = bootstrap_figure(small, "add_auc")
    b = bootstrap_figure(large, "add_auc")
    per_seed = [FIGURES["add_auc"]({"add": r["add"][None]})[0] for r in small]
    assert a.mean == pytest.approx(np.mean(per_seed))
    assert a.lo < a.mean < a.hi and (a.seeds, a.instances) == (3, 100)
    assert (b.hi - b.lo) < 0.5 * (a.hi - a.lo)  # 16x the instances: about a quarter the width


def test_no_variation_gives_a_zero_width_interval():
    run = {"frame": np.array(["a", "b", "c"], object), "obj_id": np.zeros(3, np.int64),
           "add": np.full(3, 0.005), "adds": np.full(3, 0.005)}  # fmt: skip
    interval = bootstrap_figure([run, run], "add_lt_1cm")
    assert (interval.mean, interval.lo, interval.hi) == (100.0, 100.0, 100.0)


def test_interval_covers_the_true_rate_about_95_percent_of_the_time():
    rng = np.random.default_rng(3)
    true_rate, covered, trials = 30.0, 0, 120
    for trial in range(trials):
        hits = rng.random(150) < true_rate / 100
        run = {"frame": np.arange(150).astype(str).astype(object), "obj_id": np.zeros(150, int),
               "add": np.where(hits, 0.005, 0.05)}  # fmt: skip
        i = bootstrap_figure([run], "add_lt_1cm", resamples=400, rng_seed=trial)
        covered += i.lo <= true_rate <= i.hi
    assert 0.85 <= covered / trials <= 1.0


def test_paired_difference_sees_a_small_shift_that_two_separate_intervals_cannot():
    rng = np.random.default_rng(4)
    base = [_run(rng, n=300) for _ in range(3)]
    better = [{**r, "add": r["add"] * 0.97} for r in base]  # every instance 3 % closer
    diff = bootstrap_difference(better, base, "add_auc")
    assert diff.lo > 0 and verdict(diff) == "reproduced"
    separate_a, separate_b = bootstrap_figure(better, "add_auc"), bootstrap_figure(base, "add_auc")
    assert separate_a.lo < separate_b.hi  # unpaired, the two intervals overlap
    same = bootstrap_difference(base, base, "add_auc")
    assert (same.mean, same.lo, same.hi) == (0.0, 0.0, 0.0)
    with pytest.raises(ValueError, match="same seeds"):
        bootstrap_difference(base, base[:2], "add_auc")


def test_difference_of_differences_reads_a_growing_advantage():
    rng = np.random.default_rng(5)
    low_b = [_run(rng, n=200) for _ in range(3)]
    high_b = [_run(rng, n=250) for _ in range(3)]
    low_a = [{**r, "add": r["add"] * 0.99} for r in low_b]
    high_a = [{**r, "add": r["add"] * 0.8} for r in high_b]
    growth = bootstrap_difference_of_differences((high_a, high_b), (low_a, low_b), "add_auc")
    assert growth.lo > 0 and growth.instances == 450
    shrink = bootstrap_difference_of_differences((low_a, low_b), (high_a, high_b), "add_auc")
    assert verdict(shrink) == "not reproduced (reversed)"


def test_align_runs_orders_by_instance_and_refuses_different_test_sets():
    rng = np.random.default_rng(6)
    a = _run(rng, n=4)
    shuffled = {k: v[[2, 0, 3, 1]] for k, v in a.items()}
    x, y = align_runs([a, shuffled])
    assert list(x["frame"]) == list(y["frame"]) and np.allclose(x["add"], y["add"])
    other = _run(rng, n=4, frames=np.array(["f0000", "f0001", "f0002", "zzz"], object))
    with pytest.raises(ValueError, match="different test instances"):
        align_runs([a, other])
    twice = {**a, "frame": np.array(["f", "f", "g", "h"], object)}
    with pytest.raises(ValueError, match="twice"):
        align_runs([twice])


def test_verdict_reads_the_side_of_zero_and_the_figures_direction():
    up, down, around = (
        Interval(1, 0.5, 1.5, 3, 9),
        Interval(-1, -1.5, -0.5, 3, 9),
        Interval(0, -1, 1, 3, 9),
    )
    assert verdict(up) == "reproduced" and verdict(down) == "not reproduced (reversed)"
    assert verdict(around) == "within noise (undecided)" and around.includes_zero
    assert verdict(down, higher_is_better=False) == "reproduced"  # an error that fell
    with pytest.raises(KeyError, match="known"):
        bootstrap_figure([_run(np.random.default_rng(0), n=5)], "vsd_ar")


def _mssd_run(rng, n=150):
    """MSSD (m) spread across BOP's thresholds of two object sizes, with a failure (inf) and an
    instance whose MSSD was not computed (NaN)."""
    diameter = np.where(np.arange(n) % 2 == 0, 0.1, 0.25)
    mssd = rng.uniform(0.0, 0.6, n) * diameter
    mssd[[4, 9]] = [np.inf, np.nan]
    return mssd, diameter


def test_ar_mssd_is_the_mean_of_the_instances_mssd_recalls_as_the_metric_code_computes_it():
    mssd, diameter = _mssd_run(np.random.default_rng(7))
    recall = instance_mssd_recall(mssd, diameter)
    assert recall.shape == mssd.shape and 0.0 <= recall.min() <= recall.max() <= 1.0
    assert recall[4] == 0.0 and recall[9] == 0.0  # a failure passes no threshold
    expect = F.mssd_recall(torch.as_tensor(mssd), torch.as_tensor(diameter))
    assert 100.0 * recall.mean() == pytest.approx(expect, abs=1e-9)
    assert FIGURES["mssd_ar"]({"mssd_recall": recall[None]})[0] == pytest.approx(expect, abs=1e-9)
    # 0.25 m on a 1 m object passes 0.30 to 0.50 but not 0.25 (strict): 5 of the 10 thresholds
    assert instance_mssd_recall(np.array([0.25]), np.array([1.0]))[0] == pytest.approx(0.5)


def test_read_per_instance_derives_the_mssd_recall_only_from_mssd_and_the_diameter(tmp_path):
    mssd, diameter = _mssd_run(np.random.default_rng(8), n=12)
    head = "frame,obj_id,name,add,adds,add_or_adds,depth_add,mssd"
    rows = [f"f{i},1,box,0.01,0.01,0.01,0.2,{m}" for i, m in enumerate(mssd)]
    old = tmp_path / "old.csv"
    old.write_text("\n".join([head, *rows]) + "\n")
    new = tmp_path / "new.csv"
    new.write_text("\n".join([f"{head},diameter", *(f"{r},{d}" for r, d in zip(rows, diameter))]))
    assert "mssd_recall" not in read_per_instance(old)  # no diameter: no AR MSSD per instance
    got = read_per_instance(new)
    assert np.array_equal(got["mssd_recall"], instance_mssd_recall(mssd, diameter))


def test_a_paired_median_difference_is_the_difference_of_the_medians_and_lower_reads_better():
    rng = np.random.default_rng(9)
    base = _run(rng, n=301)
    shifted = {**base, "rot_err_sym_deg": base["rot_err_sym_deg"] - 7.0}  # every instance 7 deg
    diff = bootstrap_difference([shifted], [base], "rot_err_sym_median")
    assert diff.mean == pytest.approx(-7.0) and diff.lo == pytest.approx(-7.0)
    assert diff.hi == pytest.approx(-7.0)
    # A change that is not a shift: the point is the difference of the two medians (numpy's),
    # the interval lies around it, and a fall of the error reads as reproduced.
    better = {**base, "rot_err_sym_deg": base["rot_err_sym_deg"] * rng.uniform(0.5, 0.9, 301)}
    diff = bootstrap_difference([better], [base], "rot_err_sym_median")
    expect = np.median(better["rot_err_sym_deg"]) - np.median(base["rot_err_sym_deg"])
    assert diff.mean == pytest.approx(expect, abs=1e-12) and diff.lo <= expect <= diff.hi < 0
    assert verdict(diff, higher_is_better=False) == "reproduced"
    assert verdict(diff, higher_is_better=True) == "not reproduced (reversed)"
