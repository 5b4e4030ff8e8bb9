"""iPhone-LiDAR noise model: strength 0 is clean, errors grow with strength, sit at edges and on
thin objects, and the confidence map tracks them."""

from __future__ import annotations

import csv
import dataclasses
import itertools
from pathlib import Path

import cv2
import numpy as np
import pytest

from dttd.data.synthetic import LidarNoiseConfig, SyntheticConfig, apply_lidar_noise, depth_add
from dttd.data.synthetic.render import (
    Background,
    Scene,
    camera_intrinsics,
    render_scene,
    sample_scene,
)
from dttd.geometry import pose_matrix_np
from dttd.reports.calibrate import FAMILIES, calibration_table

SIZE = (320, 240)
BOX, MARKER = 1, 10


@pytest.fixture(scope="module")
def box_and_marker():
    """A box and an upright marker 0.6 m away, a wall 1.5 m away: one rendered frame."""
    K = camera_intrinsics(*SIZE)
    upright = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # marker axis along image rows
    facing = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])  # box's large face to the camera
    wall = Background(np.array([0, 0, 1.5]), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]),
                      (3.0, 3.0), np.array([[120.0, 110, 100], [90, 90, 90]]), "plain", 0.3)  # fmt: skip
    scene = Scene(
        poses={BOX: pose_matrix_np(facing, np.array([-0.08, 0.0, 0.6])),
               MARKER: pose_matrix_np(upright, np.array([0.08, 0.0, 0.6]))},
        backgrounds=[wall], light_dir=np.array([0.0, -0.5, -1.0]) / np.sqrt(1.25),
        light_color=np.ones(3), ambient=0.4,
    )  # fmt: skip
    r = render_scene(scene, K, SIZE, np.random.default_rng(0), image_noise_std=0.0)
    assert {BOX, MARKER} <= set(np.unique(r.label).tolist())
    return r


def noisy(r, seed: int, **kw):
    cfg = LidarNoiseConfig(**kw)
    rng = np.random.default_rng(seed)
    return apply_lidar_noise(r.depth, cfg, rng, albedo=r.albedo, cos_incidence=r.cos_incidence)


def test_depth_add_definition():
    clean = np.array([[1.0, 1.0], [2.0, 0.0]])
    meas = np.array([[1.5, 0.0], [1.0, 3.0]])
    mask = np.array([[True, True], [True, True]])
    # Pixels with a zero in either depth are skipped: |1.5-1| and |1-2| remain.
    assert depth_add(meas, clean, mask) == pytest.approx(0.75)
    assert depth_add(meas, clean, np.array([[False, True], [False, False]])) != depth_add(
        meas, clean, mask
    )
    assert np.isnan(depth_add(meas, clean, np.zeros((2, 2), bool)))


def test_strength_zero_is_the_clean_depth(box_and_marker):
    r = box_and_marker
    out = noisy(r, 1, strength=0.0)
    assert np.array_equal(out.depth, r.depth)
    assert not out.corrupted.any()


def test_depth_add_grows_monotonically_with_strength():
    K = camera_intrinsics(*SIZE)
    frames = []
    for i in range(3):
        rng = np.random.default_rng([7, i])
        frames.append(render_scene(sample_scene(rng, K, SIZE, [1, 2, 4, 10, 14], (3, 5)), K,
                                   SIZE, rng))  # fmt: skip
    means = []
    for s in [0.0, 0.05, 0.2, 0.5, 1.0, 2.0]:
        values = []
        for i, r in enumerate(frames):
            out = noisy(r, i, strength=s)
            values += [depth_add(out.depth, r.depth, r.label == k) for k in np.unique(r.label)[1:]]
        means.append(np.nanmean(values))
    assert means[0] < 1e-9
    assert all(b > a for a, b in itertools.pairwise(means)), means
    assert means[1] < 0.03 and 0.1 < means[4] < 0.5, means  # YCB-like .. DTTD-Mobile-like


