"""nemo_lab: egocentric future forecasting with noisy ego priors (NEMO, Malla et al.)."""

__version__ = "0.1.0"
