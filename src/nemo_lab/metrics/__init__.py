"""Metrics: pure functions (``functional``), thin ``torchmetrics.Metric`` classes that only
hold state and synchronise it under DDP (``classes``: displacement and overlap;
``distribution``: the predictive distribution's scores), and the one table of what
``metrics.json`` holds (``registry``)."""

from nemo_lab.metrics.classes import BestOfK, MinErrorCurve, Pair, Scored
from nemo_lab.metrics.distribution import GaussianCalibration

__all__ = ["BestOfK", "GaussianCalibration", "MinErrorCurve", "Pair", "Scored"]
