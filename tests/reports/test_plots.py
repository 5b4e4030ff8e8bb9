"""The figure functions on hand-made inputs and a small random DTTDNet (no training)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from dttd.models import DTTDNet
from dttd.reports.plots import (
    accuracy_curves,
    attention_maps,
    capture_gff_tokens,
    first_principal_component,
    gff_token_histogram,
    robustness_plot,
    save_figure,
    shadow_band,
    shadow_plot,
)

TINY_NET = dict(num_points=16, rgb_base_width=4, psp_bins=[1, 2], psp_channels=8, up_channels=[8, 8, 8],
                d_rgb=8, point_widths=[8, 8], point_global_width=16, point_code_dim=8,
                decoder_widths=[16, 16], modality_d_model=8, modality_heads=2, modality_ffn=16,
                pointwise_d_model=16, pointwise_heads=2, pointwise_ffn=16, head_widths=[16, 8, 8])  # fmt: skip


def _batch(b=2, n=16, crop=32):
    return {"rgb": torch.randn(b, 3, crop, crop), "points": torch.randn(b, n, 3) * 0.05 + 0.5,
            "choose": torch.randint(0, crop * crop, (b, n)), "obj_id": torch.tensor([0, 1]),
            "frame": ["f0", "f1"]}  # fmt: skip


def test_shadow_band_bins_by_depth_add():
    depth = np.repeat([0.01, 0.1], 50)
    add = np.concatenate([np.linspace(0.0, 0.02, 50), np.linspace(0.1, 0.3, 50)])
    band = shadow_band(depth, add, num_bins=2)
    assert band["median"] == pytest.approx([0.01, 0.2])
    assert np.all(band["low"] <= band["median"]) and np.all(band["median"] <= band["high"])
    assert band["centre"][0] < band["centre"][1]
    assert shadow_band(np.array([np.nan, 0.0]), np.array([1.0, 1.0]))["centre"].size == 0


def test_first_principal_component_finds_the_dominant_direction(rng):
    direction = torch.tensor([0.6, 0.8, 0.0])
    scores = torch.from_numpy(rng.normal(size=(1, 500, 1))) * 5.0
    tokens = scores * direction + torch.from_numpy(rng.normal(size=(1, 500, 3))) * 0.01
    pc1 = first_principal_component(tokens)
    centred = scores.flatten().numpy() - scores.flatten().numpy().mean()
    assert abs(np.corrcoef(pc1, centred)[0, 1]) > 0.999
    assert np.allclose(pc1, first_principal_component(tokens))  # deterministic sign


def test_gff_hook_captures_the_modules_input_and_output():
    net = DTTDNet(num_classes=3, modality_layers=1, pointwise_layers=1, gff=True, **TINY_NET).eval()
    batch = _batch()
    before, after = capture_gff_tokens(net, batch)
    assert before.shape == after.shape == (2, 16, 8)
    with torch.no_grad():
        assert torch.allclose(net.gff(before), after, atol=1e-6)
    assert not net.gff._forward_hooks  # the hook is removed again
    without = DTTDNet(num_classes=3, modality_layers=1, pointwise_layers=1, gff=False, **TINY_NET)
    with pytest.raises(ValueError, match="no GFF module"):
        capture_gff_tokens(without, batch)


def test_every_figure_is_written_as_png_and_pdf(tmp_path, rng):
    net = DTTDNet(num_classes=3, modality_layers=1, pointwise_layers=1, gff=True, **TINY_NET).eval()
    batch = _batch()
    inst = {"add": rng.uniform(0.005, 0.2, 40), "adds": rng.uniform(0.001, 0.05, 40),
            "depth_add": rng.uniform(0.005, 0.5, 40)}  # fmt: skip
    inst["add"][0] = np.inf  # a failure stays in the curves' denominator
    figures = {
        "shadow": shadow_plot({"M8P4": inst, "M8P4 + GFF": inst}),
        "robustness": robustness_plot({"M8P4": [(0.01, 80.0, 1.0), (0.2, 60.0, None)]}),
        "curves": accuracy_curves({"M8P4": inst}),
        "histogram": gff_token_histogram(*capture_gff_tokens(net, batch)),
        "attention": attention_maps(net, batch),
    }
    for name, fig in figures.items():
        paths = save_figure(fig, tmp_path / name)
        assert [p.suffix for p in paths] == [".png", ".pdf"]
        assert all(p.stat().st_size > 1000 for p in paths), name
    assert len(figures["attention"].axes) == 4  # two stages, each with a colour bar
