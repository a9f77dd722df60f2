"""Best-of-K displacement / FIOU and Gaussian calibration: pure functions plus thin
``torchmetrics.Metric`` classes that only hold state and synchronise it under DDP."""

from nemo_lab.metrics.classes import BestOfK, GaussianCalibration, MinErrorCurve

__all__ = ["BestOfK", "GaussianCalibration", "MinErrorCurve"]
