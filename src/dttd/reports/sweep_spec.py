"""Sweep files (``sweeps/<name>.yaml``): a paper table, its rows (each a list of Hydra
overrides), its claims; and the scales a sweep runs at (the overrides that select each)."""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import yaml

REPO = Path(__file__).resolve().parents[3]
CONF_DIR = REPO / "conf"
SWEEPS_DIR = REPO / "sweeps"
TRAIN_SCRIPT = REPO / "src" / "train.py"

#: Scale name -> the overrides that select it (part of every job's identity). The tiny scale
#: (the tests') sweeps the same data as the cpu and smoke scales (ablation_cpu selects
#: ``data=synthetic_tabletop_dttd``; ``experiment=tiny`` alone keeps the main job's tabletop
#: scenes): the ablation tables and the noise sweeps then share their identical jobs.
SCALES: dict[str, tuple[str, ...]] = {
    "cpu": ("experiment=ablation_cpu",),
    "smoke": ("experiment=ablation_smoke",),
    "paper": ("experiment=paper",),
    "tiny": ("experiment=tiny", "data=synthetic_tabletop_dttd"),
}

#: Scale name -> overrides that replace a sweep file's own (``--set``): the smoke scale runs one
#: seed of every sweep.
SCALE_REPLACEMENTS: dict[str, tuple[str, ...]] = {"smoke": ("seed=0",)}

#: Overrides added to every launched job that do not change its result (not part of the key).
RUNTIME_OVERRIDES: tuple[str, ...] = ("logger=csv", "callbacks.progress_bar.refresh_rate=0")


# --------------------------------------------------------------------------------------------
# Sweep files
# --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RowSpec:
    """One table row: a label, the key of its published figures (or None), its overrides; with
    ``at_scale`` (scale -> overrides added at that scale) the row exists only at the scales it
    names (e.g. an equal-time row whose epochs come from a step-time ratio measured there)."""

    label: str
    overrides: tuple[str, ...] = ()
    published: str | None = None
    at_scale: tuple[tuple[str, tuple[str, ...]], ...] | None = None


@dataclass(frozen=True)
class ClaimSpec:
    """A claim of the paper that a sweep tests: row ``better`` beats row ``than`` (paired, at
    every swept value); with ``grows_with`` (a swept key) also that the advantage is larger at
    the key's largest value than at its smallest."""

    claim: str
    better: str
    than: str
    grows_with: str | None = None


@dataclass(frozen=True)
class SweepSpec:
    """A parsed sweep file (see ``sweeps/README.md`` for the format)."""

    name: str
    title: str
    rows: tuple[RowSpec, ...]
    overrides: tuple[str, ...] = ()
    published_table: str | None = None
    per_object: bool = True
    path: Path | None = None
    claims: tuple[ClaimSpec, ...] = ()

    def at(self, scale: str) -> SweepSpec:
        """This sweep as run at ``scale``: rows with an ``at_scale`` entry for it get its
        overrides, rows without one (and the claims that name them) are left out."""
        rows, kept = [], set()
        for row in self.rows:
            if row.at_scale is not None:
                extra = dict(row.at_scale)
                if scale not in extra:
                    continue
                row = RowSpec(row.label, (*row.overrides, *extra[scale]), row.published)
            rows.append(row)
            kept.add(row.label)
        claims = tuple(c for c in self.claims if {c.better, c.than} <= kept)
        return dataclasses.replace(self, rows=tuple(rows), claims=claims)


_ROW_KEYS = frozenset({"label", "overrides", "published", "at_scale"})


def load_sweep(path_or_name: str | os.PathLike) -> SweepSpec:
    """Read ``sweeps/<name>.yaml`` (or a path). Raises ``ValueError`` naming what is wrong."""
    path = Path(path_or_name)
    if not path.suffix:
        path = SWEEPS_DIR / f"{path_or_name}.yaml"
    if not path.is_file():
        known = sorted(p.stem for p in SWEEPS_DIR.glob("*.yaml"))
        raise ValueError(f"no sweep file {path} (sweeps in {SWEEPS_DIR}: {known})")
    raw = yaml.safe_load(path.read_text()) or {}
    unknown = set(raw) - {"name", "title", "published", "overrides", "rows", "per_object", "claims"}
    if unknown:
        raise ValueError(f"{path}: unknown keys {sorted(unknown)}")
    if not raw.get("rows"):
        raise ValueError(f"{path}: a sweep needs a non-empty 'rows' list")
    rows = []
    for i, row in enumerate(raw["rows"]):
        if not isinstance(row, Mapping) or "label" not in row:
            raise ValueError(f"{path}: rows[{i}] needs a 'label'")
        if set(row) - _ROW_KEYS:
            raise ValueError(f"{path}: rows[{i}]: unknown keys {sorted(set(row) - _ROW_KEYS)}")
        at_scale = row.get("at_scale")
        if at_scale is not None:
            if not isinstance(at_scale, Mapping) or not at_scale:
                raise ValueError(f"{path}: rows[{i}].at_scale must map scales to override lists")
            bad = sorted(set(map(str, at_scale)) - set(SCALES))
            if bad:
                raise ValueError(
                    f"{path}: rows[{i}].at_scale: unknown scales {bad} (known: {sorted(SCALES)})"
                )
            at_scale = tuple((str(k), tuple(str(o) for o in v or ())) for k, v in at_scale.items())
        rows.append(
            RowSpec(
                label=str(row["label"]),
                overrides=tuple(str(o) for o in row.get("overrides") or ()),
                published=row.get("published"),
                at_scale=at_scale,
            )
        )
    labels = [r.label for r in rows]
    if len(set(labels)) != len(labels):
        raise ValueError(f"{path}: row labels must be unique, got {labels}")
    claims = []
    for i, claim in enumerate(raw.get("claims") or ()):
        fields = {"claim", "better", "than", "grows_with"}
        if not isinstance(claim, Mapping) or not {"claim", "better", "than"} <= set(claim):
            raise ValueError(f"{path}: claims[{i}] needs 'claim', 'better' and 'than'")
        if set(claim) - fields:
            raise ValueError(f"{path}: claims[{i}]: unknown keys {sorted(set(claim) - fields)}")
        for side in ("better", "than"):
            if claim[side] not in labels:
                raise ValueError(
                    f"{path}: claims[{i}].{side} {claim[side]!r} is not a row label {labels}"
                )
        grows = claim.get("grows_with")
        if grows is not None and not any(
            override_key(o) == grows for o in raw.get("overrides") or ()
        ):
            raise ValueError(f"{path}: claims[{i}].grows_with {grows!r} is not a swept key")
        claims.append(
            ClaimSpec(str(claim["claim"]), str(claim["better"]), str(claim["than"]), grows)
        )
    return SweepSpec(
        name=str(raw.get("name", path.stem)),
        title=str(raw.get("title", path.stem)),
        rows=tuple(rows),
        overrides=tuple(str(o) for o in raw.get("overrides") or ()),
        published_table=raw.get("published"),
        per_object=bool(raw.get("per_object", True)),
        path=path,
        claims=tuple(claims),
    )


def override_key(override: str) -> str:
    return override.split("=", 1)[0].lstrip("~+")


def override_value(override: str) -> str:
    return override.split("=", 1)[1] if "=" in override else ""
