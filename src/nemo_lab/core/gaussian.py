"""The one bivariate Gaussian: parameters, NLL with correlation, sampling, and Eq. 4. Heads
build it from raw numbers (``from_raw``), metrics from a mean and covariance (``from_moments``);
both score with the same ``nll`` and ``mahalanobis_sq``.

A head emits five raw numbers per pair ``(mu_1, mu_2, s_1, s_2, r)``: sigma = exp(s) with s
clamped to [LOG_SIGMA_MIN, LOG_SIGMA_MAX], rho = RHO_MAX * tanh(r), so the NLL stays finite
however the raw numbers drift. Eq. 2 of the paper with the correlation term:

    NLL = log(2 pi) + log s1 + log s2 + 0.5 log(1 - rho^2)
          + (z1^2 - 2 rho z1 z2 + z2^2) / (2 (1 - rho^2)),   z_i = (y_i - mu_i) / s_i
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import torch

LOG_SIGMA_MIN = -7.0
LOG_SIGMA_MAX = 7.0
RHO_MAX = 0.99
RAW_SIZE = 5
# What fits a Gaussian head's means (``Bivariate.loss``): the beta-NLL, or squared error with
# the spread by the NLL at the detached means.
MEAN_LOSSES = ("nll", "mse")


def mean_outputs(pairs: int) -> torch.Tensor:
    """Which of ``pairs`` raw parameter blocks' outputs (RAW_SIZE * pairs,) are means."""
    block = torch.zeros(RAW_SIZE, dtype=torch.bool)
    block[:2] = True
    return block.repeat(pairs)


