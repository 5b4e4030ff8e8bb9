"""src/eval.py on frames without ground truth: predicted poses (JSON) and overlay images."""

from __future__ import annotations

import json
import shutil

import cv2
import numpy as np

from dttd.jobs.run import evaluate, train

from .conftest import main_dataset_root


def _unlabeled_copy(dataset_root, target):
    """The tiny test frames with the poses removed from every meta file."""
    frames = (dataset_root / "config" / "test_data_list.txt").read_text().split()
    for sub in ("objects", "config"):
        shutil.copytree(dataset_root / sub, target / sub)
    for frame in frames:
        src = dataset_root / "data" / frame
        dst = target / "data" / frame
        dst.parent.mkdir(parents=True, exist_ok=True)
        for suffix in ("_color.jpg", "_depth.png", "_label.png"):
            shutil.copy(f"{src}{suffix}", f"{dst}{suffix}")
        meta = json.loads(open(f"{src}_meta.json").read())
        meta.pop("object_poses")
        open(f"{dst}_meta.json", "w").write(json.dumps(meta))
    return frames


def test_eval_on_unlabeled_frames_writes_poses_and_overlays(tiny_cfg, tiny_data_dir, tmp_path):
    run = train(tiny_cfg("test=false", output_dir=tmp_path / "run"))
    dataset_root = main_dataset_root(tiny_data_dir)
    frames = _unlabeled_copy(dataset_root, tmp_path / "unlabeled")
    ev = evaluate(
        tiny_cfg(
            f"ckpt_path={run['last_ckpt']}",
            f"frames_dir={tmp_path / 'unlabeled'}",
            name="eval",
            output_dir=tmp_path / "ev",
        )
    )
    poses = json.loads((tmp_path / "ev" / "predictions" / "poses.json").read_text())
    assert sorted(poses) == sorted(frames) and ev["predictions"]["frames"] == len(frames)
    predicted = [o for objs in poses.values() for o in objs if "pose" in o]
    assert predicted, poses
    for obj in predicted:
        R = np.asarray(obj["R"])
        assert np.allclose(R @ R.T, np.eye(3), atol=1e-4) and np.linalg.det(R) > 0
        assert np.asarray(obj["pose"]).shape == (4, 4) and 0 < obj["confidence"] <= 1
    overlays = sorted((tmp_path / "ev" / "predictions" / "overlays").glob("*.png"))
    assert len(overlays) == len(frames)
    image = cv2.imread(str(overlays[0]))
    original = cv2.imread(str(tmp_path / "unlabeled" / "data" / f"{frames[0]}_color.jpg"))
    assert image.shape == original.shape and not np.array_equal(image, original)
