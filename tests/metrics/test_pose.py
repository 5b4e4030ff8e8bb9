"""PoseMetrics: per-object vs pooled summaries, failures, batching, logging helpers, plots."""

from __future__ import annotations

import math

import matplotlib
import pytest
import torch

from dttd.geometry import random_rotation
from dttd.metrics import PoseMetrics, flatten_metrics
from dttd.metrics.functional import (
    add,
    adds,
    auc,
    rate,
    rotation_error_deg,
    translation_error,
)

BLOCK_KEYS = {
    "add_auc",
    "adds_auc",
    "add_or_adds_auc",
    "add_lt_1cm",
    "add_lt_2cm",
    "adds_lt_1cm",
    "adds_lt_2cm",
    "add_or_adds_lt_1cm",
    "add_or_adds_lt_2cm",
    "rot_err_median",
    "trans_err_median",
    "count",
}


def make_eval(n=40, seed=0):
    """Three classes (indices 0, 3, 5) with different point counts; class 3 symmetric."""
    g = torch.Generator().manual_seed(seed)
    model_points = {
        0: (torch.rand(60, 3, generator=g, dtype=torch.float64) - 0.5) * 0.1,
        3: (torch.rand(45, 3, generator=g, dtype=torch.float64) - 0.5) * 0.2,
        5: (torch.rand(80, 3, generator=g, dtype=torch.float64) - 0.5) * 0.05,
    }
    obj_id = torch.tensor([0, 3, 5, 0, 0, 3, 5, 0])[torch.arange(n) % 8]
    R_gt = random_rotation(n, g, torch.float64)
    t_gt = torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.1 + torch.tensor([0, 0, 0.8])
    R_pred = random_rotation(n, g, torch.float64)
    # half of the predictions are close (small rotation and translation errors)
    close = torch.arange(n) % 2 == 0
    R_pred[close] = R_gt[close]
    t_pred = t_gt + torch.randn(n, 3, generator=g, dtype=torch.float64) * 0.01
    depth_add = torch.rand(n, generator=g, dtype=torch.float64) * 0.3
    depth_add[obj_id == 5] = math.nan  # no reference depth for one class
    batch = dict(R_pred=R_pred, t_pred=t_pred, R_gt=R_gt, t_gt=t_gt, obj_id=obj_id)
    return model_points, batch, depth_add


def new_metric(model_points, **kwargs):
    return PoseMetrics(
        model_points, symmetric_classes=[3], class_names={0: "box", 3: "bowl", 5: "can"}, **kwargs
    )


def expected_distances(model_points, batch):
    n = batch["obj_id"].numel()
    out = {name: torch.empty(n, dtype=torch.float64) for name in ("add", "adds", "add_or_adds")}
    for i in range(n):
        k = int(batch["obj_id"][i])
        args = [batch[key][i : i + 1] for key in ("R_pred", "t_pred", "R_gt", "t_gt")]
        out["add"][i] = add(*args, model_points[k])[0]
        out["adds"][i] = adds(*args, model_points[k])[0]
        out["add_or_adds"][i] = out["adds" if k == 3 else "add"][i]
    return out


def test_pooled_per_object_and_mean_of_objects():
    model_points, batch, depth_add = make_eval()
    metric = new_metric(model_points)
    metric.update(**batch, depth_add=depth_add)
    result = metric.compute()
    d = expected_distances(model_points, batch)
    obj = batch["obj_id"]

    assert set(result) == {"all", "mean_of_objects", "per_object", "per_family"}
    assert list(result["per_object"]) == ["box", "bowl", "can"]
    assert BLOCK_KEYS | {"depth_add"} <= set(result["all"])
    for name in ("add", "adds", "add_or_adds"):
        assert result["all"][f"{name}_auc"] == pytest.approx(auc(d[name]), abs=1e-12)
        assert result["all"][f"{name}_lt_2cm"] == pytest.approx(rate(d[name], 0.02), abs=1e-12)
        per_object = []
        for k, label in ((0, "box"), (3, "bowl"), (5, "can")):
            block = result["per_object"][label]
            assert block["count"] == int((obj == k).sum())
            assert block[f"{name}_auc"] == pytest.approx(auc(d[name][obj == k]), abs=1e-12)
            assert block[f"{name}_lt_1cm"] == pytest.approx(rate(d[name][obj == k], 0.01))
            per_object.append(block[f"{name}_auc"])
        mean = result["mean_of_objects"][f"{name}_auc"]
        assert mean == pytest.approx(sum(per_object) / 3, abs=1e-12)
    # The pooled AUC is not the mean of the per-object AUCs (class sizes differ).
    assert result["all"]["add_auc"] != pytest.approx(result["mean_of_objects"]["add_auc"])
    assert result["all"]["count"] == obj.numel() == result["mean_of_objects"]["count"]
    assert result["mean_of_objects"]["num_objects"] == 3
    # ADD(S) = ADD-S only for the symmetric class
    bowl, box = result["per_object"]["bowl"], result["per_object"]["box"]
    assert bowl["add_or_adds_auc"] == bowl["adds_auc"]
    assert box["add_or_adds_auc"] == box["add_auc"]
    # depth-ADD: mean of the finite values; NaN for the class without reference depth
    assert result["all"]["depth_add"] == pytest.approx(float(depth_add[obj != 5].mean()))
    assert math.isnan(result["per_object"]["can"]["depth_add"])
    assert result["mean_of_objects"]["depth_add"] == pytest.approx(
        (float(depth_add[obj == 0].mean()) + float(depth_add[obj == 3].mean())) / 2
    )


