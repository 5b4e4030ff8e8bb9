"""DTTDNet structure: shapes of every variant, batching, gradients, the RGB fast path."""

from __future__ import annotations

import re

import pytest
import torch
from tests.compose import CONF
from torch import nn

from dttd.models import DTTDNet, select_pose
from dttd.models.fusion import EncoderLayer

NUM_CLASSES = 5

#: The DTTDNet variants that conf/model/ offers, mXpY -> (X, Y).
VARIANTS = {
    p.stem: (int(m[1]), int(m[2]))
    for p in (CONF / "model").glob("m*p*.yaml")
    if (m := re.fullmatch(r"m(\d+)p(\d+)", p.stem))
}


def _forward(net, b, **kw):
    return net(b["rgb"], b["points"], b["choose"], b["obj_id"], **kw)


@pytest.mark.parametrize("gff", [False, True])
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_shapes_every_variant(variant, gff, tiny, make_batch):
    m, p = VARIANTS[variant]
    net = DTTDNet(
        NUM_CLASSES, num_points=48, modality_layers=m, pointwise_layers=p, gff=gff, **tiny
    )
    for B in (1, 3):
        b = make_batch(B=B)
        out = _forward(net, b)
        assert out["quat"].shape == (B, 48, 4) and out["trans"].shape == (B, 48, 3)
        assert out["conf"].shape == (B, 48) and out["recon"].shape == (B, 48, 3)
        torch.testing.assert_close(out["quat"].norm(dim=-1), torch.ones(B, 48))
        assert ((out["conf"] > 0) & (out["conf"] < 1)).all()
        R, t, c = select_pose(out)
        assert R.shape == (B, 3, 3) and t.shape == (B, 3) and c.shape == (B,)
        torch.testing.assert_close(
            R @ R.transpose(1, 2), torch.eye(3).expand(B, 3, 3), atol=1e-5, rtol=0
        )


def test_translation_is_point_plus_offset(tiny, make_batch):
    net = DTTDNet(NUM_CLASSES, num_points=48, modality_layers=2, pointwise_layers=1, **tiny).eval()
    nn.init.zeros_(net.heads.conv_t.out.weight)
    nn.init.zeros_(net.heads.conv_t.out.bias)
    b = make_batch()
    with torch.no_grad():
        torch.testing.assert_close(_forward(net, b)["trans"], b["points"])


@pytest.mark.parametrize("head_context", [False, True])
def test_batch_elements_are_independent_in_eval(head_context, tiny, make_batch):
    net = DTTDNet(
        NUM_CLASSES, num_points=48, modality_layers=2, pointwise_layers=2, gff=True,
        head_context=head_context, **tiny,
    ).eval()  # fmt: skip
    b = make_batch(B=4)
    b["obj_id"] = torch.tensor([3, 0, 4, 1])  # mixed classes
    with torch.no_grad():
        full = _forward(net, b)
        for i in (0, 2):
            single = {k: v[i : i + 1] for k, v in b.items()}
            alone = _forward(net, single)
            for k in ("quat", "trans", "conf", "recon"):
                torch.testing.assert_close(alone[k][0], full[k][i], atol=1e-5, rtol=1e-4)


def test_head_context_gives_every_point_its_instances_pooled_features(tiny, make_batch):
    net = DTTDNet(
        NUM_CLASSES, num_points=48, modality_layers=1, pointwise_layers=1, head_context=True, **tiny
    ).eval()
    seen = {}
    net.heads.register_forward_pre_hook(lambda m, args: seen.update(x=args[0]))
    b = make_batch(B=3)
    with torch.no_grad():
        _forward(net, b)
    own, mean, peak = seen["x"].chunk(3, dim=-1)  # (B, N, F) each
    assert own.shape[-1] == 2 * 16 + 32  # the modality (2 x d_model) and point-wise widths
    torch.testing.assert_close(mean, own.mean(1, keepdim=True).expand_as(own))
    torch.testing.assert_close(peak, own.amax(1, keepdim=True).expand_as(own))
    assert not torch.allclose(mean[0], mean[1])  # each instance its own context


