"""Recorded wall times of the finished sweep jobs, per row, and the total.

    python tools/sweep_wall_times.py [--root outputs/sweeps/cpu]

Reads every ``<root>/jobs/<key>/job.json`` (what the runner recorded: row, seed, seconds,
start) and prints, per row label, the number of finished jobs, the median, range and sum of
their seconds, then the sum over all of them: the job time a run from nothing needs, to be
divided by the number of jobs that ran at once (``--workers``; the seconds were measured with
that many at once). Every finished job on disk counts, also jobs no sweep uses any more;
`python -m dttd.reports estimate` gives the figure of the current sweeps alone ("From nothing").
Rows of different sweeps that are the same job count once (one key).
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--root", type=Path, default=REPO / "outputs" / "sweeps" / "cpu")
    args = p.parse_args()
    by_row: dict[str, list[float]] = {}
    for record_path in sorted(args.root.glob("jobs/*/job.json")):
        try:
            record = json.loads(record_path.read_text())
        except (OSError, json.JSONDecodeError) as err:
            print(f"skipped {record_path}: {err}", file=sys.stderr)
            continue
        if record.get("status") == "done" and record.get("seconds"):
            by_row.setdefault(str(record.get("row")), []).append(float(record["seconds"]))
    if not by_row:
        print(f"no finished job under {args.root}/jobs/", file=sys.stderr)
        return 1
    print("| row | jobs | median s | min-max s | sum min |\n|---|---|---|---|---|")
    for row, seconds in sorted(by_row.items()):
        print(f"| {row} | {len(seconds)} | {statistics.median(seconds):.0f} | "
              f"{min(seconds):.0f}-{max(seconds):.0f} | {sum(seconds) / 60:.1f} |")  # fmt: skip
    total = [s for seconds in by_row.values() for s in seconds]
    print(f"\n{len(total)} jobs, {sum(total) / 3600:.2f} h of job time "
          f"({sum(total) / 7200:.2f} h two at a time)")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
