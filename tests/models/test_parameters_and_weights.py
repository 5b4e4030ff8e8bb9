"""Parameter counts against the official release, and ImageNet weights from a local file."""

from __future__ import annotations

import pytest
import torch

from dttd.models import DTTDNet, load_imagenet_weights
from dttd.models.fusion import EncoderLayer
from dttd.models.gff import GlobalFilter
from dttd.models.rgb_encoder import ResNet18
from dttd.models.summary import OFFICIAL_M8P4, OFFICIAL_M8P4_GFF, PSP_CLASSIFIER, parameter_table


def _count(module) -> int:
    return sum(p.numel() for p in module.parameters())


def test_part_counts_match_the_official_exactly():
    assert _count(GlobalFilter(1000, 256)) == 257_024
    assert _count(EncoderLayer(256, 4, 512)) == 527_104  # one modality layer
    assert _count(EncoderLayer(512, 8, 512)) == 1_577_984  # one point-wise layer


@pytest.mark.parametrize(("gff", "official"), [(False, OFFICIAL_M8P4), (True, OFFICIAL_M8P4_GFF)])
def test_m8p4_totals(gff, official):
    net = DTTDNet(20, num_points=1000, modality_layers=8, pointwise_layers=4, gff=gff)
    assert abs(_count(net) - official) / official < 0.01
    # The official structure (ResNet without BatchNorm) plus its unused PSP classifier: exact.
    bare = DTTDNet(
        20, num_points=1000, modality_layers=8, pointwise_layers=4, gff=gff, rgb_batch_norm=False
    )
    assert _count(bare) + PSP_CLASSIFIER == official
    table = dict(parameter_table(net))
    assert table["total"] == _count(net)
    assert sum(v for k, v in table.items() if k != "total") == _count(net)


def test_resnet_keys_are_torchvision_names():
    keys = set(ResNet18().state_dict())
    for k in ("conv1.weight", "bn1.running_mean", "layer1.0.conv1.weight", "layer2.0.downsample.0.weight",
              "layer2.0.downsample.1.weight", "layer4.1.bn2.bias"):  # fmt: skip
        assert k in keys
    assert not any(k.startswith("fc.") for k in keys)


def test_resnet_output_stride_8():
    assert ResNet18(base_width=8)(torch.randn(1, 3, 64, 64)).shape == (1, 64, 8, 8)


def test_imagenet_weights_round_trip(tmp_path):
    src = ResNet18(base_width=16)
    state = dict(src.state_dict())
    state["fc.weight"], state["fc.bias"] = torch.zeros(1000, 128), torch.zeros(1000)  # ignored
    path = tmp_path / "resnet18.pth"
    torch.save(state, path)
    dst = ResNet18(base_width=16)
    load_imagenet_weights(dst, path)
    for k, v in src.state_dict().items():
        torch.testing.assert_close(dst.state_dict()[k], v)
    bare = ResNet18(base_width=16, batch_norm=False)  # official structure: BN entries dropped
    load_imagenet_weights(bare, path)
    torch.testing.assert_close(bare.conv1.weight, src.conv1.weight)


def test_imagenet_weights_clear_errors(tmp_path):
    with pytest.raises(FileNotFoundError, match="nothing is downloaded"):
        load_imagenet_weights(ResNet18(16), tmp_path / "missing.pth")
    path = tmp_path / "w16.pth"
    torch.save(ResNet18(base_width=16).state_dict(), path)
    with pytest.raises(ValueError, match="base_width=64"):
        load_imagenet_weights(ResNet18(base_width=8), path)
    torch.save({"conv1.weight": torch.zeros(1)}, path)
    with pytest.raises(ValueError, match="missing"):
        load_imagenet_weights(ResNet18(16), path)