def test_thin_marker_error_exceeds_box_error(box_and_marker):
    r = box_and_marker
    box, marker = [], []
    for seed in range(4):
        out = noisy(r, seed, strength=1.0)
        box.append(depth_add(out.depth, r.depth, r.label == BOX))
        marker.append(depth_add(out.depth, r.depth, r.label == MARKER))
    assert np.mean(marker) > 3 * np.mean(box)
    assert np.mean(marker) > 0.3  # mostly lost: most pixels carry the wall, 0.9 m behind


def test_edge_pixels_carry_more_error_than_interior(box_and_marker):
    r = box_and_marker
    mask = (r.label == BOX).astype(np.uint8)
    interior = cv2.erode(mask, np.ones((9, 9), np.uint8)).astype(bool)
    edge = mask.astype(bool) & ~interior
    err_edge, err_inner = [], []
    for seed in range(4):
        out = noisy(r, seed, strength=1.0)
        both = (out.depth > 0) & (r.depth > 0)
        err = np.abs(out.depth - r.depth)
        err_edge.append(err[edge & both].mean())
        err_inner.append(err[interior & both].mean())
    assert np.mean(err_edge) > 5 * np.mean(err_inner)
    # Edge errors are one-sided: the background is farther, so bled depth is too large.
    out = noisy(r, 0, strength=1.0)
    big = edge & (out.depth > 0) & (np.abs(out.depth - r.depth) > 0.1)
    assert big.any() and (out.depth[big] > r.depth[big]).all()


def test_confidence_is_lower_where_error_is_large(box_and_marker):
    r = box_and_marker
    by_level = {0: [], 1: [], 2: []}
    for seed in range(4):
        out = noisy(r, seed, strength=1.0)
        both = (out.depth > 0) & (r.depth > 0) & (r.label > 0)
        err = np.abs(out.depth - r.depth)
        for level in by_level:
            by_level[level].append(err[both & (out.confidence == level)])
    mean = {k: np.concatenate(v).mean() for k, v in by_level.items()}
    assert mean[0] > mean[1] > mean[2], mean
    assert out.confidence.dtype == np.uint8 and out.confidence.max() == 2


def test_gaussian_part_alone_grows_with_distance():
    flat_near, flat_far = np.full((120, 160), 0.5, np.float32), np.full((120, 160), 2.0, np.float32)
    only_noise = dict(low_res=False, misalignment_px=0, edge_bleed_px=0, thin_px=0, hole_prob=0,
                      hole_edge_prob=0, hole_dark_prob=0, hole_grazing_prob=0)  # fmt: skip
    cfg = LidarNoiseConfig(strength=1.0, **only_noise)
    near = apply_lidar_noise(flat_near, cfg, np.random.default_rng(0)).depth - flat_near
    far = apply_lidar_noise(flat_far, cfg, np.random.default_rng(0)).depth - flat_far
    expected = cfg.noise_std_m * np.array([0.5, 2.0]) ** cfg.noise_depth_power
    assert near.std() == pytest.approx(expected[0], rel=0.05)
    assert far.std() == pytest.approx(expected[1], rel=0.05)
    # Disabled parts stay off: no holes, every pixel kept.
    assert (apply_lidar_noise(flat_far, cfg, np.random.default_rng(0)).depth > 0).all()


def test_holes_prefer_dark_and_grazing_surfaces():
    depth = np.full((192, 256), 1.0, np.float32)
    albedo = np.ones_like(depth)
    albedo[:, :128] = 0.05
    cos = np.ones_like(depth)
    cos[:96] = 0.1
    out = apply_lidar_noise(depth, LidarNoiseConfig(strength=1.0), np.random.default_rng(0),
                            albedo=albedo, cos_incidence=cos)  # fmt: skip
    holes = out.depth == 0
    assert holes[96:, :128].mean() > 2 * holes[96:, 128:].mean()  # dark vs bright
    assert holes[:96, 128:].mean() > 2 * holes[96:, 128:].mean()  # grazing vs frontal


