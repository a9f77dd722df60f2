"""What the models return: ``StreamOutput`` (a stream's decoded modes, normalised units, as the
model works with them) and ``Forecast`` (K trajectories per agent in physical units, what every
forecaster, learned or baseline, hands to the tasks and metrics)."""

from __future__ import annotations

from dataclasses import dataclass, replace

import torch

from nemo_lab.core.gaussian import Bivariate, mixture_moments

# The fewest modes whose spread alone is a 2-D distribution: the covariance of K points has rank
# at most K - 1 (one mode: a point, two: a line; each had scored the NLL of a collapsed ellipse).
MODES_FOR_A_SPREAD = 3


@dataclass(frozen=True)
class StreamOutput:
    """A stream's decoded modes in normalised units, folded as (B * K, T, D). A mixture head
    (``models.mixture``) adds its components' ``logits`` (B, M; training, the K = M components
    as decoded) or the modes' ``probabilities`` (B, K; a forecast, modes by probability)."""

    values: torch.Tensor
    means: torch.Tensor
    dists: tuple[Bivariate, ...] | None
    modes: int
    logits: torch.Tensor | None = None
    probabilities: torch.Tensor | None = None


@dataclass(frozen=True)
class Forecast:
    """K modes of a forecast, physical units (ego: m/s, rad/s; boxes: px, xyxy corners aside).

    - ``values`` (B, K, T, D): each mode's trajectory (sampled values where the row samples).
    - ``means`` (B, K, T, D): each mode's per-step mean.
    - ``covs`` (B, K, T, P, 2, 2) or None: each mode's per-step aleatoric covariance of the P
      Gaussian pairs (ego: (v, yaw rate); boxes: centre, then size).
    - ``modes_differ``: whether the K modes differ (dropout masks and/or Gaussian draws);
    - ``probabilities`` (B, K) or None: what the forecaster gives each mode (a mixture head's
      weights); None means equal weights.
    - ``distinct_modes``: how many of the K modes' means differ where fewer can (modes that
      share dropout masks, ``sampler.masks``: mode k has mask k mod N); None: all of them.
    """

    values: torch.Tensor
    means: torch.Tensor
    covs: torch.Tensor | None
    modes_differ: bool
    probabilities: torch.Tensor | None = None
    distinct_modes: int | None = None

    @property
    def has_distribution(self) -> bool:
        """Whether it is a predictive distribution: modes with covariances, or modes whose
        means differ and are enough to span a 2-D spread on their own (``MODES_FOR_A_SPREAD``:
        K = 1 or 2, or K modes of 1 or 2 dropout masks, are a point or a line)."""
        distinct = self.values.shape[1]
        if self.distinct_modes is not None:
            distinct = min(distinct, self.distinct_modes)
        return self.covs is not None or (self.modes_differ and distinct >= MODES_FOR_A_SPREAD)

    def predictive(self, pair: int = 0) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Eq. 4 over the K modes (weighted by their probabilities, where given) for Gaussian
        pair ``pair``: mean (B, T, 2), cov (B, T, 2, 2).

        None without a distribution (``has_distribution``: no uncertainty to report).
        """
        if not self.has_distribution:
            return None
        means = self.means[..., 2 * pair : 2 * pair + 2]
        covs = None if self.covs is None else self.covs[..., pair, :, :]
        return mixture_moments(means, covs, dim=1, weights=self.probabilities)

    def mode_scores(self, min_variance: float) -> torch.Tensor:
        """(B, K) log-likelihood of each mode's own trajectory (its first pair, e.g. the box
        centre) under the forecast's predictive distribution (Eq. 4 over the K modes, each step
        a 2-D normal with ``min_variance`` added): how typical the model itself finds a mode.
        The model's own ranking of its modes (highest first); ties for deterministic rows. A
        forecast that gives its modes probabilities is ranked by them."""
        if self.probabilities is not None:
            return torch.log(self.probabilities.clamp_min(1e-12))
        predictive = self.predictive(0)
        batch, modes = self.values.shape[:2]
        if predictive is None or modes == 1:
            return torch.zeros(batch, modes, dtype=self.values.dtype, device=self.values.device)
        mean, cov = predictive
        dist = Bivariate.from_moments(mean[:, None], cov[:, None], min_variance)
        return -dist.nll(self.values[..., :2]).sum(-1)

    def first(self, modes: int) -> Forecast:
        """The first ``modes`` modes (a forecast's modes are exchangeable draws, mode 0 aside:
        the first K of a 20-mode forecast are a K-mode forecast)."""
        if modes >= self.values.shape[1]:
            return self
        probabilities = self.probabilities
        if probabilities is not None:
            probabilities = probabilities[:, :modes]
            probabilities = probabilities / probabilities.sum(1, keepdim=True)
        covs = None if self.covs is None else self.covs[:, :modes]
        return replace(
            self,
            values=self.values[:, :modes],
            means=self.means[:, :modes],
            covs=covs,
            probabilities=probabilities,
        )

    def scaled(self, scale: torch.Tensor) -> Forecast:
        """The same forecast with every coordinate multiplied by ``scale`` (D,) (e.g. from the
        image geometry a model was trained in to the geometry of the data at hand)."""
        covs = None
        if self.covs is not None:
            pairs = scale.reshape(-1, 2)[: self.covs.shape[-3]]  # (P, 2)
            covs = self.covs * (pairs[:, :, None] * pairs[:, None, :])
        return replace(self, values=self.values * scale, means=self.means * scale, covs=covs)
