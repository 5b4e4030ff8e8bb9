"""A broken BOP tree fails with a DatasetError that names the file (and what is wrong with it),
before any training step; nothing is skipped silently."""

from __future__ import annotations

import importlib.util
import json
import re
import shutil
import sys
from collections.abc import Callable
from pathlib import Path

import cv2
import numpy as np
import pytest
import trimesh

from dttd.data import DatasetError
from dttd.data.bop import BOPDataset

OPTIONS = {"num_points": 32, "crop_size": 32, "min_valid_pixels": 10, "index_cache": False}
SCENE = Path("test/000001")


def _fixtures():
    name = "dttd_bop_fixtures"
    if name not in sys.modules:  # --import-mode=importlib: no sibling imports
        path = Path(__file__).with_name("bop_fixtures.py")
        spec = importlib.util.spec_from_file_location(name, path)
        sys.modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[name])
    return sys.modules[name]


@pytest.fixture(scope="module")
def template(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("bop-template")
    _fixtures().write_bop_tree(root)
    return root


def _edit_json(path: Path, edit: Callable[[dict], None]) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


def _no_scene_camera(root: Path) -> tuple[Path, str]:
    path = root / SCENE / "scene_camera.json"
    path.unlink()
    return path, "scene_camera.json is missing"


def _no_depth(root: Path) -> tuple[Path, str]:
    path = root / SCENE / "depth" / "000007.png"
    path.unlink()
    return path, "depth image is missing"


def _no_image(root: Path) -> tuple[Path, str]:
    (root / SCENE / "rgb" / "000003.png").unlink()
    return root / SCENE / "rgb" / "000003.png", "image 3 is missing"


def _mask_of_another_size(root: Path) -> tuple[Path, str]:
    path = root / SCENE / "mask_visib" / "000007_000002.png"
    cv2.imwrite(str(path), np.full((48, 64), 255, np.uint8))
    return path, "mask is 48x64 but the depth"


def _object_without_model(root: Path) -> tuple[Path, str]:
    path = root / SCENE / "scene_gt.json"
    _edit_json(path, lambda gt: gt["3"][1].update(obj_id=3))
    return path, "image 3, annotation 1: object id 3 has no model"


def _depth_scale_zero(root: Path) -> tuple[Path, str]:
    path = root / SCENE / "scene_camera.json"
    _edit_json(path, lambda camera: camera["7"].update(depth_scale=0))
    return path, "image 7: 'depth_scale' must be a finite number > 0"


def _depth_scale_of_another_dataset(root: Path) -> tuple[Path, str]:
    # 1.0 for depth stored in tenths of a millimetre: every depth 10x too far
    _edit_json(root / SCENE / "scene_camera.json", lambda c: [e.update(depth_scale=1.0)
                                                              for e in c.values()])  # fmt: skip
    return root / SCENE / "depth" / "000003.png", "depth units look wrong"


def _model_missing(root: Path) -> tuple[Path, str]:
    path = root / "models" / "obj_000005.ply"
    path.unlink()
    return path, "model of object 5"


def _model_in_metres(root: Path) -> tuple[Path, str]:
    path = root / "models" / "obj_000002.ply"
    mesh = trimesh.load(path, process=False)
    mesh.apply_scale(0.001)
    mesh.export(path)
    return path, "BOP models must be in millimetres"


def _no_models_info(root: Path) -> tuple[Path, str]:
    path = root / "models" / "models_info.json"
    path.unlink()
    return path, "models_info.json is missing"


def _gt_info_out_of_step(root: Path) -> tuple[Path, str]:
    path = root / SCENE / "scene_gt_info.json"
    _edit_json(path, lambda info: info["7"].pop())
    return path, "image 7 has 2 entries but scene_gt.json has 3"


def _pose_not_a_rotation(root: Path) -> tuple[Path, str]:
    path = root / SCENE / "scene_gt.json"
    _edit_json(path, lambda gt: gt["3"][0].update(cam_R_m2c=[2, 0, 0, 0, 1, 0, 0, 0, 1]))
    return path, "image 3, annotation 0: pose is not a rotation"


def _symmetry_of_no_finite_order(root: Path) -> tuple[Path, str]:
    path = root / "models" / "models_info.json"
    one_radian_about_z = [
        0.540302,
        -0.841471,
        0,
        0,
        0.841471,
        0.540302,
        0,
        0,
        0,
        0,
        1,
        0,
        0,
        0,
        0,
        1,
    ]
    _edit_json(path, lambda info: info["1"].update(symmetries_discrete=[one_radian_about_z]))
    return path, "(object 1): symmetries_discrete do not form a finite set"


CASES = [_no_scene_camera, _no_depth, _no_image, _mask_of_another_size, _object_without_model,
         _depth_scale_zero, _depth_scale_of_another_dataset, _model_missing, _model_in_metres,
         _no_models_info, _gt_info_out_of_step, _pose_not_a_rotation,
         _symmetry_of_no_finite_order]  # fmt: skip


@pytest.mark.parametrize("fault", CASES, ids=[f.__name__.lstrip("_") for f in CASES])
def test_a_broken_file_is_named(fault, template, tmp_path):
    root = tmp_path / "bop"
    shutil.copytree(template, root)
    path, problem = fault(root)
    with pytest.raises(DatasetError, match=re.escape(str(path)) + r".*" + re.escape(problem)):
        BOPDataset(root, "test", **OPTIONS)


def _targets_of_another_split(root: Path) -> tuple[Path, str]:
    path = root / "test_targets_bop19.json"
    _edit_json_list(path, lambda t: t.append({"im_id": 0, "inst_count": 1, "obj_id": 1,
                                              "scene_id": 9}))  # fmt: skip
    return path, "lists scene 9"


def _targets_asking_too_much(root: Path) -> tuple[Path, str]:
    path = root / "test_targets_bop19.json"
    _edit_json_list(path, lambda t: [e.update(inst_count=3) for e in t if e["im_id"] == 7])
    return path, "asks for 3 instance(s) of object 1 in scene 1 image 7"


def _targets_naming_an_unannotated_image(root: Path) -> tuple[Path, str]:
    path = root / "test_targets_bop19.json"
    _edit_json_list(path, lambda t: t.append({"im_id": 5, "inst_count": 1, "obj_id": 1,
                                              "scene_id": 1}))  # fmt: skip
    return path, "lists image 5 of scene 1"


def _edit_json_list(path: Path, edit: Callable[[list], None]) -> None:
    data = json.loads(path.read_text())
    edit(data)
    path.write_text(json.dumps(data))


TARGET_CASES = [_targets_of_another_split, _targets_asking_too_much,
                _targets_naming_an_unannotated_image]  # fmt: skip


@pytest.mark.parametrize("fault", TARGET_CASES, ids=[f.__name__.lstrip("_") for f in TARGET_CASES])
def test_a_broken_targets_file_is_named(fault, template, tmp_path):
    root = tmp_path / "bop"
    shutil.copytree(template, root)
    path, problem = fault(root)
    with pytest.raises(DatasetError, match=re.escape(str(path)) + r".*" + re.escape(problem)):
        BOPDataset(root, "test", targets_file="auto", **OPTIONS)


def test_a_missing_targets_file_given_by_name_is_an_error(template):
    with pytest.raises(DatasetError, match=r"nope.json: targets file is missing"):
        BOPDataset(template, "test", targets_file="nope.json", **OPTIONS)
