"""Per-part parameter table of DTTDNet against the official release.

``python -m dttd.models.summary [--variant m8p4] [--gff] [--num-classes 20] [--num-points 1000]``

The official per-part counts below were derived from the official release's module structure
(20 classes, N = 1000, m8p4); they sum exactly to the published totals. Two differences with this
implementation's default, both deliberate:

* the official ResNet-18 (DenseFusion's) has no BatchNorm; the default here keeps torchvision's
  (+9,600 parameters; ``rgb_batch_norm=False`` reproduces the official structure);
* the official PSPNet carries a classifier (Linear 256->256->21, 71,189 parameters) that its
  forward never uses; it is not built here.
"""

from __future__ import annotations

import argparse

from torch import nn

__all__ = [
    "OFFICIAL_M8P4",
    "OFFICIAL_M8P4_GFF",
    "OFFICIAL_PARTS",
    "PSP_CLASSIFIER",
    "parameter_table",
]

OFFICIAL_M8P4 = 39_567_904
OFFICIAL_M8P4_GFF = 39_824_928
PSP_CLASSIFIER = 71_189  # unused in the official forward pass

# Part -> module-name prefixes of DTTDNet.
PARTS = {
    "rgb encoder (ResNet-18)": ("rgb.feats.",),
    "psp": ("rgb.psp.",),
    "up-sampling + 1x1": ("rgb.up_", "rgb.final."),
    "point encoder": ("geometry.encoder.", "geometry.ptfeat."),
    "decoder": ("geometry.decoder.",),
    "gff": ("gff.",),
    "modality fusion": ("modality_fusion.",),
    "point-wise fusion": ("pointwise_fusion.",),
    "heads": ("heads.",),
}

# The official release, m8p4 (+GFF), 20 classes, N = 1000.
OFFICIAL_PARTS = {
    "rgb encoder (ResNet-18)": 11_166_912,
    "psp": 3_671_040,
    "up-sampling + 1x1": 6_554_883,
    "psp classifier (unused)": PSP_CLASSIFIER,
    "point encoder": 665_472,
    "decoder": 3_737_896,
    "gff": 257_024,
    "modality fusion": 4_283_136,
    "point-wise fusion": 6_837_760,
    "heads": 2_579_616,
}


def parameter_table(net: nn.Module) -> list[tuple[str, int]]:
    """``[(part, parameters), ..., ("total", n)]`` for a DTTDNet; every parameter in one part."""
    counts = dict.fromkeys(PARTS, 0)
    for name, p in net.named_parameters():
        part = next((k for k, prefixes in PARTS.items() if name.startswith(prefixes)), None)
        if part is None:
            raise KeyError(f"parameter {name} belongs to no part of the table")
        counts[part] += p.numel()
    return [*counts.items(), ("total", sum(p.numel() for p in net.parameters()))]


def format_table(net: nn.Module, official: dict[str, int] | None) -> str:
    rows = dict(parameter_table(net))
    lines = [f"{'part':<26}{'this':>13}{'official':>13}{'diff':>11}"]
    names = [k for k in rows if k != "total"]
    if official:
        names.insert(3, "psp classifier (unused)")
    for name in [*names, "total"]:
        ours = rows.get(name, 0)
        ref = (
            (sum(official.values()) if name == "total" else official.get(name))
            if official
            else None
        )
        ref_s = "" if ref is None else f"{ref:,}"
        diff = "" if ref is None else f"{ours - ref:+,}"
        lines.append(f"{name:<26}{ours:>13,}{ref_s:>13}{diff:>11}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    from dttd.models.dttdnet import VARIANTS, DTTDNet

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--variant", default="m8p4", choices=sorted(VARIANTS))
    ap.add_argument("--gff", action="store_true", help="only this setting; default: both")
    ap.add_argument("--num-classes", type=int, default=20)
    ap.add_argument("--num-points", type=int, default=1000)
    args = ap.parse_args(argv)
    m, p = VARIANTS[args.variant]
    comparable = args.variant == "m8p4" and args.num_classes == 20 and args.num_points == 1000
    for gff in (True,) if args.gff else (False, True):
        official = None
        if comparable:
            official = (
                dict(OFFICIAL_PARTS)
                if gff
                else {k: v for k, v in OFFICIAL_PARTS.items() if k != "gff"}
            )
            assert sum(official.values()) == (OFFICIAL_M8P4_GFF if gff else OFFICIAL_M8P4)
        for bn in (True, False):
            net = DTTDNet(args.num_classes, args.num_points, m, p, gff, rgb_batch_norm=bn)
            label = (
                "default (torchvision BatchNorm)"
                if bn
                else "rgb_batch_norm=False (official structure)"
            )
            print(
                f"\n{args.variant}{' + GFF' if gff else ''}, {args.num_classes} classes, N={args.num_points}: {label}"
            )
            print(format_table(net, official))
            if official:
                total = dict(parameter_table(net))["total"]
                ref = sum(official.values())
                print(f"total vs official: {total - ref:+,} ({100 * (total - ref) / ref:+.3f}%)")


if __name__ == "__main__":
    main()