def test_low_resolution_blocks_and_misalignment(box_and_marker):
    r = box_and_marker
    only_lowres = dict(edge_bleed_px=0, thin_px=0, noise_std_m=0, hole_prob=0, hole_edge_prob=0,
                       hole_dark_prob=0, hole_grazing_prob=0)  # fmt: skip
    aligned = noisy(r, 0, strength=1.0, misalignment_px=0.0, **only_lowres).depth
    # 320 px -> 256 LiDAR px: the image holds at most 256 distinct columns of depth values.
    distinct_cols = 1 + np.count_nonzero(np.any(np.diff(aligned, axis=1) != 0, axis=0))
    assert distinct_cols <= 256
    # Every value is a clean value sampled somewhere (nearest neighbour, no interpolation).
    assert np.isin(aligned, r.depth).all()
    shifted = [noisy(r, s, strength=1.0, **only_lowres).depth for s in range(3)]
    assert any(not np.array_equal(a, aligned) for a in shifted)


def test_each_part_can_be_disabled_independently(box_and_marker):
    r = box_and_marker
    full = LidarNoiseConfig(strength=1.0)
    base = depth_add(noisy(r, 0, **dataclasses.asdict(full)).depth, r.depth, r.label > 0)
    for part in ("edge_bleed_px", "thin_px"):
        off = dataclasses.replace(full, **{part: 0.0})
        value = depth_add(noisy(r, 0, **dataclasses.asdict(off)).depth, r.depth, r.label > 0)
        assert value < base, part


@pytest.mark.slow
def test_calibration_spans_ycb_to_dttd_mobile():
    table = calibration_table([0.025, 1.0, 2.0], SyntheticConfig(width=640, height=480),
                              num_frames=16)  # fmt: skip
    assert table[0.025]["all"] < 0.012  # YCB-Video: 0.009 m
    assert 0.18 < table[1.0]["all"] < 0.32  # DTTD-Mobile: 0.239 m
    assert 0.3 < table[1.0]["marker"] < 0.8  # DTTD-Mobile markers: 0.37-0.77 m
    assert table[2.0]["all"] > table[1.0]["all"]


def test_tabletop_scenes_carry_less_depth_error_than_the_mix():
    # On a table the background behind an object's edges is the table itself, centimetres away.
    mix = calibration_table([1.0], SyntheticConfig(), num_frames=6)[1.0]
    tabletop_cfg = SyntheticConfig(table_probability=1.0, resting_pose="upright")
    tabletop = calibration_table([1.0], tabletop_cfg, num_frames=6)[1.0]
    assert tabletop["all"] < 0.5 * mix["all"]
    assert tabletop["marker"] < 0.2 * mix["marker"]


@pytest.fixture(scope="module")
def dttd_like_calibration():
    """data=synthetic_tabletop_dttd at strengths 0.03, 1 and 1.5: 120 scenes (the mean over
    instances of a heavy-tailed error needs that many to sit within +-0.02 m)."""
    from dttd.reports.calibrate import synthetic_config_of

    cfg = synthetic_config_of("synthetic_tabletop_dttd")
    return calibration_table([0.03, 1.0, 1.5], cfg, num_frames=120)


@pytest.mark.slow
def test_dttd_like_tabletop_scenes_reach_dttd_mobiles_depth_error(dttd_like_calibration):
    """The DTTD-like setting (data=synthetic_tabletop_dttd, strength 1): mean depth-ADD
    0.239 m +- 0.03 as on DTTD-Mobile, markers worst and within the paper's 0.37-0.77 m,
    YCB-like at strength 0.03 and growing beyond 1 (the robustness sweep's span)."""
    table = dttd_like_calibration
    at_one = table[1.0]
    assert 0.209 <= at_one["all"] <= 0.269, at_one["all"]
    assert at_one["marker"] >= 0.3 and at_one["marker"] == max(at_one[f] for f in FAMILIES)
    assert table[0.03]["all"] < 0.015
    assert table[1.5]["all"] > at_one["all"]


def test_dttd_like_layout_is_what_raises_the_tabletop_error():
    """Same objects and noise settings: the DTTD-like layout (low views, a table ending behind
    the objects, standing markers) carries several times the tabletop default's error."""
    from dttd.reports.calibrate import synthetic_config_of

    dttd_like = synthetic_config_of("synthetic_tabletop_dttd")
    tabletop = dataclasses.replace(
        dttd_like, camera_elevation_deg=(25.0, 65.0), table_back_margin_m=None,
        marker_standing_probability=0.0,
    )  # fmt: skip
    a = calibration_table([1.0], dttd_like, num_frames=12)[1.0]
    b = calibration_table([1.0], tabletop, num_frames=12)[1.0]
    assert a["all"] > 2.0 * b["all"] and a["marker"] > 4.0 * b["marker"]


