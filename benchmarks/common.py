"""Shared helpers for the benchmarks: repeated timing, peak memory, and one result table.

Every ``benchmarks/bench_*.py`` exposes ``run(quick: bool = False) -> list[Row]`` and can also be
run on its own (``python benchmarks/bench_x.py``). ``benchmarks/run_all.py`` (``make bench``) runs
them all and prints one table. Benchmarks report medians and spreads over repeated runs and ratios
against a reference measured in the same run; they never assert on time.
"""

from __future__ import annotations

import gc
import os
import resource
import statistics
import threading
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field

import psutil


@dataclass
class Row:
    benchmark: str  # e.g. "adds"
    case: str  # e.g. "per-pose KD-tree (reference)"
    median: float  # seconds unless ``unit`` says otherwise
    spread: float = float("nan")  # interquartile range, same unit
    unit: str = "s"
    repeats: int = 0
    peak_mem_mb: float = float("nan")  # peak RSS growth during the case
    ratio: float = float("nan")  # reference / this (speed-up), or as ``note`` says
    note: str = ""
    extra: dict = field(default_factory=dict)

    def as_dict(self) -> dict:
        return asdict(self)


def iqr(values: list[float]) -> float:
    """Interquartile range of repeated timings (the full range below 4 values)."""
    if len(values) < 4:
        return max(values) - min(values)
    q = statistics.quantiles(values, n=4)
    return q[2] - q[0]


def time_repeated(
    fn: Callable[[], object], repeats: int = 5, warmup: int = 1
) -> tuple[float, float, list[float]]:
    """Run ``fn`` ``warmup + repeats`` times; return (median, IQR, all timings) in seconds."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        gc.collect()
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), iqr(times), times


class PeakMemory:
    """Context manager sampling this process's RSS every few ms; ``.peak_mb`` = peak growth."""

    def __init__(self, interval_s: float = 0.002):
        self.interval_s = interval_s
        self._proc = psutil.Process(os.getpid())
        self.peak_mb = float("nan")

    def __enter__(self) -> PeakMemory:
        gc.collect()
        self._base = self._proc.memory_info().rss
        self._peak = self._base
        self._stop = threading.Event()

        def sample():
            while not self._stop.is_set():
                self._peak = max(self._peak, self._proc.memory_info().rss)
                time.sleep(self.interval_s)

        self._thread = threading.Thread(target=sample, daemon=True)
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()
        self._peak = max(self._peak, self._proc.memory_info().rss)
        self.peak_mb = (self._peak - self._base) / 2**20


def max_rss_mb() -> float:
    """Lifetime peak RSS of this process in MiB (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def format_table(rows: list[Row]) -> str:
    """Plain-text table of rows, one line each."""
    header = ["benchmark", "case", "median", "IQR", "unit", "n", "peak MB", "ratio", "note"]
    body = [
        [
            r.benchmark,
            r.case,
            f"{r.median:.4g}",
            f"{r.spread:.2g}",
            r.unit,
            str(r.repeats),
            "" if r.peak_mem_mb != r.peak_mem_mb else f"{r.peak_mem_mb:.0f}",
            "" if r.ratio != r.ratio else f"{r.ratio:.2f}x",
            r.note,
        ]
        for r in rows
    ]
    widths = [
        max(len(h), *(len(b[i]) for b in body)) if body else len(h) for i, h in enumerate(header)
    ]
    lines = ["  ".join(h.ljust(w) for h, w in zip(header, widths))]
    lines.append("  ".join("-" * w for w in widths))
    lines += ["  ".join(c.ljust(w) for c, w in zip(b, widths)) for b in body]
    return "\n".join(lines)
