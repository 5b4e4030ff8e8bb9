import torch

from dttd.models import DTTDNet
from dttd.models.fusion import EncoderLayer


def test_attention_dropout_defaults_to_dropout_and_can_be_separated():
    same = EncoderLayer(16, 2, 32, dropout=0.1)
    assert same.self_attn.dropout == 0.1 and same.dropout == 0.1
    split = EncoderLayer(16, 2, 32, dropout=0.1, attention_dropout=0.0)
    assert split.self_attn.dropout == 0.0 and split.dropout == 0.1


def test_zero_attention_dropout_makes_train_mode_attention_deterministic():
    torch.manual_seed(0)
    x = torch.randn(2, 12, 16)
    for p, deterministic in ((0.0, True), (0.5, False)):
        attn = EncoderLayer(16, 2, 32, dropout=0.0, attention_dropout=p).self_attn.train()
        a, _ = attn(x)
        b, _ = attn(x)
        assert torch.equal(a, b) is deterministic


def test_dttdnet_passes_attention_dropout_to_every_layer():
    net = DTTDNet(5, num_points=16, modality_layers=2, pointwise_layers=1, rgb_base_width=8,
                  psp_channels=16, up_channels=(8, 8, 8), d_rgb=8, point_widths=(8, 8),
                  point_global_width=16, point_code_dim=8, decoder_widths=(8, 8),
                  modality_d_model=8, modality_heads=2, modality_ffn=8, pointwise_d_model=8,
                  pointwise_heads=2, pointwise_ffn=8, head_widths=(8, 8, 8),
                  attention_dropout=0.0)  # fmt: skip
    layers = [*net.modality_fusion.stack.layers, *net.pointwise_fusion.stack.layers]
    assert len(layers) == 3
    assert all(layer.self_attn.dropout == 0.0 and layer.dropout == 0.1 for layer in layers)
