"""The appearance copy classifier's colour grid: exact at its cells, linear between them, each
class inside its own box, and a field that tells a copy once fitted."""

from __future__ import annotations

import torch

from dttd.models import DTTDNet
from dttd.models.colour_grid import ColourGrid
from dttd.models.heads import AppearanceCopyClassifier

from .test_symmetry_head import BOX, BOX_EXTENT, CAN, TINY_NET, _table, box_print_vote


def _cell_point(grid: ColourGrid, c: int, i: int, j: int, k: int) -> torch.Tensor:
    """The object coordinates (m) of cell ``(i, j, k)`` of class ``c``, ``(1, 1, 3)``."""
    lo, hi = grid.lower[c], grid.upper[c]
    return (lo + (hi - lo) * torch.tensor([i, j, k]) / (grid.size - 1)).view(1, 1, 3)


def test_the_grid_is_exact_at_its_cells_and_linear_between_them():
    gen = torch.Generator().manual_seed(0)
    grid = ColourGrid(num_classes=3, size=5, half_extent=0.1)
    with torch.no_grad():
        grid.colours.copy_(torch.randn(grid.colours.shape, generator=gen))
    G, c = 5, 2
    table = grid.colours.view(3, G, G, G, 3)
    for i, j, k in [(0, 0, 0), (1, 2, 3), (4, 4, 4), (3, 0, 4)]:
        got = grid.colour_at(_cell_point(grid, c, i, j, k), torch.tensor([c]))
        assert torch.allclose(got[0, 0], table[c, i, j, k], atol=1e-6)
    a, b = _cell_point(grid, c, 1, 2, 3), _cell_point(grid, c, 2, 2, 3)
    got = grid.colour_at(0.25 * a + 0.75 * b, torch.tensor([c]))[0, 0]
    assert torch.allclose(got, 0.25 * table[c, 1, 2, 3] + 0.75 * table[c, 2, 2, 3], atol=1e-5)
    # outside the box: the border's colour, and no other class's
    far = grid.colour_at(torch.tensor([[[1.0, 1.0, 1.0]]]), torch.tensor([c]))[0, 0]
    assert torch.allclose(far, table[c, 4, 4, 4], atol=1e-6)


def test_each_class_reads_its_own_box_from_its_model_points():
    grid = ColourGrid(num_classes=2, size=4, half_extent=0.1)
    points = {1: torch.tensor([[-0.02, -0.01, -0.05], [0.02, 0.01, 0.05]])}
    grid.set_bounds(points, margin=0.005)
    assert torch.allclose(grid.lower[1], torch.tensor([-0.025, -0.015, -0.055]))
    assert torch.allclose(grid.upper[1], torch.tensor([0.025, 0.015, 0.055]))
    assert torch.allclose(grid.lower[0], torch.full((3,), -0.1))  # left out: the default box
    with torch.no_grad():
        grid.colours.view(2, 4, 4, 4, 3)[1, 3, 3, 3] = 7.0  # class 1's far corner only
    x = grid.upper[1].view(1, 1, 3)
    assert grid.colour_at(x, torch.tensor([1]))[0, 0, 0] == 7.0
    assert grid.colour_at(x, torch.tensor([0]))[0, 0, 0] == 0.0


def test_a_grid_field_fitted_at_the_ground_truth_tells_the_copy():
    """The same box print as the MLP field's test (signs of x y and x z, a brightness offset
    per view): fitting the grid to the pixels at the ground truth's copy is enough for the
    vote's argmax to tell the copy."""
    gen = torch.Generator().manual_seed(0)
    clf = AppearanceCopyClassifier(num_classes=1, points=48, grid_size=8)
    extent = torch.tensor(BOX_EXTENT)
    clf.set_surface({0: torch.stack([-extent / 2, extent / 2])})
    opt = torch.optim.Adam(clf.parameters(), lr=0.05)

    with torch.no_grad():
        logits, _, k = box_print_vote(clf, gen, B=256)
    assert (logits.argmax(-1) == k).float().mean() < 0.5  # all colours 0: no better than a guess
    for _ in range(60):
        _, fit, k = box_print_vote(clf, gen)
        loss = fit.gather(1, k[:, None]).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    with torch.no_grad():
        logits, _, k = box_print_vote(clf, gen, B=256)
    assert (logits.argmax(-1) == k).float().mean() > 0.9


def test_the_network_builds_a_grid_field_and_fills_its_boxes():
    net = DTTDNet(2, num_points=16, modality_layers=1, pointwise_layers=1, symmetry_copies=24,
                  copy_classifier="appearance", copy_grid_size=6, **TINY_NET)  # fmt: skip
    head = net.symmetry_head
    assert isinstance(head, AppearanceCopyClassifier) and head.grid is not None
    assert not hasattr(head, "field")  # no MLP field beside it
    points = {0: 0.03 * torch.randn(50, 3), 1: 0.02 * torch.randn(70, 3)}
    net.set_symmetries(*_table(BOX, CAN), model_points=points)
    for c, pts in points.items():
        assert torch.allclose(head.grid.lower[c], pts.amin(0) - 0.005)
        assert torch.allclose(head.grid.upper[c], pts.amax(0) + 0.005)
    state = net.state_dict()
    assert {"symmetry_head.grid.colours", "symmetry_head.grid.lower"} <= set(state)
