"""Shared per-instance logic: crop rule, choose mapping, sampling, colour, depth-ADD, checks."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from dttd.data.checks import (
    DatasetError,
    check_depth_units,
    check_pose,
    file_looks_complete,
    load_points_xyz,
    read_image,
)
from dttd.data.transforms import (
    IMAGENET_MEAN,
    IMAGENET_STD,
    CropData,
    choose_in_resized,
    color_jitter,
    crop_box,
    depth_add,
    mask_bbox,
    normalize_rgb,
    sample_points,
    subset_model_points,
)


@settings(max_examples=200, deadline=None)
@given(
    H=st.integers(40, 500),
    W=st.integers(40, 700),
    data=st.data(),
)
def test_crop_box_rule(H, W, data):
    r0 = data.draw(st.integers(0, H - 1))
    r1 = data.draw(st.integers(r0 + 1, H))
    c0 = data.draw(st.integers(0, W - 1))
    c1 = data.draw(st.integers(c0 + 1, W))
    b = crop_box((r0, r1, c0, c1), H, W)
    # inside the image, contains the box
    assert 0 <= b[0] <= r0 and r1 <= b[1] <= H and 0 <= b[2] <= c0 and c1 <= b[3] <= W
    for lo, hi, size, n in ((b[0], b[1], H, r1 - r0), (b[2], b[3], W, c1 - c0)):
        extent = hi - lo
        if extent < size:  # not clipped: a multiple of 40, the smallest one covering the box
            assert extent % 40 == 0 and extent - 40 < n <= extent
        else:
            assert (lo, hi) == (0, size)


def test_crop_box_centres_and_shifts_at_border():
    # 50 px tall box in the middle -> 80 px, centred
    assert crop_box((100, 150, 100, 140), 480, 640) == (85, 165, 100, 140)
    # box at the top-left corner: shifted inside, size kept
    assert crop_box((0, 50, 0, 30), 480, 640) == (0, 80, 0, 40)
    # box at the bottom-right corner
    assert crop_box((450, 480, 630, 640), 480, 640) == (440, 480, 600, 640)


def test_mask_bbox_exclusive():
    m = np.zeros((10, 12), bool)
    m[2:5, 3:9] = True
    assert mask_bbox(m) == (2, 5, 3, 9)
    with pytest.raises(ValueError):
        mask_bbox(np.zeros((3, 3), bool))


def test_choose_mapping_halves_and_identity():
    r, c = np.mgrid[0:8, 0:8]
    r, c = r.ravel(), c.ravel()
    assert np.array_equal(choose_in_resized(r, c, (8, 8), 8), r * 8 + c)
    assert np.array_equal(choose_in_resized(r, c, (8, 8), 4), (r // 2) * 4 + c // 2)
    # non-square crop to square: always in range, monotone in rows and columns
    ch = choose_in_resized(r, c, (8, 3 * 8), 5)
    assert ch.min() >= 0 and ch.max() < 25


def test_choose_matches_cv2_resize_on_block_image():
    # A crop made of constant 4x4 blocks: resizing 4x down keeps one value per block, and
    # choose of any pixel of a block must land on that block's resized pixel.
    blocks = np.arange(36, dtype=np.uint8).reshape(6, 6) * 7
    crop = np.kron(blocks, np.ones((4, 4), np.uint8))
    small = cv2.resize(np.dstack([crop] * 3), (6, 6), interpolation=cv2.INTER_LINEAR)[..., 0]
    r, c = np.mgrid[0:24, 0:24]
    ch = choose_in_resized(r.ravel(), c.ravel(), (24, 24), 6)
    assert np.array_equal(small.ravel()[ch], crop.ravel())


def _crop(valid_pixels: int, h=20, w=30) -> CropData:
    mask = np.zeros((h, w), bool)
    mask.ravel()[:valid_pixels] = True
    depth = np.where(mask, 0.5, 0.0).astype(np.float32)
    depth.ravel()[0] = 0.0  # one masked pixel without depth: never sampled
    return CropData(np.zeros((h, w, 3), np.uint8), depth, mask, (10, 10 + h, 20, 20 + w))


def test_sample_points_with_and_without_replacement(rng):
    K = np.array([[100.0, 0, 50], [0, 100.0, 40], [0, 0, 1]])
    pts, rows, cols = sample_points(_crop(11), K, 50, rng)  # 10 valid pixels < 50
    assert pts.shape == (50, 3) and pts.dtype == np.float32
    assert len({(a, b) for a, b in zip(rows, cols)}) <= 10
    assert not np.any((rows == 0) & (cols == 0))  # the pixel without depth
    pts, rows, cols = sample_points(_crop(400), K, 50, rng)
    assert len({(a, b) for a, b in zip(rows, cols)}) == 50  # enough: no repeats
    # full-resolution back-projection: crop offset (10, 20) added before K
    np.testing.assert_allclose(pts[:, 0], (cols + 20 - 50) * 0.5 / 100, atol=1e-6)
    np.testing.assert_allclose(pts[:, 1], (rows + 10 - 40) * 0.5 / 100, atol=1e-6)
    with pytest.raises(ValueError):
        sample_points(_crop(1), K, 5, rng)


def test_subset_model_points_fixed_and_padded():
    pts = np.arange(30, dtype=np.float32).reshape(10, 3)
    a, b = subset_model_points(pts, 4, 7), subset_model_points(pts, 4, 7)
    assert np.array_equal(a, b) and len(np.unique(a[:, 0])) == 4
    assert subset_model_points(pts, 25, 7).shape == (25, 3)


def test_depth_add_definition():
    d = np.array([[1.0, 2.0], [0.0, 3.0]])
    ref = np.array([[1.5, 2.0], [1.0, 0.0]])
    mask = np.ones((2, 2), bool)
    assert depth_add(d, ref, mask) == pytest.approx(0.25)  # only the two pixels with both > 0
    assert np.isnan(depth_add(d, ref, np.zeros((2, 2), bool)))


def test_normalize_rgb_imagenet():
    img = np.full((4, 4, 3), 255, np.uint8)
    x = normalize_rgb(img)
    assert x.shape == (3, 4, 4) and x.dtype == np.float32
    np.testing.assert_allclose(x[:, 0, 0], (1 - IMAGENET_MEAN) / IMAGENET_STD, rtol=1e-6)


def test_color_jitter(rng):
    img = rng.integers(0, 255, (16, 16, 3), dtype=np.uint8)
    assert np.array_equal(color_jitter(img, rng, 0, 0, 0, 0), img)
    a = color_jitter(img, np.random.default_rng(1))
    b = color_jitter(img, np.random.default_rng(1))
    c = color_jitter(img, np.random.default_rng(2))
    assert a.dtype == np.uint8 and a.shape == img.shape
    assert np.array_equal(a, b) and not np.array_equal(a, c)
    # brightness alone scales every channel by one factor in [0.8, 1.2]
    grey = np.full((4, 4, 3), 100, np.uint8)
    out = color_jitter(grey, rng, 0.2, 0, 0, 0)
    assert 80 <= out[0, 0, 0] <= 120 and np.all(out == out[0, 0, 0])
    # hue alone keeps a grey image grey, and shifts a red one while keeping it saturated
    assert np.array_equal(color_jitter(grey, rng, 0, 0, 0, 0.05), grey)
    red = np.zeros((4, 4, 3), np.uint8)
    red[..., 0] = 200
    shifted = color_jitter(red, np.random.default_rng(3), 0, 0, 0, 0.05)
    assert not np.array_equal(shifted, red) and shifted[0, 0].max() >= 195


def test_read_image_errors(tmp_path):
    ok = tmp_path / "a.png"
    cv2.imwrite(str(ok), np.zeros((8, 8), np.uint16))
    assert read_image(ok, dtype=np.uint16, channels=1).shape == (8, 8)
    with pytest.raises(DatasetError, match=r"missing"):
        read_image(tmp_path / "nope.png")
    bad = tmp_path / "b.png"
    bad.write_bytes(ok.read_bytes()[:20])
    with pytest.raises(DatasetError, match=r"b\.png.*truncated"):
        read_image(bad)
    with pytest.raises(DatasetError, match=r"uint8"):
        read_image(ok, dtype=np.uint8)
    with pytest.raises(DatasetError, match=r"colour"):
        read_image(ok, channels=3)
    with pytest.raises(DatasetError, match=r"truncated"):
        file_looks_complete(bad)
    file_looks_complete(ok)


def test_load_points_xyz(tmp_path):
    p = tmp_path / "points.xyz"
    p.write_text("0 0 0\n1 2 3")  # no trailing newline
    assert load_points_xyz(p).shape == (2, 3)
    p.write_text("0 0\n1 2\n")
    with pytest.raises(DatasetError, match=r"points.xyz"):
        load_points_xyz(p)
    with pytest.raises(DatasetError, match=r"missing"):
        load_points_xyz(tmp_path / "x.xyz")


def test_pose_and_depth_unit_checks():
    check_pose(np.eye(3), np.zeros(3), "f")
    with pytest.raises(DatasetError, match=r"meta.json: pose is not a rotation"):
        check_pose(2 * np.eye(3), np.zeros(3), "meta.json")
    depth = np.full((4, 4), 0.6, np.float32)
    mask = np.ones((4, 4), bool)
    check_depth_units(depth, mask, 0.55, "d.png")
    with pytest.raises(DatasetError, match=r"d.png: depth units"):
        check_depth_units(depth * 1000, mask, 0.55, "d.png")
    with pytest.raises(DatasetError, match=r"depth units"):
        check_depth_units(depth / 1000, mask, 0.55, "d.png")
