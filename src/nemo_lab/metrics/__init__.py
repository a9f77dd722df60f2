"""Metrics: pure functions (``functional``), thin ``torchmetrics.Metric`` classes that only
hold state and synchronise it under DDP (``classes``), and the one table of what
``metrics.json`` holds (``registry``)."""

from nemo_lab.metrics.classes import BestOfK, GaussianCalibration, MinErrorCurve, Pair, Scored

__all__ = ["BestOfK", "GaussianCalibration", "MinErrorCurve", "Pair", "Scored"]