def test_head_norm_standardises_the_heads_input_and_keeps_instances_apart_in_eval(tiny, make_batch):
    net = DTTDNet(
        NUM_CLASSES, num_points=48, modality_layers=1, pointwise_layers=1, head_context=True,
        head_norm=True, **tiny,
    )  # fmt: skip
    seen = {}
    net.heads.register_forward_pre_hook(lambda m, args: seen.update(x=args[0]))
    b = make_batch(B=4)
    _forward(net, b)  # training mode: the batch's own statistics
    x = seen["x"].flatten(0, 1)  # (B N, C)
    torch.testing.assert_close(x.mean(0), torch.zeros(x.shape[1]), atol=1e-4, rtol=0)
    var = x.var(0, unbiased=False)  # 1, or 0 for a channel constant over the batch (a dead ReLU)
    assert (var < 1.01).all() and var.median() > 0.99
    net.eval()
    with torch.no_grad():
        both = _forward(net, b)["quat"]
        alone = _forward(net, {k: v[:1] for k, v in b.items()})["quat"]
    torch.testing.assert_close(both[:1], alone)


def test_class_selection_uses_each_instances_class(tiny, make_batch):
    net = DTTDNet(NUM_CLASSES, num_points=48, modality_layers=1, pointwise_layers=1, **tiny).eval()
    b = make_batch(B=2)
    with torch.no_grad():
        a = _forward(net, dict(b, obj_id=torch.tensor([0, 1])))
        c = _forward(net, dict(b, obj_id=torch.tensor([0, 2])))
    torch.testing.assert_close(a["quat"][0], c["quat"][0])
    assert not torch.allclose(a["quat"][1], c["quat"][1])
    with pytest.raises(ValueError, match="obj_id"):
        _forward(net, dict(b, obj_id=torch.tensor([0, NUM_CLASSES])))


@pytest.mark.parametrize(("m", "p", "gff"), [(2, 1, True), (0, 2, False), (2, 0, True)])
def test_gradients_reach_every_parameter(m, p, gff, tiny, make_batch):
    net = DTTDNet(
        NUM_CLASSES, num_points=48, modality_layers=m, pointwise_layers=p, gff=gff, **tiny
    )
    b = make_batch(B=NUM_CLASSES)  # every class appears once: every head row is used
    b["obj_id"] = torch.arange(NUM_CLASSES)
    out = _forward(net, b)
    loss = sum(out[k].square().sum() for k in ("quat", "trans", "conf", "recon"))
    loss.backward()
    dead = [n for n, q in net.named_parameters() if q.grad is None or not q.grad.abs().sum() > 0]
    assert not dead, f"no gradient for {dead}"
    if m == 0:
        assert net.modality_fusion is None
    if p == 0:
        assert net.pointwise_fusion is None


def test_without_decoder_no_recon_and_no_decoder_parameters(tiny, make_batch):
    net = DTTDNet(
        NUM_CLASSES, num_points=48, modality_layers=1, pointwise_layers=1, decoder=False, **tiny
    )
    assert not any(n.startswith("geometry.decoder") for n, _ in net.named_parameters())
    assert "recon" not in _forward(net, make_batch())


def test_return_attention_last_layer_maps(tiny, make_batch):
    net = DTTDNet(NUM_CLASSES, num_points=48, modality_layers=2, pointwise_layers=2, **tiny).eval()
    b = make_batch(B=2)
    with torch.no_grad():
        out = _forward(net, b, return_attention=True)
        plain = _forward(net, b)
    att = out["attention"]
    assert att["modality"].shape == (2, 96, 96) and att["pointwise"].shape == (2, 48, 48)
    for a in att.values():
        torch.testing.assert_close(a.sum(-1), torch.ones(a.shape[:2]))
    torch.testing.assert_close(out["quat"], plain["quat"], atol=1e-5, rtol=1e-4)