def test_batches_and_order_do_not_change_the_result():
    model_points, batch, depth_add = make_eval(n=48, seed=1)
    whole = new_metric(model_points)
    whole.update(**batch, depth_add=depth_add)
    perm = torch.randperm(48, generator=torch.Generator().manual_seed(2))
    pieces = new_metric(model_points)
    for chunk in perm.split([5, 20, 1, 22]):
        pieces.update(**{k: v[chunk] for k, v in batch.items()}, depth_add=depth_add[chunk])
    assert pieces.compute() == whole.compute()


def test_invalid_and_non_finite_predictions_are_failures():
    model_points, batch, _ = make_eval(n=16, seed=3)
    batch["R_pred"] = batch["R_gt"].clone()  # perfect predictions ...
    batch["t_pred"] = batch["t_gt"].clone()
    batch["t_pred"][1] = math.nan  # ... except a NaN one
    valid = torch.ones(16, dtype=torch.bool)
    valid[[2, 3]] = False  # and two lost detections
    metric = new_metric(model_points)
    metric.update(**batch, valid=valid)
    inst = metric.per_instance()
    for name in ("add", "adds", "add_or_adds"):
        assert torch.isinf(inst[name][[1, 2, 3]]).all()
        assert (inst[name][4:] < 1e-12).all()
    result = metric.compute()
    assert result["all"]["count"] == 16
    for name in ("rot_err", "trans_err"):
        assert torch.isinf(inst[name][[1, 2, 3]]).all()
        assert (inst[name][4:] < 1e-5).all()  # arccos near 1: ~1e-6 degrees of round-off
    # 3 failures of 16 are above the median: it stays a perfect prediction's error
    assert result["all"]["rot_err_median"] < 1e-5
    assert result["all"]["add_lt_1cm"] == pytest.approx(100 * 13 / 16)
    assert result["all"]["adds_auc"] == pytest.approx(100 * 13 / 16)
    assert math.isnan(result["all"]["depth_add"])  # none given


def test_non_finite_ground_truth_of_a_valid_instance_raises():
    model_points, batch, _ = make_eval(n=8)
    batch["R_gt"][0, 0, 0] = math.nan
    with pytest.raises(ValueError, match="ground-truth"):
        new_metric(model_points).update(**batch)
    valid = torch.ones(8, dtype=torch.bool)
    valid[0] = False
    new_metric(model_points).update(**batch, valid=valid)  # placeholder pose of a lost detection


def test_thresholds_strictness_and_keys():
    points = {0: torch.tensor([[0.0, 0.0, 0.0]], dtype=torch.float64)}  # ADD = translation error
    n = 4
    R = torch.eye(3, dtype=torch.float64).expand(n, 3, 3)
    t_gt = torch.zeros(n, 3, dtype=torch.float64)
    t_pred = torch.tensor(
        [[0.005, 0, 0], [0.01, 0, 0], [0.02, 0, 0], [0.03, 0, 0]], dtype=torch.float64
    )
    obj = torch.zeros(n, dtype=torch.long)
    strict = PoseMetrics(points, thresholds=(0.005, 0.02))
    strict.update(R, t_pred, R, t_gt, obj)
    res = strict.compute()["all"]
    assert {"add_lt_0.5cm", "add_lt_2cm"} <= set(res)
    assert res["add_lt_0.5cm"] == pytest.approx(0.0)
    assert res["add_lt_2cm"] == pytest.approx(50.0)
    inclusive = PoseMetrics(points, thresholds=(0.005, 0.02), strict=False)
    inclusive.update(R, t_pred, R, t_gt, obj)
    res = inclusive.compute()["all"]
    assert res["add_lt_0.5cm"] == pytest.approx(25.0)
    assert res["add_lt_2cm"] == pytest.approx(75.0)


def test_unknown_class_and_bad_construction():
    model_points, batch, _ = make_eval(n=8)
    metric = new_metric({0: model_points[0]} | {3: model_points[3]}, thresholds=(0.01,))
    with pytest.raises(KeyError, match="class 5"):
        metric.update(**batch)
    with pytest.raises(ValueError, match="symmetric_classes"):
        PoseMetrics({0: model_points[0]}, symmetric_classes=[4])
    with pytest.raises(ValueError, match="model_points"):
        PoseMetrics({})
    with pytest.raises(ValueError, match=r"\(M, 3\)"):
        PoseMetrics({0: torch.zeros(5, 2)})


