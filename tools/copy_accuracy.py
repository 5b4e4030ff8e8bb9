"""Per family: how often the shape was right, and how often the right copy was picked with it.

Reads a run's ``test/per_instance.csv`` and prints, per object family, the share of instances
with a shape-symmetry-aware rotation error below 15 deg ("shape right"), with an
appearance-symmetry-aware error below 15 deg ("pose right"), above 165 deg (a half turn off),
and the share of shape-right instances whose copy was right too: 0.5 for a box means the
front/back is a coin flip.

    python tools/copy_accuracy.py outputs/train/runs/<time>/test/per_instance.csv
"""

from __future__ import annotations

import argparse
import collections
import csv


def main() -> None:
    from dttd.data.synthetic.objects import OBJECTS, object_family

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("per_instance", help="a run's test/per_instance.csv")
    args = parser.parse_args()
    family = {spec.name: object_family(i) for i, spec in OBJECTS.items()}
    with open(args.per_instance) as f:
        rows = list(csv.DictReader(f))
    by_family = collections.defaultdict(list)
    for row in rows:
        by_family[family.get(row["name"], row["name"])].append(row)
    print("family      n  shape<15  pose<15  pose>165  copy right | shape right")
    for fam, group in sorted(by_family.items()):
        shape_ok = [float(r["rot_err_shape_deg"]) < 15 for r in group]
        pose_ok = [float(r["rot_err_sym_deg"]) < 15 for r in group]
        flipped = [float(r["rot_err_sym_deg"]) > 165 for r in group]
        both = sum(a and b for a, b in zip(shape_ok, pose_ok, strict=True))
        n = len(group)
        print(f"{fam:8s} {n:4d} {sum(shape_ok) / n:9.2f} {sum(pose_ok) / n:8.2f} "
              f"{sum(flipped) / n:9.2f} {both / max(1, sum(shape_ok)):11.2f}")  # fmt: skip


if __name__ == "__main__":
    main()
