"""Serving: keeping a live history cache current and answering candidate batches over it."""

from nwm_core.serving.intake import FrameSampler, OdometryBuffer, StreamCopies
from nwm_core.serving.predictor import HistorySnapshot, Plan, Prediction, Predictor

__all__ = ["FrameSampler", "HistorySnapshot", "OdometryBuffer", "Plan", "Prediction", "Predictor", "StreamCopies"]
