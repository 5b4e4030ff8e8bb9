"""Per-part parameter tables of DTTDNet and DenseFusion against their official releases.

``python -m dttd.models.summary [--model dttdnet|densefusion] [--variant m8p4] [--gff]
[--num-classes N] [--num-points 1000]``

The official per-part counts below were derived from the official releases' module structure
(DTTDNet: 20 classes, N = 1000, m8p4; DenseFusion's PoseNet: 21 classes, N = 1000); they sum
exactly to the published totals. Differences with this implementation's defaults, deliberate:

* the official ResNet-18 (DenseFusion's) has no BatchNorm; the default here keeps torchvision's
  (+9,600 parameters; ``rgb_batch_norm=False`` reproduces the official structure);
* the official PSPNet carries a classifier (Linear 256->256->21, 71,189 parameters) that its
  forward never uses; it is not built here (in either network);
* DenseFusion here has no BatchNorm by default, like its release, so its count is the release's
  minus that classifier exactly.
"""

from __future__ import annotations

import argparse

from torch import nn

__all__ = [
    "OFFICIAL_DENSEFUSION",
    "OFFICIAL_DENSEFUSION_PARTS",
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
DTTDNET_PARTS = {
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


# Part -> module-name prefixes of DenseFusion.
DENSEFUSION_PARTS = {
    "rgb encoder (ResNet-18)": ("rgb.feats.",),
    "psp": ("rgb.psp.",),
    "up-sampling + 1x1": ("rgb.up_", "rgb.final."),
    "point + colour convs, fusion": ("point_conv", "colour_conv", "fusion_conv"),
    "symmetry head": ("symmetry_head.",),
    "heads": ("heads.",),
}

# The official DenseFusion PoseNet, 21 classes, N = 1000.
OFFICIAL_DENSEFUSION_PARTS = {
    "rgb encoder (ResNet-18)": 11_166_912,
    "psp": 3_671_040,
    "up-sampling + 1x1": 2_546_083,
    "psp classifier (unused)": PSP_CLASSIFIER,
    "point + colour convs, fusion": 675_904,
    "heads": 3_317_928,
}
OFFICIAL_DENSEFUSION = 21_449_056  # of which the PSPNet 17,455,224


def parameter_table(net: nn.Module) -> list[tuple[str, int]]:
    """``[(part, parameters), ..., ("total", n)]`` for a DTTDNet or a DenseFusion; every
    parameter in one part."""
    from dttd.models.densefusion import DenseFusion

    parts = DENSEFUSION_PARTS if isinstance(net, DenseFusion) else DTTDNET_PARTS
    counts = dict.fromkeys(parts, 0)
    for name, p in net.named_parameters():
        part = next((k for k, prefixes in parts.items() if name.startswith(prefixes)), None)
        if part is None:
            raise KeyError(f"parameter {name} belongs to no part of the table")
        counts[part] += p.numel()
    return [*counts.items(), ("total", sum(p.numel() for p in net.parameters()))]


def format_table(net: nn.Module, official: dict[str, int] | None) -> str:
    rows = dict(parameter_table(net))
    lines = [f"{'part':<30}{'this':>13}{'official':>13}{'diff':>11}"]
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
        lines.append(f"{name:<30}{ours:>13,}{ref_s:>13}{diff:>11}")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> None:
    import re

    from dttd.models.densefusion import DenseFusion
    from dttd.models.dttdnet import DTTDNet

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model", default="dttdnet", choices=("dttdnet", "densefusion"))
    ap.add_argument("--variant", default="m8p4", help="DTTDNet's mXpY")
    ap.add_argument("--gff", action="store_true", help="only this setting; default: both")
    ap.add_argument("--num-classes", type=int, default=None, help="20 (DTTDNet) / 21 (DenseFusion)")
    ap.add_argument("--num-points", type=int, default=1000)
    args = ap.parse_args(argv)
    if args.model == "densefusion":
        classes = args.num_classes or 21
        net: nn.Module = DenseFusion(classes, args.num_points)
        official = OFFICIAL_DENSEFUSION_PARTS if (classes, args.num_points) == (21, 1000) else None
        print(f"\nDenseFusion, {classes} classes, N={args.num_points}")
        print(format_table(net, official))
        return
    match = re.fullmatch(r"m(\d+)p(\d+)", args.variant)
    if match is None:
        ap.error(f"--variant must look like m8p4, got {args.variant!r}")
    m, p = int(match[1]), int(match[2])
    classes = args.num_classes or 20
    comparable = args.variant == "m8p4" and classes == 20 and args.num_points == 1000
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
            net = DTTDNet(classes, args.num_points, m, p, gff, rgb_batch_norm=bn)
            label = (
                "default (torchvision BatchNorm)"
                if bn
                else "rgb_batch_norm=False (official structure)"
            )
            print(
                f"\n{args.variant}{' + GFF' if gff else ''}, {classes} classes, N={args.num_points}: {label}"
            )
            print(format_table(net, official))
            if official:
                total = dict(parameter_table(net))["total"]
                ref = sum(official.values())
                print(f"total vs official: {total - ref:+,} ({100 * (total - ref) / ref:+.3f}%)")


if __name__ == "__main__":
    main()
