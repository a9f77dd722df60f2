"""What every forecaster returns: K trajectories per agent, in physical units."""

from __future__ import annotations

from dataclasses import dataclass

import torch

from nemo_lab.core.gaussian import mixture_moments


@dataclass(frozen=True)
class Forecast:
    """K modes of a forecast, physical units (ego: m/s, rad/s; boxes: px, xyxy corners aside).

    - ``values`` (B, K, T, D): each mode's trajectory (sampled values where the row samples).
    - ``means`` (B, K, T, D): each mode's per-step mean.
    - ``covs`` (B, K, T, P, 2, 2) or None: each mode's per-step aleatoric covariance of the P
      Gaussian pairs (ego: (v, yaw rate); boxes: centre, then size).
    - ``stochastic``: whether the K modes differ (dropout masks and/or Gaussian draws).
    """

    values: torch.Tensor
    means: torch.Tensor
    covs: torch.Tensor | None
    stochastic: bool

    def predictive(self, pair: int = 0) -> tuple[torch.Tensor, torch.Tensor] | None:
        """Eq. 4 over the K modes for Gaussian pair ``pair``: mean (B, T, 2), cov (B, T, 2, 2).

        None for a deterministic forecast without covariance (no uncertainty to report).
        """
        if self.covs is None and not self.stochastic:
            return None
        means = self.means[..., 2 * pair : 2 * pair + 2]
        covs = None if self.covs is None else self.covs[..., pair, :, :]
        return mixture_moments(means, covs, dim=1)
