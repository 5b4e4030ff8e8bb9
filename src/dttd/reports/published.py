"""PUBLISHED figures of the DTTDNet paper (DTTD-Mobile test set), as quoted in docs/REFERENCE.md section 5.

These are data, not results of this code: the generated tables print them beside the measured
figures, always under a "published" label. Keys of a row: ``add_auc``, ``adds_auc`` (x100),
``add_lt_1cm``, ``adds_lt_1cm`` (percent).

Reading of the paper's tables: the GFF table's "M8P4 + GFF" row equals the CDL table's "CDL on
LiDAR depth" row, and the fusion table's m8p4 row equals the GFF table's M8P4 row, which suggests
that the paper ran its GFF and fusion ablations with CDL on depth before switching to the CAD
model. The sweeps here hold CDL on the CAD model (the final method) fixed in those tables, so a
reader comparing a measured row with its published neighbour should keep that in mind.
"""

from __future__ import annotations

from collections.abc import Mapping

from dttd.metrics.spec import PAPER_KEYS, metric

__all__ = [
    "DTTD_MOBILE_OBJECTS",
    "METRICS",
    "PUBLISHED",
    "PUBLISHED_DEPTH_ADD",
    "PUBLISHED_MAIN_COMPARISON",
    "PUBLISHED_MARKER_DEPTH_ADD",
    "PUBLISHED_SOURCE",
    "PUBLISHED_YCB_VIDEO",
    "published_row",
]

PUBLISHED_SOURCE = "DTTDNet paper, DTTD-Mobile test set (real iPhone 14 Pro data)"

#: The paper tables' columns: (key in a PoseMetrics block, header).
METRICS: tuple[tuple[str, str], ...] = tuple((k, metric(k).label) for k in PAPER_KEYS)


def _row(add_auc: float, adds_auc: float, add_lt_1cm: float, adds_lt_1cm: float) -> dict:
    return {
        "add_auc": add_auc,
        "adds_auc": adds_auc,
        "add_lt_1cm": add_lt_1cm,
        "adds_lt_1cm": adds_lt_1cm,
    }


#: table -> published row key -> figures. Row keys are what sweep files name in ``published:``.
PUBLISHED: dict[str, dict[str, dict[str, float]]] = {
    "gff": {
        "M8P4": _row(72.03, 86.44, 19.86, 70.50),
        "M8P4 + GFF": _row(73.31, 87.82, 24.35, 66.16),
    },
    "cdl": {
        "M8P4+GFF, CDL on LiDAR depth": _row(73.31, 87.82, 24.35, 66.16),
        "M8P4+GFF, CDL on CAD model": _row(73.99, 88.10, 25.85, 67.75),
    },
    "fusion": {
        "m2p1": _row(70.73, 85.42, 22.91, 67.75),
        "m2p2": _row(71.37, 86.69, 15.74, 64.44),
        "m2p4": _row(72.06, 86.37, 19.57, 68.37),
        "m4p2": _row(71.76, 88.23, 20.01, 69.03),
        "m8p4": _row(72.03, 86.44, 19.86, 70.50),
    },
    # The main comparison: DTTDNet's row is its final method (the CDL table's CAD row, as in the
    # paper's comparison table); DenseFusion's < 1 cm rates are not in the paper.
    "comparison": {
        "DTTDNet (M8P4 + GFF, CDL on CAD)": _row(73.99, 88.10, 25.85, 67.75),
        "DenseFusion": {"add_auc": 69.67, "adds_auc": 85.88},
    },
}

#: Main comparison, average over the 18 DTTD-Mobile objects: method -> (ADD AUC, ADD-S AUC).
PUBLISHED_MAIN_COMPARISON: dict[str, tuple[float, float]] = {
    "DenseFusion": (69.67, 85.88),
    "MegaPose-RGBD": (49.02, 62.44),
    "ES6D": (13.25, 37.38),
    "BundleSDF": (46.86, 55.74),
    "DTTDNet": (73.99, 88.10),
}

#: YCB-Video test set, all objects, without refinement (the DTTDNet paper's YCB-Video comparison;
#: DenseFusion's per-pixel row as its own paper reports it): method -> ADD-S AUC (x100) and
#: ADD-S < 2 cm (percent), YCB-Video's convention (ADD-S for every object).
PUBLISHED_YCB_VIDEO: dict[str, dict[str, float]] = {
    "DTTDNet": {"adds_auc": 94.19, "adds_lt_2cm": 96.14},
    "DenseFusion": {"adds_auc": 91.20, "adds_lt_2cm": 95.30},
}

#: The 18 DTTD-Mobile objects of the paper's per-object table (Table 2), by their id in the
#: release's ``objectids.csv`` (ids 16 and 20 are unused). The generator's objects carry the
#: same names and ids (``tests/reports/test_tables.py`` checks it).
DTTD_MOBILE_OBJECTS: dict[int, str] = {
    1: "mac_cheese_modified", 2: "tomato_can_modified", 3: "tuna_can_modified",
    4: "cereal_box_modified", 5: "clam_can_modified", 6: "spam_modified",
    7: "cheezit_box_modified", 8: "mustard_modified", 9: "pop_tarts_modified",
    10: "black_expo_marker", 11: "blue_expo_marker", 12: "pink_expo_marker",
    13: "itoen_green_tea", 14: "apple", 15: "pear", 17: "pocky_pink_modified",
    18: "pocky_red_modified", 19: "pocky_white_modified",
}  # fmt: skip

#: Mean depth-ADD (metres) of the real datasets, for reference lines in the robustness plots.
PUBLISHED_DEPTH_ADD: dict[str, float] = {"YCB-Video": 0.009, "DTTD-Mobile": 0.239}
#: DTTD-Mobile's three markers (black, blue, pink expo marker): the range of their mean
#: depth-ADD (metres); the paper gives no other per-object depth-ADD.
PUBLISHED_MARKER_DEPTH_ADD: tuple[float, float] = (0.37, 0.77)


def published_row(table: str | None, row: str | None) -> Mapping[str, float] | None:
    """The published figures of ``row`` in ``table``, or ``None`` when the paper has none.

    Raises ``KeyError`` for a table or row name that is not in :data:`PUBLISHED` (a typo in a
    sweep file must not silently drop the published column).
    """
    if table is None or row is None:
        return None
    if table not in PUBLISHED:
        raise KeyError(f"no published table {table!r}; known: {sorted(PUBLISHED)}")
    if row not in PUBLISHED[table]:
        raise KeyError(
            f"no published row {row!r} in table {table!r}; known: {sorted(PUBLISHED[table])}"
        )
    return PUBLISHED[table][row]
