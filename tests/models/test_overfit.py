"""A short optimisation on a few fixed samples must drive the ADD distance down."""

from __future__ import annotations

import pytest
import torch

from dttd.models import DTTDNet, PoseLoss


@pytest.fixture
def one_thread():
    """Tiny ops: one thread avoids OpenMP hand-offs that dominate on a busy 2-core machine."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_overfits_a_handful_of_samples(tiny, make_batch, one_thread):
    torch.manual_seed(0)
    b = make_batch(B=4, S=32, N=48, M=40)
    net = DTTDNet(5, num_points=48, modality_layers=1, pointwise_layers=1, gff=True, **tiny)
    loss_fn = PoseLoss(cdl_reference="cad")
    opt = torch.optim.Adam(net.parameters(), lr=2e-3)
    symmetric = torch.zeros(4, dtype=torch.bool)

    def step():
        out = net(b["rgb"], b["points"], b["choose"], b["obj_id"])
        return loss_fn(out, b, symmetric)

    net.eval()
    with torch.no_grad():
        start = step()
    net.train()
    for _ in range(150):
        opt.zero_grad()
        step()["loss"].backward()
        opt.step()
    net.eval()
    with torch.no_grad():
        end = step()
    assert end["add"] < 0.5 * start["add"], (start, end)
    assert end["dis"] < 0.5 * start["dis"], (start, end)
    assert end["chamfer"] < 0.5 * start["chamfer"], (start, end)
