"""dttd.PosePredictor: a checkpoint as a function of arrays, the test split's own preprocessing."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from dttd import PosePredictor
from dttd.data.checks import read_image
from dttd.inference import PredictorError
from dttd.jobs.run import evaluate, train

from ..compose import compose_config
from .conftest import TINY, main_dataset_root


@pytest.fixture(scope="module")
def trained(tiny_data_dir, tmp_path_factory):
    """One tiny run's checkpoint (module-wide) and its dataset root."""
    out = tmp_path_factory.mktemp("predictor_run")
    cfg = compose_config([*TINY, "test=false"], out, tiny_data_dir)
    run = train(cfg)
    root = main_dataset_root(tiny_data_dir)
    return Path(run["last_ckpt"]), root


def _frame(root: Path, frame: str):
    base = root / "data" / frame
    meta = json.loads(Path(f"{base}_meta.json").read_text())
    rgb = read_image(Path(f"{base}_color.jpg"), channels=3)
    depth = read_image(Path(f"{base}_depth.png"), dtype=np.uint16, channels=1)
    label = read_image(Path(f"{base}_label.png"))
    return rgb, depth, label, np.asarray(meta["intrinsic"], dtype=np.float64)


def test_predictor_reproduces_the_evaluation_poses_bit_for_bit(trained, tiny_cfg, tmp_path):
    """src/eval.py's test poses (test/poses.csv) and the predictor's on the same frames, with the
    same sampling, are the same float32 numbers."""
    ckpt, root = trained
    evaluate(
        tiny_cfg(f"ckpt_path={ckpt}", "data.eval_batch_size=1", name="eval", output_dir=tmp_path)
    )
    with open(tmp_path / "test" / "poses.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert rows
    predictor = PosePredictor.from_checkpoint(ckpt)
    keys = [f"r{i}{j}" for i in range(1, 4) for j in range(1, 4)] + ["tx", "ty", "tz"]
    for index, row in enumerate(rows):
        rgb, depth, label, K = _frame(root, row["frame"])
        obj = int(row["obj_id"]) + 1  # label ids are class index + 1
        # the test split samples instance `index` with default_rng([seed, index])
        rng = np.random.default_rng([predictor.seed, index])
        (pred,) = predictor(rgb, depth, {obj: label == obj}, K, rng=rng).values()
        assert pred.ok and pred.name == row["name"]
        got = np.concatenate([pred.R.reshape(-1), pred.t]).astype(np.float32)
        want = np.asarray([float(row[k]) for k in keys], dtype=np.float32)
        assert np.array_equal(got, want), (row["frame"], obj, got - want)


def test_predictor_batches_a_frame_seeds_its_sampling_and_reports_missing_poses(trained):
    ckpt, root = trained
    predictor = PosePredictor.from_checkpoint(ckpt)
    calls = []
    runner = predictor.runner
    predictor.runner = lambda *batch: calls.append(len(batch[3])) or runner(*batch)
    frame = (root / "config" / "test_data_list.txt").read_text().split()[0]
    rgb, depth, label, K = _frame(root, frame)
    ids = [int(i) for i in np.unique(label) if i]
    first = predictor(rgb, depth, label, K)  # a label image
    ok = [i for i in ids if first[i].ok]
    assert list(first) == ids and len(ok) >= 2
    assert calls == [len(ok)]  # one forward for the whole frame
    again = predictor(rgb, depth, {i: label == i for i in ids}, K)  # masks, the same frame
    for i in ok:
        assert np.array_equal(first[i].pose, again[i].pose)
        assert first[i].pose.shape == (4, 4) and np.allclose(first[i].pose[3], [0, 0, 0, 1])
        assert first[i].num_valid_points == int(((label == i) & (depth > 0)).sum())
    for i in ids:
        if not first[i].ok:
            assert first[i].pose is None and "mask pixels with depth" in first[i].reason
    # alone in its batch: the same inputs, so the same pose up to the kernels' float rounding
    by_name = predictor(rgb, depth, {first[ok[0]].name: label == ok[0]}, K)
    assert np.allclose(by_name[ok[0]].pose, first[ok[0]].pose, atol=1e-5)
    # an object with almost no depth under its mask: no pose, and why
    holed = depth.copy()
    holed[label == ok[0]] = 0
    pixels = np.flatnonzero(label.ravel() == ok[0])[:3]
    holed[pixels // label.shape[1], pixels % label.shape[1]] = 800
    out = predictor(rgb, holed, label, K)
    assert not out[ok[0]].ok and out[ok[0]].pose is None and out[ok[0]].R is None
    assert "3 mask pixels with depth" in out[ok[0]].reason
    assert out[ok[0]].to_dict()["skipped"] == out[ok[0]].reason
    assert all(out[i].ok for i in ok[1:])
    assert np.allclose(out[ok[-1]].pose, first[ok[-1]].pose, atol=1e-5)  # per-object sampling
    # metres as float give the same poses as millimetres as uint16 (to float32 rounding)
    metres = predictor(rgb, depth.astype(np.float32) / 1000.0, label, K)
    for i in ok:
        assert np.allclose(metres[i].pose, first[i].pose, atol=1e-5)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        (lambda f: {**f, "rgb": f["rgb"].astype(np.float32)}, "rgb must be .H, W, 3. uint8"),
        (lambda f: {**f, "depth": f["depth"][:-1]}, "depth must be .H, W."),
        (lambda f: {**f, "depth": f["depth"].astype(np.float32)}, "float depth must be in metres"),
        (
            lambda f: {**f, "depth": f["depth"] // 100},  # decimetres as uint16
            "uint16 depth is 1/depth_scale m",
        ),
        (lambda f: {**f, "depth": f["depth"].astype(np.int32)}, "depth must be uint16"),
        (lambda f: {**f, "K": f["K"][:2]}, "K must be a finite 3x3"),
        (lambda f: {**f, "K": f["K"] * np.diag([-1, 1, 1])}, "positive focal lengths"),
        (lambda f: {**f, "masks": {1: f["masks"][1][:-1]}}, r"masks\[1\] has shape"),
        (lambda f: {**f, "masks": {99: f["masks"][1]}}, "object id 99 is not one the model"),
        (lambda f: {**f, "masks": {"no such": f["masks"][1]}}, "unknown object name 'no such'"),
        (lambda f: {**f, "masks": f["label"].astype(np.float32)}, "label image must be an int"),
        (lambda f: {**f, "masks": [f["masks"][1]]}, "masks must be"),
    ],
)
def test_predictor_names_the_bad_argument(trained, change, message):
    ckpt, root = trained
    predictor = PosePredictor.from_checkpoint(ckpt)
    frame = (root / "config" / "test_data_list.txt").read_text().split()[0]
    rgb, depth, label, K = _frame(root, frame)
    obj = int(label.max())
    args = {"rgb": rgb, "depth": depth, "masks": {1: label == obj}, "K": K, "label": label}
    args = change(args)
    args.pop("label")
    with pytest.raises(PredictorError, match=message):
        predictor(**args)


def test_predictor_refuses_a_foreign_checkpoint(tmp_path):
    from dttd.checkpoint import CheckpointError

    path = tmp_path / "foreign.ckpt"
    import torch

    torch.save({"weights": torch.zeros(2)}, path)
    with pytest.raises(CheckpointError, match="not a Lightning checkpoint"):
        PosePredictor.from_checkpoint(path)


def test_predictor_overlay_matches_poses_json(trained, tmp_path):
    """frames_dir prediction is the predictor's: poses.json holds its poses."""
    from dttd.inference.frames import predict_frames

    ckpt, root = trained
    predictor = PosePredictor.from_checkpoint(ckpt)
    result = predict_frames(predictor, frames_dir=root, frames_list="config/test_data_list.txt",
                            output_dir=tmp_path, overlays=True)  # fmt: skip
    frame = next(iter(result["results"]))
    rgb, depth, label, K = _frame(root, frame)
    meta = json.loads((root / "data" / f"{frame}_meta.json").read_text())
    direct = predictor(rgb, depth, {int(i): label == int(i) for i in meta["objects"]}, K)
    for entry in result["results"][frame]:
        if "pose" in entry:
            assert np.array_equal(np.asarray(entry["pose"]), direct[entry["id"]].pose)
    overlay = cv2.imread(str(tmp_path / "overlays" / f"{frame.replace('/', '__')}.png"))
    assert overlay is not None and overlay.shape[:2] == rgb.shape[:2]
