"""Scores of a forecast's predictive distribution: the one normal of Eq. 4 per Gaussian pair
(NLL, coverage raw and under the pair's temperature, per-step reliability) and Eq. 4's mixture
itself (its NLL). ``SummedMetric``s like the displacement metrics of ``classes``."""

from __future__ import annotations

import torch

from nemo_lab.metrics.classes import Scored, SummedMetric
from nemo_lab.metrics.functional import COVERAGE_LEVELS, calibration, mixture_nll


class GaussianCalibration(SummedMetric):
    """The predictive distribution of Eq. 4 (one normal per Gaussian pair, its standard
    deviations scaled by the pair's one validation-fitted temperature): the mean NLL of the
    truth, summed over the pairs (the box's centre plus its size); for the first pair the share
    of true points inside the ellipse of every ``COVERAGE_LEVELS`` level, with that
    temperature and without it (``raw``), and each step's coverage (``reliability()``).
    ``min_variance`` is added to both variances before scoring, so a collapsed covariance cannot
    make the NLL unbounded."""

    higher_is_better = None

    def __init__(self, min_variance: float = 1e-9, pairs: int = 1, groups: int = 0, **kwargs):
        if min_variance <= 0:
            raise ValueError(f"min_variance must be positive, got {min_variance}")
        self.min_variance = min_variance
        self.pairs = pairs
        levels = range(len(COVERAGE_LEVELS))
        self.VALUES = (
            *(f"nll_{i}" for i in range(pairs)),
            *(f"inside_{j}" for j in levels),
            *(f"raw_inside_{j}" for j in levels),
        )
        super().__init__(groups, **kwargs)
        self.add_state("step_inside", default=torch.zeros(0), dist_reduce_fx="sum")
        self.add_state("step_count", default=torch.zeros(0), dist_reduce_fx="sum")

    def applies(self, scored: Scored) -> bool:
        return bool(scored.pairs)

    def values(self, scored: Scored) -> dict[str, torch.Tensor]:
        if len(scored.pairs) != self.pairs:
            raise ValueError(f"expected {self.pairs} Gaussian pairs, got {len(scored.pairs)}")
        out = {}
        for i, pair in enumerate(scored.pairs):
            if pair.mean.shape != pair.target.shape or pair.cov.shape != (*pair.mean.shape, 2):
                raise ValueError(
                    f"expected mean (..., 2), cov (..., 2, 2), target like mean; got "
                    f"{tuple(pair.mean.shape)}, {tuple(pair.cov.shape)}, {tuple(pair.target.shape)}"
                )
            mean, cov, target = pair.mean.double(), pair.cov.double(), pair.target.double()
            nll, inside = calibration(mean, cov, target, self.min_variance, pair.temperature)
            out[f"nll_{i}"] = nll
            if i == 0:
                _, raw = calibration(mean, cov, target, self.min_variance, 1.0)
                for j in range(len(COVERAGE_LEVELS)):
                    out[f"inside_{j}"], out[f"raw_inside_{j}"] = inside[j], raw[j]
                self._steps(inside)
        return out

    def _steps(self, inside: torch.Tensor) -> None:
        """Per level and step: how many true points were inside (for the reliability figure);
        ``inside`` is (levels, B, T) (or (levels, B): one step)."""
        inside = inside if inside.ndim == 3 else inside[..., None]
        per_step = inside.double().sum(1)  # (levels, T)
        count = torch.full((inside.shape[-1],), float(inside.shape[1]), dtype=torch.float64)
        if self.step_inside.numel() == 0:
            self.step_inside = torch.zeros_like(per_step)
            self.step_count = torch.zeros_like(count)
        self.step_inside += per_step
        self.step_count += count

    def derived(self, means: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        total = means["nll_0"]
        for i in range(1, self.pairs):
            total = total + means[f"nll_{i}"]
        out = {"nll": total}
        for prefix, name in (("inside", "coverage"), ("raw_inside", "coverage_raw")):
            shares = [means[f"{prefix}_{j}"] for j in range(len(COVERAGE_LEVELS))]
            out[f"{name}_1sigma"], out[f"{name}_2sigma"] = shares[0], shares[3]
            gaps = [
                abs(share - level) for share, level in zip(shares, COVERAGE_LEVELS, strict=True)
            ]
            out[f"{name}_gap"] = torch.stack(gaps).amax(0)
        return out

    def reliability(self) -> dict[str, list]:
        """Per ``COVERAGE_LEVELS`` level, the share of true points inside its ellipse at each
        step (calibrated): the reliability of the distribution over the horizon, over every
        process (as ``by_group``)."""
        with self.sync_context():
            coverage = self.step_inside / self.step_count.clamp_min(1)
        return {
            "levels": [round(level, 4) for level in COVERAGE_LEVELS],
            "coverage": [[round(float(v), 4) for v in row] for row in coverage],
        }


class MixtureNLL(SummedMetric):
    """NLL of the truth under Eq. 4's mixture itself (each mode's normal, with its probability
    or equal weights; the temperature of the pair), summed over the pairs: a proper score of
    the forecast's density, not of one normal of its two moments. Only for forecasts whose
    modes carry a covariance."""

    higher_is_better = False

    def __init__(self, min_variance: float = 1e-9, pairs: int = 1, groups: int = 0, **kwargs):
        self.min_variance, self.pairs = min_variance, pairs
        self.VALUES = tuple(f"mixture_{i}" for i in range(pairs))
        super().__init__(groups, **kwargs)

    def applies(self, scored: Scored) -> bool:
        return bool(scored.pairs) and all(p.mode_covs is not None for p in scored.pairs)

    def values(self, scored: Scored) -> dict[str, torch.Tensor]:
        out = {}
        for i, pair in enumerate(scored.pairs):
            out[f"mixture_{i}"] = mixture_nll(
                pair.target.double(),
                pair.mode_means.double(),
                pair.mode_covs.double(),
                scored.probabilities,
                self.min_variance,
                pair.temperature,
            )
        return out

    def derived(self, means: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {"nll_mixture": sum(means[f"mixture_{i}"] for i in range(self.pairs))}
