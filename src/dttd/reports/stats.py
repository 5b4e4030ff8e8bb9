"""Intervals and paired differences for the sweep tables: a bootstrap over seeds and test instances.

A table cell is one variant at one swept value, trained with ``S`` seeds and scored on the same
``n`` test instances (the generated test split does not depend on the training seed). Its figure
is the mean over seeds of a pooled figure (ADD AUC, a rate, a median, an average recall) over
the instances. The interval resamples both sources of variation, hierarchically: one draw picks
``S`` seeds with replacement and ``n`` instances with replacement (the same instances for every
seed, so a hard instance stays hard in every seed of the draw), and recomputes the mean over the
drawn seeds. The 95 % interval is the 2.5-97.5 percentile range of 2000 draws (a fixed generator
seed: a rebuilt table prints the same interval).

A paired difference (variant A minus variant B) uses jobs of both variants with the same seed
and the same test instances: every draw takes the same seeds and instances for A and B, so how
hard the drawn instances are cancels out of the difference (the two networks are different, so
what a seed does to each is not shared and stays in the interval). A difference of differences
across two swept values
(e.g. "the advantage grows with the noise") resamples each value's instances independently and
the seeds jointly.

With 3 seeds the seed resampling is coarse (it can only draw combinations of 3 values); the
interval then mostly reflects instance variation plus the spread of those 3 seeds.
"""

from __future__ import annotations

import csv
import os
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from dttd.metrics.functional import MSSD_THRESHOLDS
from dttd.reports.legacy_names import upgrade_columns

__all__ = [
    "DERIVED_COLUMNS",
    "FIGURES",
    "FIGURE_COLUMNS",
    "Interval",
    "auc_rows",
    "bootstrap_difference",
    "bootstrap_difference_of_differences",
    "bootstrap_figure",
    "instance_mssd_recall",
    "read_per_instance",
    "verdict",
]

#: Per-instance columns computed on reading ``test/per_instance.csv`` -> the file's columns they
#: are computed from (a file without one of those has no such column).
DERIVED_COLUMNS: dict[str, tuple[str, ...]] = {"mssd_recall": ("mssd", "diameter")}


def instance_mssd_recall(
    mssd: np.ndarray, diameter: np.ndarray, thresholds: Sequence[float] = MSSD_THRESHOLDS
) -> np.ndarray:
    """Each instance's share of BOP's MSSD thresholds it passes (``MSSD < tau * diameter``).

    Args:
        mssd: ``(n,)`` per-instance MSSD, metres (non-finite: a failure, passes none).
        diameter: ``(n,)`` the instances' object diameters, metres.
        thresholds: fractions of the diameter (BOP: 0.05, 0.10, ..., 0.50).
    Returns:
        ``(n,)`` float64 in ``[0, 1]``; its mean over instances is
        :func:`dttd.metrics.functional.mssd_recall` (AR MSSD) / 100.
    """
    e = np.asarray(mssd, dtype=np.float64)[:, None]
    d = np.asarray(diameter, dtype=np.float64)[:, None]
    tau = np.asarray(thresholds, dtype=np.float64)[None, :]
    return (e < tau * d).mean(axis=1)  # NaN compares False: a failure


