"""Pose metrics: ADD, ADD-S, ADD(S), VOC-style AUC and threshold rates (docs/REFERENCE.md section 3).

``dttd.metrics.functional`` has the pure torch functions; ``PoseMetrics`` accumulates them over an
evaluation (DDP-safe) and returns the pooled, per-object and mean-of-objects tables;
``dttd.metrics.spec`` is the table of reported figures (label, decimals, unit, direction).
BOP's scores (docs/BOP_SCORES.md): MSSD and MSPD in ``functional``, VSD in ``dttd.metrics.vsd``
with the point-splat depth renderer of ``dttd.metrics.render``.
"""

from dttd.metrics.functional import accuracy_curve, add, add_or_adds, adds, auc, rate
from dttd.metrics.plot import plot_accuracy_curves
from dttd.metrics.pose import PoseMetrics, flatten_metrics
from dttd.metrics.spec import METRICS, MetricSpec, metric

__all__ = [
    "METRICS",
    "MetricSpec",
    "PoseMetrics",
    "accuracy_curve",
    "add",
    "add_or_adds",
    "adds",
    "auc",
    "flatten_metrics",
    "metric",
    "plot_accuracy_curves",
    "rate",
]
