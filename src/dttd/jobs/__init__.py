"""What the entry points do, as functions of a composed config: ``run.train`` and
``run.evaluate`` (``src/train.py``, ``src/eval.py``), ``robustness.robustness`` (``src/robustness.py``),
and the console output of a run. The top layer of the package: it builds on every other."""
