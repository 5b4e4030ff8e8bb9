"""Run every ``benchmarks/bench_*.py`` and print one table (``make bench``).

Usage: ``python benchmarks/run_all.py [--quick] [--only NAME ...] [--json PATH]``.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
import traceback
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from common import Row, format_table  # noqa: E402


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--quick", action="store_true", help="fewer repeats and smaller cases")
    p.add_argument("--only", nargs="*", default=None, help="benchmark file stems, e.g. bench_adds")
    p.add_argument("--json", type=Path, default=None, help="also write the rows as JSON here")
    args = p.parse_args()
    rows: list[Row] = []
    failed = []
    for path in sorted(HERE.glob("bench_*.py")):
        if args.only and path.stem not in args.only:
            continue
        print(f"== {path.stem}", flush=True)
        spec = importlib.util.spec_from_file_location(path.stem, path)
        mod = importlib.util.module_from_spec(spec)
        try:
            spec.loader.exec_module(mod)
            new = mod.run(quick=args.quick)
            print(format_table(new), flush=True)
            rows += new
        except Exception:
            traceback.print_exc()
            failed.append(path.stem)
    print("\n== all benchmarks")
    print(format_table(rows))
    if args.json:
        args.json.write_text(json.dumps([r.as_dict() for r in rows], indent=1))
    if failed:
        print(f"\nFAILED: {', '.join(failed)}")
        return 1
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
