"""Cost of the appearance copy classifier (``model.copy_classifier=appearance``) per step.

It evaluates a per-class colour field at ``B x K x P`` places (P voting points, K = 72
copies at the CPU preset), so its cost grows with P. Rows: forward + backward seconds of the
classifier alone at the CPU preset's batch (32 instances, 18 classes) for P = 32, 64, 128 (at
its field width 32; ``model.copy_points``; evaluated at every one of the 72 copies, or at the copies that
exist, as the network calls it), 48 at width 64, and 64 with the CPU preset's field, a 24^3 colour
grid per class (``model.copy_grid_size``), against the reference measured in the same
run: forward + backward of the whole CPU-preset network (m2p1, symmetry head with the shipped
classifier) on the same
batch. ``ratio`` = classifier / network step: the share the classifier adds. Medians over
repeats; fp32 (bf16 is not what the CPU preset trains in unless the CPU has native bf16, and
this cost does not decide that).

Run: ``python benchmarks/bench_copy_classifier.py [--quick]``.
"""

from __future__ import annotations

import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parent))
from common import Row, format_table, time_repeated
from dttd.models import DTTDNet
from dttd.models.heads import AppearanceCopyClassifier
from dttd.utils.hardware import describe_cpu

B, N, CLASSES, CROP = 32, 128, 18, 48


def _cpu_network() -> DTTDNet:
    """The CPU preset's network (m2p1, symmetry head, pooled classifier), built from the configs."""
    from bench_models import _build

    net = _build("cpu", ["model=m2p1"])[2]
    assert isinstance(net, DTTDNet)
    return net


def run(quick: bool = False) -> list[Row]:
    torch.manual_seed(0)
    repeats = 3 if quick else 7
    obj = torch.randint(0, CLASSES, (B,))
    rgb = torch.randn(B, 3, CROP, CROP)
    points = torch.randn(B, N, 3) * 0.03 + torch.tensor([0.0, 0.0, 0.8])
    choose = torch.randint(0, CROP * CROP, (B, N))
    net = _cpu_network()
    K = net.symmetry_copies

    def network_step():
        out = net(rgb, points, choose, obj)
        (out["rot"].sum() + out["trans"].sum() + out["sym_logits"].sum()).backward()

    ref, ref_iqr, _ = time_repeated(network_step, repeats)
    note = f"B={B}, K={K}, {describe_cpu()}, fp32, {torch.get_num_threads()} threads"
    rows = [Row("copy_classifier", "CPU-preset network step (reference)", ref, ref_iqr,
                repeats=repeats, ratio=1.0, note=note)]  # fmt: skip
    R = torch.eye(3).expand(B, 3, 3)
    t = points.mean(1)
    copies = torch.eye(4).expand(B, K, 4, 4)
    pixels = torch.randn(B, N, 3)
    # The copies that exist: 4 for the 8 boxes of the 18 objects, all 72 for the shapes of
    # revolution (cans, bottles, fruit, markers); the classifier evaluates only those.
    boxes = torch.arange(B) < round(B * 8 / 18)
    valid = torch.where(boxes[:, None], torch.arange(K) < 4, torch.ones(K, dtype=torch.bool))
    for width, voting, masked, grid in ((32, 32, False, 0), (32, 32, True, 0), (32, 64, True, 0),
                                        (32, 128, False, 0), (32, 128, True, 0), (64, 48, True, 0),
                                        (0, 64, True, 24)):  # fmt: skip
        field = AppearanceCopyClassifier(CLASSES, width=width or 32, points=voting, grid_size=grid)

        def field_step(field=field, masked=masked):
            logits, fit = field(pixels, points, R, t, copies, obj, valid if masked else None)
            (logits.sum() + fit.sum()).backward()

        med, iqr, _ = time_repeated(field_step, repeats)
        which = "existing copies" if masked else "all 72 copies"
        kind = f"a {grid}^3 colour grid" if grid else f"width {width}"
        rows.append(Row("copy_classifier", f"appearance classifier, {kind}, {voting} "
                        f"voting points, {which}", med, iqr, repeats=repeats, ratio=med / ref,
                        note="ratio = share of a network step"))  # fmt: skip
    return rows


if __name__ == "__main__":
    print(format_table(run(quick="--quick" in sys.argv)))
