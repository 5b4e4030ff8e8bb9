"""Pose metrics: ADD, ADD-S, ADD(S), VOC-style AUC and threshold rates (docs/REFERENCE.md section 3).

``dttd.metrics.functional`` has the pure torch functions; ``PoseMetrics`` accumulates them over an
evaluation (DDP-safe) and returns the pooled, per-object and mean-of-objects tables.
"""

from dttd.metrics.functional import accuracy_curve, add, add_s, adds, auc, rate
from dttd.metrics.plot import plot_accuracy_curves
from dttd.metrics.pose import PoseMetrics, flatten_metrics

__all__ = [
    "PoseMetrics",
    "accuracy_curve",
    "add",
    "add_s",
    "adds",
    "auc",
    "flatten_metrics",
    "plot_accuracy_curves",
    "rate",
]