def test_empty_metric_and_reset():
    model_points, batch, _ = make_eval(n=8)
    metric = new_metric(model_points)
    with pytest.warns(UserWarning):  # torchmetrics: compute before update
        result = metric.compute()
    assert result["all"]["count"] == 0 and math.isnan(result["all"]["add_auc"])
    assert result["per_object"] == {} and math.isnan(result["mean_of_objects"]["adds_auc"])
    metric.update(**batch)
    assert metric.compute()["all"]["count"] == 8
    metric.reset()
    assert metric.per_instance()["add"].numel() == 0


def test_flatten_metrics():
    model_points, batch, depth_add = make_eval(n=16)
    metric = new_metric(model_points)
    metric.update(**batch, depth_add=depth_add)
    result = metric.compute()
    flat = flatten_metrics(result, "test")
    assert flat["test/all/add_auc"] == result["all"]["add_auc"]
    assert flat["test/per_object/bowl/adds_lt_2cm"] == result["per_object"]["bowl"]["adds_lt_2cm"]
    assert flat["test/mean_of_objects/count"] == 16.0
    assert all(isinstance(v, float) for v in flat.values())
    assert "all/add_auc" in flatten_metrics(result)


def test_per_instance_matches_functional():
    model_points, batch, depth_add = make_eval(n=24, seed=4)
    metric = new_metric(model_points)
    metric.update(**{k: v[:10] for k, v in batch.items()}, depth_add=depth_add[:10])
    metric.update(**{k: v[10:] for k, v in batch.items()}, depth_add=depth_add[10:])
    inst = metric.per_instance()
    expected = expected_distances(model_points, batch)
    assert torch.equal(inst["obj_id"], batch["obj_id"])
    for name in ("add", "adds", "add_or_adds"):
        torch.testing.assert_close(inst[name], expected[name], rtol=0, atol=1e-15)
    torch.testing.assert_close(inst["depth_add"], depth_add, equal_nan=True)
    torch.testing.assert_close(
        inst["rot_err"], rotation_error_deg(batch["R_pred"], batch["R_gt"]), rtol=0, atol=1e-12
    )
    torch.testing.assert_close(
        inst["trans_err"], translation_error(batch["t_pred"], batch["t_gt"]), rtol=0, atol=1e-15
    )


def test_rotation_and_translation_error_medians():
    """Pooled and per-object medians of the pose errors; the mean of objects averages them."""
    model_points, batch, _ = make_eval(n=40, seed=6)
    metric = new_metric(model_points)
    metric.update(**batch)
    result = metric.compute()
    obj = batch["obj_id"]
    rot = rotation_error_deg(batch["R_pred"], batch["R_gt"])
    trans = translation_error(batch["t_pred"], batch["t_gt"])
    assert result["all"]["rot_err_median"] == pytest.approx(float(rot.quantile(0.5)), abs=1e-9)
    assert result["all"]["trans_err_median"] == pytest.approx(float(trans.quantile(0.5)), abs=1e-12)
    medians = []
    for k, label in ((0, "box"), (3, "bowl"), (5, "can")):
        block = result["per_object"][label]
        assert block["rot_err_median"] == pytest.approx(float(rot[obj == k].quantile(0.5)))
        medians.append(block["trans_err_median"])
    assert result["mean_of_objects"]["trans_err_median"] == pytest.approx(sum(medians) / 3)
    # Half the predictions keep the ground-truth rotation, half are random (make_eval).
    assert (rot[::2] < 1e-5).all() and (rot[1::2] > 1.0).all()


def test_float32_inputs():
    model_points, batch, _ = make_eval(n=16, seed=5)
    m64, m32 = new_metric(model_points), new_metric(model_points)
    m64.update(**batch)
    m32.update(**{k: (v.float() if v.is_floating_point() else v) for k, v in batch.items()})
    assert m32.compute()["all"]["adds_auc"] == pytest.approx(
        m64.compute()["all"]["adds_auc"], abs=1e-3
    )


@pytest.mark.parametrize("per_object", [False, True])
def test_plot(tmp_path, per_object):
    backend = matplotlib.get_backend()
    model_points, batch, _ = make_eval(n=24)
    metric = new_metric(model_points)
    metric.update(**batch)
    fig, ax = metric.plot(per_object=per_object)
    assert len(ax.lines) == (2 + 2 * 3 if per_object else 2)  # ADD, ADD-S (+ per object)
    assert ax.get_xlim() == (0.0, 10.0)
    out = tmp_path / "curve.png"
    fig.savefig(out)
    assert out.stat().st_size > 1000
    assert matplotlib.get_backend() == backend  # no global backend switch


def test_without_mssd_the_other_figures_are_the_same_and_mssd_is_absent():
    """``with_mssd=False`` (training's validation) leaves AR MSSD out, not at a wrong 0."""
    model_points, batch, depth_add = make_eval()
    full, light = new_metric(model_points), new_metric(model_points, with_mssd=False)
    for metric in (full, light):
        metric.update(**batch, depth_add=depth_add)
    a, b = full.compute(), light.compute()
    assert "mssd_ar" in a["all"] and "mssd_ar" not in b["all"]
    assert "mssd_ar" not in b["per_object"]["box"] and "mssd_ar" not in b["mean_of_objects"]
    assert {k: v for k, v in a["all"].items() if k != "mssd_ar"} == b["all"]