def test_specular_surfaces_drop_out_where_they_are_oblique(box_and_marker):
    r = box_and_marker
    gloss = np.where(r.label == MARKER, 1.0, 0.0).astype(np.float32)
    oblique = np.full_like(r.cos_incidence, 0.2)
    kw = dict(strength=1.0, hole_prob=0.0, hole_edge_prob=0.0, hole_dark_prob=0.0,
              hole_grazing_prob=0.0, edge_bleed_px=0.0, thin_px=0.0)  # fmt: skip

    def holes(prob: float, label: int) -> float:
        cfg = LidarNoiseConfig(hole_specular_prob=prob, **kw)
        out = apply_lidar_noise(r.depth, cfg, np.random.default_rng(0), albedo=r.albedo,
                                cos_incidence=oblique, gloss=gloss)  # fmt: skip
        return float(((out.depth == 0) & (r.label == label)).mean() / (r.label == label).mean())

    assert holes(0.0, MARKER) == 0.0
    assert holes(0.5, MARKER) == pytest.approx(0.4, abs=0.15)  # 0.5 x gloss 1 x (1 - 0.2)
    assert holes(0.5, BOX) == 0.0  # matte


def test_depth_add_agrees_with_the_loaders(box_and_marker):
    transforms = pytest.importorskip("dttd.data.transforms")
    r = box_and_marker
    out = noisy(r, 0, strength=1.0)
    for k in (BOX, MARKER):
        ours = depth_add(out.depth, r.depth, r.label == k)
        assert transforms.depth_add(out.depth, r.depth, r.label == k) == pytest.approx(ours)


def test_calibration_cli_writes_table_csv_and_figure(tmp_path, capsys):
    from dttd.reports.calibrate import main

    out = tmp_path / "cal"
    main(["--data", "synthetic_tabletop", "--frames", "2", "--strengths", "0,1",
          "--out", str(out), "data.synthetic.seed=3"])  # fmt: skip
    text = capsys.readouterr().out
    assert "| strength | instances |" in text and "mean over instances" in text
    md = (tmp_path / "cal.md").read_text()
    assert md.startswith("# Depth-ADD calibration of `data=synthetic_tabletop`")
    assert "data.synthetic.seed=3" in md  # the command that made it
    rows = list(csv.DictReader((tmp_path / "cal.csv").open()))
    zero = [r for r in rows if r["strength"] == "0" and r["key"] == "all"]
    assert zero and float(zero[0]["mean_depth_add_m"]) == 0.0  # strength 0: the clean depth
    assert (tmp_path / "cal.png").stat().st_size > 10_000
    with pytest.raises(SystemExit):
        main(["--strengths", "1", "--figure-strength", "2"])
    with pytest.raises(ValueError, match="not a synthetic data config"):
        main(["--data", "dttd_mobile", "--frames", "1", "--strengths", "1"])


def test_committed_calibration_snapshot_meets_the_dttd_like_targets():
    """docs/results/cpu/noise_calibration.csv (written by the CLI): at strength 1 the mean
    depth-ADD is DTTD-Mobile's 0.239 m +- 0.03 and the markers are the worst family."""
    path = Path(__file__).resolve().parents[2] / "docs/results/cpu/noise_calibration.csv"
    rows = {(r["strength"], r["key"]): float(r["mean_depth_add_m"])
            for r in csv.DictReader(path.open())}  # fmt: skip
    assert abs(rows[("1", "all")] - 0.239) <= 0.03
    assert rows[("1", "marker")] >= 0.3
    assert rows[("1", "marker")] == max(rows[("1", f)] for f in FAMILIES)
    strengths = sorted({float(s) for s, _ in rows})
    levels = [rows[(f"{s:g}", "all")] for s in strengths]
    assert levels == sorted(levels) and levels[0] < 0.015 and levels[-1] >= 0.35
