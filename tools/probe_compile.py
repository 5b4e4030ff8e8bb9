"""Does ``torch.compile`` make the main job's training step faster on this CPU?

    python tools/probe_compile.py [--steps 40]

Runs ``--steps`` training steps of the main job's configuration (the real DataModule and
LightningModule, ``benchmarks/bench_train_step.py``'s harness) twice: as shipped, and with the
network's ``forward`` wrapped in ``torch.compile`` (inductor, static shapes). Prints each step's
time, so the compilations (the first step, and again for every new batch shape) show beside
the steady state; the median of the steps after the first compilation is the figure to compare.
Takes several minutes on 2 cores (the compilations).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "benchmarks"))


def run(compiled: bool, steps: int) -> tuple[float, list[float]]:
    """(wall seconds, per-step seconds) of ``steps`` training steps."""
    import torch

    import bench_train_step as bench
    from dttd.lit import module as lit_module

    configure = lit_module.DTTDLitModule.configure_model

    def configure_compiled(self) -> None:
        configure(self)
        if not getattr(self, "_probe_compiled", False):
            self._probe_compiled = True
            self.net.forward = torch.compile(self.net.forward, dynamic=False)

    if compiled:
        lit_module.DTTDLitModule.configure_model = configure_compiled  # type: ignore[method-assign]
    try:
        t0 = time.perf_counter()
        timer = bench.train_steps([], steps)
        return time.perf_counter() - t0, [s["total"] for s in timer.steps]
    finally:
        lit_module.DTTDLitModule.configure_model = configure  # type: ignore[method-assign]


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--steps", type=int, default=40, help="training steps per variant")
    a = p.parse_args(argv)
    for compiled in (False, True):
        wall, steps = run(compiled, a.steps)
        slow = [i for i, s in enumerate(steps) if s > 5 * statistics.median(steps)]
        steady = [s for i, s in enumerate(steps) if i not in slow][3:]
        print(f"{'compiled' if compiled else 'eager   '}: {wall:.0f} s for {a.steps} steps; "
              f"steady-state median {statistics.median(steady):.3f} s/step; "
              f"compilations at steps {slow} ({sum(steps[i] for i in slow):.0f} s)")  # fmt: skip


if __name__ == "__main__":
    main()
