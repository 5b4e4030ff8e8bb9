"""Inference outside training: a trained model as a function of arrays
(:class:`~dttd.inference.predictor.PosePredictor`) and its export (:mod:`dttd.inference.export`)."""

from dttd.inference.predictor import ObjectPose, PosePredictor, PredictorError

__all__ = ["ObjectPose", "PosePredictor", "PredictorError"]