@dataclass(frozen=True)
class Bivariate:
    """Per-element bivariate normal: ``mu`` (..., 2), ``sigma`` (..., 2), ``rho`` (...)."""

    mu: torch.Tensor
    sigma: torch.Tensor
    rho: torch.Tensor

    @classmethod
    def from_raw(cls, raw: torch.Tensor) -> Bivariate:
        """Raw head output (..., 5) -> distribution, clamped as the module docstring says."""
        if raw.shape[-1] != RAW_SIZE:
            raise ValueError(f"raw Gaussian parameters need a last dimension of 5, got {raw.shape}")
        log_sigma = raw[..., 2:4].clamp(LOG_SIGMA_MIN, LOG_SIGMA_MAX)
        return cls(raw[..., 0:2], torch.exp(log_sigma), RHO_MAX * torch.tanh(raw[..., 4]))

    def nll(self, y: torch.Tensor) -> torch.Tensor:
        """Negative log-likelihood of ``y`` (..., 2), elementwise (...)."""
        one_minus = 1.0 - self.rho**2
        return (
            math.log(2 * math.pi)
            + torch.log(self.sigma).sum(-1)
            + 0.5 * torch.log(one_minus)
            + 0.5 * self._quad(y, one_minus)
        )

    def weighted_nll(self, y: torch.Tensor, beta: float) -> torch.Tensor:
        """The beta-NLL training loss (Seitzer et al., ICLR 2022), elementwise: the NLL times
        the distribution's spread det(Sigma)^(beta / 2), held constant (no gradient). beta = 0
        is the NLL; beta > 0 stops large-sigma samples from opting out of fitting the mean."""
        if beta == 0:
            return self.nll(y)
        spread = (self.sigma.prod(-1) * torch.sqrt(1.0 - self.rho**2)).detach()
        return self.nll(y) * spread**beta

    def decoupled_loss(self, y: torch.Tensor) -> torch.Tensor:
        """The mean fitted by squared error, the spread by the NLL of ``y`` (..., 2) at the
        mean held constant, elementwise: nothing lets a sample with a large sigma fit its mean
        less (the NLL's down-weighting of hard samples, which ADE counts in full)."""
        fixed_mean = Bivariate(self.mu.detach(), self.sigma, self.rho)
        return (y - self.mu).pow(2).sum(-1) + fixed_mean.nll(y)

    def loss(self, y: torch.Tensor, mean_loss: str, beta: float) -> torch.Tensor:
        """The training loss of ``mean_loss`` (``MEAN_LOSSES``): ``"nll"`` (the beta-NLL,
        ``weighted_nll``) or ``"mse"`` (``decoupled_loss``)."""
        if mean_loss not in MEAN_LOSSES:
            raise ValueError(f"mean_loss must be one of {MEAN_LOSSES}, got {mean_loss!r}")
        if mean_loss != "nll":
            return self.decoupled_loss(y)
        return self.weighted_nll(y, beta)

    def covariance(self) -> torch.Tensor:
        """(..., 2, 2) covariance matrices."""
        s1, s2 = self.sigma[..., 0], self.sigma[..., 1]
        off = self.rho * s1 * s2
        return torch.stack([torch.stack([s1**2, off], -1), torch.stack([off, s2**2], -1)], -2)

    def cholesky(self) -> torch.Tensor:
        """(..., 2, 2) lower-triangular L with L L^T = covariance (what ``sample`` applies)."""
        s1, s2 = self.sigma[..., 0], self.sigma[..., 1]
        zero = torch.zeros_like(s1)
        rows = [
            torch.stack([s1, zero], -1),
            torch.stack([self.rho * s2, s2 * torch.sqrt(1 - self.rho**2)], -1),
        ]
        return torch.stack(rows, -2)

    def sample(self, noise: torch.Tensor | None = None) -> torch.Tensor:
        """Reparameterised draw (..., 2); differentiable in mu, sigma and rho."""
        eps = torch.randn_like(self.mu) if noise is None else noise
        s1, s2 = self.sigma[..., 0], self.sigma[..., 1]
        x1 = self.mu[..., 0] + s1 * eps[..., 0]
        x2 = self.mu[..., 1] + s2 * (
            self.rho * eps[..., 0] + torch.sqrt(1 - self.rho**2) * eps[..., 1]
        )
        return torch.stack([x1, x2], -1)

    @classmethod
    def from_moments(
        cls, mean: torch.Tensor, cov: torch.Tensor, min_variance: float = 0.0
    ) -> Bivariate:
        """The normal with ``mean`` (..., 2) and ``cov`` (..., 2, 2), ``min_variance`` added to
        both variances (a floor, so a collapsed covariance cannot make the NLL unbounded)."""
        var = torch.diagonal(cov, dim1=-2, dim2=-1) + min_variance
        sigma = var.clamp_min(1e-300).sqrt()
        rho = (cov[..., 0, 1] / (sigma[..., 0] * sigma[..., 1])).clamp(-1 + 1e-12, 1 - 1e-12)
        return cls(mean, sigma, rho)

    def mahalanobis_sq(self, y: torch.Tensor) -> torch.Tensor:
        """Squared Mahalanobis distance of ``y`` (..., 2), elementwise (...)."""
        return self._quad(y, 1.0 - self.rho**2)

    def _quad(self, y: torch.Tensor, one_minus_rho_sq: torch.Tensor) -> torch.Tensor:
        z = (y - self.mu) / self.sigma
        return (
            z[..., 0] ** 2 - 2 * self.rho * z[..., 0] * z[..., 1] + z[..., 1] ** 2
        ) / one_minus_rho_sq

    def affine(self, scale: torch.Tensor, shift: torch.Tensor) -> Bivariate:
        """The distribution of ``y * scale + shift`` for a per-axis positive ``scale`` (2,)."""
        return Bivariate(self.mu * scale + shift, self.sigma * scale, self.rho)


def mixture_moments(
    means: torch.Tensor,
    covs: torch.Tensor | None,
    dim: int = 1,
    weights: torch.Tensor | None = None,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Eq. 4: mean and total covariance over N samples along ``dim``.

    ``means`` (..., N, ..., 2) are the N dropout samples' predictions and ``covs`` their
    aleatoric covariances (..., N, ..., 2, 2) or None for point predictions. Returns the mean
    and ``E[(y - mu)(y - mu)^T] + E[Sigma]`` (the epistemic spread plus the mean aleatoric
    part). Centred first: ``E[y y^T] - mu mu^T`` cancels catastrophically for modes that nearly
    agree far from the origin (boxes at 1000 px) and can come out indefinite. ``weights``
    (the dimensions of ``means`` up to ``dim`` inclusive, summing to 1 along ``dim``): the
    samples' probabilities (a mixture head's), None for equal ones.
    """

    def average(x: torch.Tensor) -> torch.Tensor:
        """The (weighted) mean over the N samples of ``x`` (..., N, ...)."""
        if weights is None:
            return x.mean(dim)
        w = weights.to(x).reshape(*weights.shape, *[1] * (x.dim() - weights.dim()))
        return (w * x).sum(dim)

    mu = average(means)
    centred = means - mu.unsqueeze(dim)
    total = average(centred.unsqueeze(-1) * centred.unsqueeze(-2))
    if covs is not None:
        total = total + average(covs)
    return mu, total