def read_per_instance(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """``test/per_instance.csv`` -> every column as an ``(n,)`` array: ``frame`` and ``name``
    (str), ``obj_id`` (int64), the rest float64 (``add``, ``adds``, ``add_or_adds``, ``depth_add``,
    ``trans_err``, ``mssd``, ``diameter`` in metres, ``rot_err*_deg`` in degrees; non-finite
    values are failures), plus :data:`DERIVED_COLUMNS` where the file has their sources
    (``mssd_recall``: :func:`instance_mssd_recall`). A file written before a column's rename
    loads under the column's current name (:mod:`dttd.reports.legacy_names`)."""
    with open(path, newline="", encoding="utf-8") as f:
        reader = csv.DictReader(f)
        rows = list(reader)
        fieldnames = list(reader.fieldnames or ())
    header = upgrade_columns({name: name for name in fieldnames})  # current name -> file's
    columns = list(header)
    missing = {"frame", "obj_id", "name", "add", "adds", "add_or_adds", "depth_add"} - set(columns)
    if missing:
        raise ValueError(f"{path}: per-instance file without the columns {sorted(missing)}")
    out: dict[str, np.ndarray] = {}
    for column in columns:
        values = [r[header[column]] for r in rows]
        if column in ("frame", "name"):
            out[column] = np.array(values, dtype=object)
        elif column == "obj_id":
            out[column] = np.array([int(v) for v in values], dtype=np.int64)
        else:
            out[column] = np.array([float(v) for v in values], dtype=np.float64)
    if "mssd_recall" not in out and set(DERIVED_COLUMNS["mssd_recall"]) <= out.keys():
        out["mssd_recall"] = instance_mssd_recall(out["mssd"], out["diameter"])
    return out


RESAMPLES = 2000
LEVEL = 0.95
RNG_SEED = 0


def auc_rows(distances: np.ndarray, max_threshold: float = 0.1) -> np.ndarray:
    """Row-wise twin of :func:`dttd.metrics.functional.auc` (VOC-style area up to the threshold).

    Args:
        distances: ``(B, n)`` per-instance distances, metres; non-finite or above
            ``max_threshold`` are failures that stay in the count ``n``.
    Returns:
        ``(B,)`` AUC in ``[0, 100]`` (NaN rows for ``n == 0``).
    """
    d = np.asarray(distances, dtype=np.float64)
    if d.ndim != 2:
        raise ValueError(f"distances must be (B, n), got shape {d.shape}")
    n = d.shape[1]
    if n == 0:
        return np.full(d.shape[0], np.nan)
    keep = np.isfinite(d) & (d <= max_threshold)
    s = np.sort(np.where(keep, d, np.inf), axis=1)
    kept = np.isfinite(s)
    r = np.where(kept, s, 0.0)
    previous = np.concatenate([np.zeros((d.shape[0], 1)), r[:, :-1]], axis=1)
    # The rectangle of the interval ending at the j-th kept distance has height j / n.
    height = np.arange(1, n + 1, dtype=np.float64) / n
    area = ((r - previous) * height * kept).sum(axis=1)
    count = kept.sum(axis=1)
    last = np.where(count > 0, r[np.arange(d.shape[0]), np.maximum(count - 1, 0)], 0.0)
    area += (max_threshold - last) * count / n
    return area / max_threshold * 100.0


def _rate(column: str, threshold: float) -> Callable[[Mapping[str, np.ndarray]], np.ndarray]:
    def figure(x: Mapping[str, np.ndarray]) -> np.ndarray:
        return (x[column] < threshold).mean(axis=1) * 100.0  # NaN compares False: a failure

    return figure


def _median(column: str) -> Callable[[Mapping[str, np.ndarray]], np.ndarray]:
    def figure(x: Mapping[str, np.ndarray]) -> np.ndarray:
        v = x[column]
        return np.median(np.where(np.isfinite(v), v, np.inf), axis=1)

    return figure


def _mean_percent(column: str) -> Callable[[Mapping[str, np.ndarray]], np.ndarray]:
    def figure(x: Mapping[str, np.ndarray]) -> np.ndarray:
        v = x[column]
        return np.where(np.isfinite(v), v, 0.0).mean(axis=1) * 100.0  # NaN: a failure

    return figure


def _auc(column: str) -> Callable[[Mapping[str, np.ndarray]], np.ndarray]:
    def figure(x: Mapping[str, np.ndarray]) -> np.ndarray:
        return auc_rows(x[column])

    return figure


#: Figure key (as in :mod:`dttd.metrics.spec`) -> the per-instance column it is computed from
#: (a ``test/per_instance.csv`` column or one of :data:`DERIVED_COLUMNS`); :data:`FIGURES` holds
#: the functions of per-instance columns ``(B, n)`` -> ``(B,)``, each equal to what the metric
#: code computes over the same instances (tested): an AUC, a rate or a median (percent, metres,
#: degrees), and AR MSSD as the mean of the instances' ``mssd_recall`` (x100).
FIGURE_COLUMNS: dict[str, str] = {
    "add_auc": "add", "adds_auc": "adds", "add_or_adds_auc": "add_or_adds",
    "add_lt_1cm": "add", "add_lt_2cm": "add", "adds_lt_1cm": "adds", "adds_lt_2cm": "adds",
    "add_or_adds_lt_1cm": "add_or_adds", "add_or_adds_lt_2cm": "add_or_adds",
    "rot_err_median": "rot_err_deg", "rot_err_sym_median": "rot_err_sym_deg",
    "rot_err_shape_median": "rot_err_shape_deg", "trans_err_median": "trans_err",
    "mssd_ar": "mssd_recall",
}  # fmt: skip


def _make_figure(key: str, column: str) -> Callable[[Mapping[str, np.ndarray]], np.ndarray]:
    if key.endswith("_auc"):
        return _auc(column)
    if "_lt_" in key:
        return _rate(column, float(key.rsplit("_lt_", 1)[1].removesuffix("cm")) / 100.0)
    if key.endswith("_ar"):
        return _mean_percent(column)
    return _median(column)


FIGURES: dict[str, Callable[[Mapping[str, np.ndarray]], np.ndarray]] = {
    key: _make_figure(key, column) for key, column in FIGURE_COLUMNS.items()
}


@dataclass(frozen=True)
class Interval:
    """A figure (mean over seeds) with its bootstrap interval; ``seeds``/``instances`` used."""

    mean: float
    lo: float
    hi: float
    seeds: int
    instances: int

    @property
    def includes_zero(self) -> bool:
        return self.lo <= 0.0 <= self.hi


Columns = Mapping[str, np.ndarray]


def _figure_fn(key: str) -> Callable[[Mapping[str, np.ndarray]], np.ndarray]:
    if key not in FIGURES:
        raise KeyError(f"no bootstrap for figure {key!r}; known: {sorted(FIGURES)}")
    return FIGURES[key]


def _check_aligned(runs: Sequence[Columns], what: str) -> int:
    if not runs:
        raise ValueError(f"{what}: no runs")
    sizes = {len(next(iter(r.values()))) for r in runs}
    if len(sizes) != 1:
        raise ValueError(f"{what}: runs scored different numbers of test instances {sorted(sizes)}")
    return sizes.pop()


def _figure_draws(
    runs: Sequence[Columns], key: str, indices: np.ndarray, chunk: int = 250
) -> np.ndarray:
    """``(S, B)``: ``key`` of every run on each row of instance ``indices`` ``(B, n)``."""
    fn = _figure_fn(key)
    out = np.empty((len(runs), indices.shape[0]))
    for s, run in enumerate(runs):
        for start in range(0, indices.shape[0], chunk):
            rows = indices[start : start + chunk]
            out[s, start : start + chunk] = fn({c: np.asarray(v)[rows] for c, v in run.items()})
    return out


def _full(runs: Sequence[Columns], key: str) -> np.ndarray:
    """``(S,)``: ``key`` of every run on all its instances."""
    n = _check_aligned(runs, key)
    return _figure_draws(runs, key, np.arange(n)[None, :])[:, 0]


def _seed_weights(num_seeds: int, rng: np.random.Generator, resamples: int) -> np.ndarray:
    """``(B, S)`` how often each seed is drawn (with replacement), divided by ``S``."""
    draws = rng.integers(0, num_seeds, size=(resamples, num_seeds))
    counts = np.stack([(draws == s).sum(axis=1) for s in range(num_seeds)], axis=1)
    return counts / num_seeds


def _interval(
    point: float, draws: np.ndarray, seeds: int, instances: int, level: float
) -> Interval:
    tail = (1.0 - level) / 2.0 * 100.0
    lo, hi = np.percentile(draws, [tail, 100.0 - tail])
    return Interval(float(point), float(lo), float(hi), seeds, instances)


def bootstrap_figure(
    runs: Sequence[Columns],
    key: str,
    *,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    rng_seed: int = RNG_SEED,
) -> Interval:
    """Mean over seeds of figure ``key`` with its hierarchical bootstrap interval.

    Args:
        runs: one mapping per seed, column name -> ``(n,)`` per-instance values, the same ``n``
            instances in the same order in every run (:func:`align_runs`).
        key: a key of :data:`FIGURES`.
    """
    n = _check_aligned(runs, key)
    rng = np.random.default_rng(rng_seed)
    indices = rng.integers(0, n, size=(resamples, n))
    weights = _seed_weights(len(runs), rng, resamples)
    per_seed = _figure_draws(runs, key, indices)  # (S, B)
    draws = (weights * per_seed.T).sum(axis=1)
    return _interval(_full(runs, key).mean(), draws, len(runs), n, level)


def bootstrap_difference(
    runs_a: Sequence[Columns],
    runs_b: Sequence[Columns],
    key: str,
    *,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    rng_seed: int = RNG_SEED,
) -> Interval:
    """Paired ``key(A) - key(B)``: ``runs_a[s]`` and ``runs_b[s]`` share seed ``s`` and the
    test instances (aligned as in :func:`bootstrap_figure`)."""
    if len(runs_a) != len(runs_b):
        raise ValueError(
            f"paired difference needs the same seeds, got {len(runs_a)} and {len(runs_b)}"
        )
    n = _check_aligned([*runs_a, *runs_b], key)
    rng = np.random.default_rng(rng_seed)
    indices = rng.integers(0, n, size=(resamples, n))
    weights = _seed_weights(len(runs_a), rng, resamples)
    diff = _figure_draws(runs_a, key, indices) - _figure_draws(runs_b, key, indices)
    draws = (weights * diff.T).sum(axis=1)
    point = (_full(runs_a, key) - _full(runs_b, key)).mean()
    return _interval(point, draws, len(runs_a), n, level)


def bootstrap_difference_of_differences(
    high: tuple[Sequence[Columns], Sequence[Columns]],
    low: tuple[Sequence[Columns], Sequence[Columns]],
    key: str,
    *,
    resamples: int = RESAMPLES,
    level: float = LEVEL,
    rng_seed: int = RNG_SEED,
) -> Interval:
    """``(A - B) at high - (A - B) at low``: each pair as in :func:`bootstrap_difference`, the two
    swept values' instances resampled independently, their seeds jointly (seed ``s`` at both)."""
    (a_hi, b_hi), (a_lo, b_lo) = high, low
    if not len(a_hi) == len(b_hi) == len(a_lo) == len(b_lo):
        raise ValueError("a difference of differences needs the same seeds in all four cells")
    n_hi = _check_aligned([*a_hi, *b_hi], key)
    n_lo = _check_aligned([*a_lo, *b_lo], key)
    rng = np.random.default_rng(rng_seed)
    idx_hi = rng.integers(0, n_hi, size=(resamples, n_hi))
    idx_lo = rng.integers(0, n_lo, size=(resamples, n_lo))
    weights = _seed_weights(len(a_hi), rng, resamples)
    diff = (_figure_draws(a_hi, key, idx_hi) - _figure_draws(b_hi, key, idx_hi)) - (
        _figure_draws(a_lo, key, idx_lo) - _figure_draws(b_lo, key, idx_lo)
    )
    draws = (weights * diff.T).sum(axis=1)
    point = ((_full(a_hi, key) - _full(b_hi, key)) - (_full(a_lo, key) - _full(b_lo, key))).mean()
    return _interval(point, draws, len(a_hi), n_hi + n_lo, level)


def align_runs(runs: Sequence[Columns], what: str = "runs") -> list[dict[str, np.ndarray]]:
    """The runs restricted to, and ordered by, their shared instances (``frame``, ``obj_id``).

    Raises ``ValueError`` when the runs scored different test instances: their figures are not
    paired, and pairing on the overlap would silently change what the cells mean.
    """
    keyed = []
    for run in runs:
        keys = list(zip(np.asarray(run["frame"]).tolist(), np.asarray(run["obj_id"]).tolist()))
        if len(set(keys)) != len(keys):
            raise ValueError(f"{what}: an instance (frame, obj_id) appears twice in one run")
        keyed.append(keys)
    reference = sorted(keyed[0]) if keyed else []
    for keys in keyed[1:]:
        if sorted(keys) != reference:
            raise ValueError(f"{what}: the runs were scored on different test instances")
    out = []
    for run, keys in zip(runs, keyed):
        order = np.array(sorted(range(len(keys)), key=keys.__getitem__), dtype=np.int64)
        out.append({c: np.asarray(v)[order] for c, v in run.items()})
    return out


def verdict(difference: Interval, higher_is_better: bool = True) -> str:
    """How a measured ``better - than`` difference reads against a claim that ``better`` is
    better: ``reproduced`` (interval on the claim's side of 0), ``not reproduced (reversed)``
    (on the other side), or ``within noise (undecided)`` (the interval includes 0)."""
    lo, hi = (
        (difference.lo, difference.hi) if higher_is_better else (-difference.hi, -difference.lo)
    )
    if lo > 0:
        return "reproduced"
    if hi < 0:
        return "not reproduced (reversed)"
    return "within noise (undecided)"