def test_sparse_rgb_path_equals_dense_map(tiny, make_batch):
    net = DTTDNet(
        NUM_CLASSES,
        num_points=48,
        modality_layers=1,
        pointwise_layers=1,
        rgb_log_softmax=True,
        **tiny,
    )
    net.eval()
    b = make_batch(B=2, S=40)
    S = 40
    b["choose"][0, :4] = torch.tensor([0, S - 1, S * (S - 1), S * S - 1])  # the four corners
    with torch.no_grad():
        dense = net.rgb.forward_dense(b["rgb"]).flatten(2).transpose(1, 2)
        sparse = net.rgb(b["rgb"], b["choose"])
    expected = dense.gather(1, b["choose"][..., None].expand(-1, -1, dense.shape[-1]))
    torch.testing.assert_close(sparse, expected, atol=1e-5, rtol=1e-4)
    torch.testing.assert_close(sparse.exp().sum(-1), torch.ones(2, 48))  # log-softmax quirk


def test_sparse_rgb_path_gradients_match_dense(tiny, make_batch):
    net = DTTDNet(NUM_CLASSES, num_points=48, modality_layers=1, pointwise_layers=1, **tiny).eval()
    b = make_batch(B=1)
    rgb = b["rgb"].requires_grad_()
    (g_sparse,) = torch.autograd.grad(net.rgb(rgb, b["choose"]).square().sum(), rgb)
    dense = net.rgb.forward_dense(rgb).flatten(2)
    picked = dense.gather(2, b["choose"][:, None].expand(-1, dense.shape[1], -1))
    (g_dense,) = torch.autograd.grad(picked.square().sum(), rgb)
    torch.testing.assert_close(g_sparse, g_dense, atol=1e-5, rtol=1e-3)


def test_crop_size_must_be_multiple_of_8(tiny, make_batch):
    net = DTTDNet(NUM_CLASSES, num_points=48, modality_layers=1, pointwise_layers=1, **tiny)
    b = make_batch(S=36)
    with pytest.raises(ValueError, match="multiple of 8"):
        _forward(net, b)


def test_official_255_input_scale_matches_official_normalisation(tiny):
    from dttd.models.rgb_encoder import IMAGENET_MEAN, IMAGENET_STD

    net = DTTDNet(NUM_CLASSES, num_points=48, rgb_input_scale="official_255", **tiny).rgb.eval()
    mean, std = (
        torch.tensor(IMAGENET_MEAN).view(1, 3, 1, 1),
        torch.tensor(IMAGENET_STD).view(1, 3, 1, 1),
    )
    pixels = torch.rand(1, 3, 32, 32)  # 0-1 colours
    unit = (pixels - mean) / std
    official = (255 * pixels - mean) / std  # what the official data loader feeds its network
    net.input_scale = "unit"
    with torch.no_grad():
        expected = net.forward_dense(official)
        net.input_scale = "official_255"
        got = net.forward_dense(unit)
    torch.testing.assert_close(got, expected, atol=1e-4, rtol=1e-4)


def test_encoder_layer_matches_torch_transformer_layer():
    ref = nn.TransformerEncoderLayer(
        32, 4, 48, dropout=0.1, activation="gelu", batch_first=True
    ).eval()
    ours = EncoderLayer(32, 4, 48, dropout=0.1).eval()
    ours.load_state_dict(ref.state_dict())  # same names and shapes
    x = torch.randn(2, 10, 32)
    with torch.no_grad():
        torch.testing.assert_close(ours(x)[0], ref(x), atol=1e-5, rtol=1e-4)
    ours.train()
    a, b = ours(x)[0], ours(x)[0]
    assert not torch.allclose(a, b)  # dropout is active in training


def test_checkpoint_configs_of_retired_levers_load_when_off_and_are_refused_when_on():
    from dttd.models.dttdnet import drop_retired_args

    old = {"_target_": "dttd.models.DTTDNet", "num_points": 16, "point_moments": False,
           "coordinate_head": False, "copy_cnn_width": 0, "copy_classifier": "appearance"}  # fmt: skip
    assert drop_retired_args(old) == {"_target_": "dttd.models.DTTDNet", "num_points": 16,
                                      "copy_classifier": "appearance"}  # fmt: skip
    with pytest.raises(ValueError, match=r"model.point_moments=True.*git checkout d59cd50"):
        drop_retired_args({**old, "point_moments": True})
    with pytest.raises(ValueError, match=r"model.copy_classifier='texture'.*d59cd50"):
        drop_retired_args({**old, "copy_classifier": "texture"})
