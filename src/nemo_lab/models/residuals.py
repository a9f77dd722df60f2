"""The Gaussian of a point forecaster's own errors.

A row without a distribution of its own (the RNN point rows, Const-Vel) or without modes of its
own (those, ridge, Kalman) is given one from its errors on the training split: per step and
Gaussian pair the second moment of (truth - forecast), not centred (a bias is part of the
error). With it such a row has a predictive distribution (NLL and coverage like every other
row, its scale fitted on validation like theirs) and K guesses like the sampling rows:
x^k_t = forecast_t + tau L_t eps^k, one standard-normal eps per guess and pair shared by all
its steps (a coherent trajectory, as the per-mode sampler draws), guess 0 the forecast itself.
"""

from __future__ import annotations

import torch
from torch import nn


class ResidualGaussian(nn.Module):
    """Per step and pair, the Cholesky factor of the errors' second moment (physical units).

    ``drawn``: the pairs the guesses vary (boxes: the centre; the size keeps the forecast's,
    as the learned rows draw it)."""

    def __init__(self, steps: int, pairs: int, drawn: int):
        super().__init__()
        self.pairs, self.drawn = pairs, drawn
        self.register_buffer("chol", torch.zeros(steps, pairs, 2, 2))
        self.register_buffer("fitted", torch.zeros((), dtype=torch.bool))

    def fit(self, errors: torch.Tensor) -> None:
        """``errors`` (N, T, 2 * pairs): truth - forecast on the training split."""
        n, steps, width = errors.shape
        pairs = errors.double().reshape(n, steps, width // 2, 2)
        second = torch.einsum("ntpi,ntpj->tpij", pairs, pairs) / max(1, n)
        jitter = 1e-9 * torch.eye(2, dtype=second.dtype)
        self.chol.copy_(torch.linalg.cholesky(second + jitter).to(self.chol))
        self.fitted.fill_(True)

    def covs(self, batch: int, modes: int = 1) -> torch.Tensor:
        """(batch, modes, T, pairs, 2, 2) covariances, the same for every sample."""
        cov = self.chol @ self.chol.transpose(-1, -2)
        return cov.expand(batch, modes, *cov.shape)

    def draws(self, means: torch.Tensor, modes: int, scales: torch.Tensor) -> torch.Tensor:
        """(B, modes, T, 2 * pairs) guesses around ``means`` (B, 1, T, 2 * pairs), each drawn
        pair's spread times its ``scales`` (pairs,) (the validation-fitted temperatures);
        guess 0 is ``means`` itself."""
        batch, _, steps, width = means.shape
        eps = torch.randn(batch, modes, 1, self.pairs, 2, 1, dtype=means.dtype, device=means.device)
        eps[:, 0] = 0.0
        eps[:, :, :, self.drawn :] = 0.0
        chol = self.chol.to(means) * scales.to(means)[None, :, None, None]
        offsets = (chol @ eps).squeeze(-1).reshape(batch, modes, steps, width)
        return means + offsets
