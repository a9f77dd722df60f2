"""Pure metric functions (tensors in, per-sample values out): the maths of every metric."""

from __future__ import annotations

import math

import torch

from nemo_lab.core.gaussian import Bivariate
from nemo_lab.core.geometry import box_iou, cxcywh_to_xyxy

# Squared Mahalanobis radii of the 1-sigma and 2-sigma ellipses of a 2-D normal; the ideal
# fractions inside are 1 - exp(-r^2 / 2): 0.3935 and 0.8647.
SIGMA_RADII_SQ = (1.0, 4.0)
IDEAL_COVERAGE = tuple(1 - math.exp(-r / 2) for r in SIGMA_RADII_SQ)
# The levels whose ellipses' coverage is reported (the 1- and 2-sigma ones among them).
COVERAGE_LEVELS = (IDEAL_COVERAGE[0], 0.5, 0.8, IDEAL_COVERAGE[1], 0.95)


def _rows(x: torch.Tensor) -> torch.Tensor:
    return torch.arange(x.shape[0], device=x.device)


def displacement(trajectories: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, K, T) Euclidean distance of every mode's every step from the truth (B, T, 2)."""
    return torch.linalg.vector_norm(trajectories - target[:, None], dim=-1)


def best_of_k(
    trajectories: torch.Tensor, target: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Best-of-K displacement errors.

    Args:
        trajectories: (B, K, T, 2) K predicted point trajectories.
        target: (B, T, 2) the true trajectory.

    Returns:
        ``ade`` (B,), ``fde`` (B,) and the chosen mode ``best`` (B,): the mode with the lowest
        ADE (mean Euclidean distance over steps); FDE is that same mode's final-step distance.
    """
    dist = displacement(trajectories, target)
    ade_all = dist.mean(-1)
    best = ade_all.argmin(1)
    rows = _rows(trajectories)
    return ade_all[rows, best], dist[rows, best, -1], best


def scene_best_of_k(dist: torch.Tensor, scene: torch.Tensor) -> torch.Tensor:
    """The mode (B,) of each sample's scene with the lowest summed ADE over the scene's samples:
    one oracle choice for all agents conditioned on one set of ego futures.

    Args:
        dist: (B, K, T) per-step displacement errors.
        scene: (B,) each sample's scene id.
    """
    _, member = torch.unique(scene, return_inverse=True)
    ade = dist.mean(-1)
    summed = torch.zeros(int(member.max()) + 1, ade.shape[1], dtype=ade.dtype, device=ade.device)
    summed.index_add_(0, member, ade)
    return summed.argmin(1)[member]


def chosen(dist: torch.Tensor, mode: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """ADE (B,) and FDE (B,) of ``mode`` (B,) from distances (B, K, T)."""
    rows = _rows(dist)
    return dist[rows, mode].mean(-1), dist[rows, mode, -1]


def final_ious(boxes: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """(B, K) IoU of every mode's final box with the true final box.

    ``boxes`` (B, K, T, 4) and ``target`` (B, T, 4) are centre x, centre y, width, height;
    widths and heights are floored at 1 px before the IoU.
    """
    final = boxes[:, :, -1]
    final = torch.cat([final[..., :2], final[..., 2:].clamp_min(1.0)], -1)
    return box_iou(cxcywh_to_xyxy(final), cxcywh_to_xyxy(target[:, None, -1]))


def coverage_radius_sq(level: float) -> float:
    """The squared Mahalanobis radius of the 2-D normal ellipse holding ``level`` of its mass
    (chi-square with 2 degrees of freedom: r^2 = -2 ln(1 - level))."""
    return -2.0 * math.log(1.0 - level)


def calibration(
    mean: torch.Tensor,
    cov: torch.Tensor,
    target: torch.Tensor,
    min_variance: float = 1e-9,
    temperature: float = 1.0,
    levels: tuple[float, ...] = COVERAGE_LEVELS,
) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-point NLL (...) and whether the truth lies inside the ellipse of each level
    (len(levels), ...), under the normal ``mean`` (..., 2), ``cov`` (..., 2, 2) with its standard
    deviations scaled by ``temperature`` and ``min_variance`` added to both variances after.

    Example (a unit normal, the truth 1.1 sigma away: log(2 pi) + 1.21 / 2):
        >>> y = torch.tensor([[1.1, 0.0]])
        >>> nll, inside = calibration(torch.zeros(1, 2), torch.eye(2)[None], y)
        >>> round(float(nll), 4), inside[:, 0].tolist()
        (2.4429, [False, True, True, True, True])
    """
    dist = Bivariate.from_moments(mean, cov * float(temperature) ** 2, min_variance)
    d2 = dist.mahalanobis_sq(target)
    inside = torch.stack([d2 <= coverage_radius_sq(level) for level in levels])
    return dist.nll(target), inside


def mixture_nll(
    target: torch.Tensor,
    means: torch.Tensor,
    covs: torch.Tensor,
    weights: torch.Tensor | None,
    min_variance: float,
    temperature: float = 1.0,
) -> torch.Tensor:
    """NLL (B, T) of ``target`` (B, T, 2) under the mixture of the K modes' normals: ``means``
    (B, K, T, 2), ``covs`` (B, K, T, 2, 2) scaled by ``temperature`` (standard deviations) and
    floored by ``min_variance``, with ``weights`` (B, K) (None: equal). The density of Eq. 4's
    mixture itself, not of the one normal its two moments describe.

    Example (two equal components at -1 and +1, the truth at +1:
    log(2 pi) - log(0.5) - log(1 + exp(-2))):
        >>> m = torch.tensor([[[[-1., 0.]], [[1., 0.]]]])
        >>> c = torch.eye(2).expand(1, 2, 1, 2, 2)
        >>> round(float(mixture_nll(torch.tensor([[[1., 0.]]]), m, c, None, 1e-9)), 4)
        2.4041
    """
    dist = Bivariate.from_moments(means, covs * float(temperature) ** 2, min_variance)
    log_density = -dist.nll(target[:, None])  # (B, K, T)
    modes = means.shape[1]
    if weights is None:
        log_weights = torch.full(means.shape[:2], -math.log(modes), dtype=means.dtype)
    else:
        log_weights = torch.log(weights.clamp_min(1e-12))
    return -torch.logsumexp(log_density + log_weights[..., None].to(log_density), dim=1)


def fit_temperature(
    mean: torch.Tensor,
    cov: torch.Tensor,
    target: torch.Tensor,
    min_variance: float,
    grid: torch.Tensor | None = None,
) -> float:
    """The one scale of the predicted standard deviations (cov * tau^2) with the lowest mean NLL
    (temperature scaling), fitted on validation data and then applied unchanged to test: one
    distribution, whose coverage at every level is then what it is. Log grid 1e-3 - 1e4 (a
    deterministic box stream's spread comes from the ego modes alone and can be tiny).

    Example (errors twice as wide as predicted):
        >>> y = torch.randn(20000, 2, generator=torch.Generator().manual_seed(0)) * 2
        >>> unit = torch.eye(2).expand(20000, 2, 2)
        >>> round(fit_temperature(torch.zeros_like(y), unit, y, 1e-9), 1)
        2.0
    """
    grid = torch.logspace(-3.0, 4.0, 281) if grid is None else grid
    mean, cov, target = mean.double(), cov.double(), target.double()
    nlls = [
        float(Bivariate.from_moments(mean, cov * tau**2, min_variance).nll(target).mean())
        for tau in grid.tolist()
    ]
    return float(grid[int(torch.tensor(nlls).argmin())])


def brier_min_fde(dist: torch.Tensor, probabilities: torch.Tensor | None) -> torch.Tensor:
    """Brier-minFDE (B,): the lowest final error over the K modes plus (1 - p)^2, p the
    probability the forecast gave that mode (equal weights 1 / K when it gives none)."""
    final = dist[..., -1]
    best = final.argmin(1)
    rows = _rows(dist)
    modes = dist.shape[1]
    p = (
        torch.full_like(final[:, 0], 1.0 / modes)
        if probabilities is None
        else (probabilities[rows, best].to(final))
    )
    return final[rows, best] + (1.0 - p) ** 2
