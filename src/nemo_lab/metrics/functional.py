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
CALIBRATION_KEYS = ("nll", "1sigma", "2sigma")  # what each of a pair's three scales is for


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


def calibration(
    mean: torch.Tensor,
    cov: torch.Tensor,
    target: torch.Tensor,
    min_variance: float = 1e-9,
    temperature: tuple[float, float, float] = (1.0, 1.0, 1.0),
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-point NLL and whether the truth lies inside the 1- and 2-sigma ellipses.

    ``mean`` (..., 2), ``cov`` (..., 2, 2), ``target`` (..., 2) -> three tensors of shape (...);
    ``temperature`` scales the standard deviations for the NLL, the 1-sigma and the 2-sigma
    ellipse (see ``fit_calibration``); ``min_variance`` is added to both variances after that.
    """
    scored = []
    for tau in temperature:
        dist = Bivariate.from_moments(mean, cov * float(tau) ** 2, min_variance)
        scored.append(dist)
    nll = scored[0].nll(target)
    inside = [
        d.mahalanobis_sq(target) <= r for d, r in zip(scored[1:], SIGMA_RADII_SQ, strict=True)
    ]
    return nll, inside[0], inside[1]


def fit_calibration(
    mean: torch.Tensor,
    cov: torch.Tensor,
    target: torch.Tensor,
    min_variance: float,
    grid: torch.Tensor | None = None,
) -> tuple[float, float, float]:
    """Three scales of the predicted standard deviations (cov * tau^2), fitted on validation
    data and then applied unchanged to test: the one with the lowest mean NLL (temperature
    scaling), and for each of the 1- and 2-sigma ellipses the one whose ellipse holds the ideal
    share of the truth, 0.393 and 0.865 (quantile recalibration). One scale cannot do all three
    when the errors are heavier-tailed than a normal, as forecast errors are. Log grid 1e-3-1e4
    (a deterministic box stream's spread comes from the ego modes alone and can be tiny).
    """
    grid = torch.logspace(-3.0, 4.0, 281) if grid is None else grid
    mean, cov, target = mean.double(), cov.double(), target.double()
    nlls, gaps1, gaps2 = [], [], []
    for tau in grid.tolist():
        dist = Bivariate.from_moments(mean, cov * tau**2, min_variance)
        d2 = dist.mahalanobis_sq(target)
        nlls.append(float(dist.nll(target).mean()))
        gaps1.append(abs(float((d2 <= SIGMA_RADII_SQ[0]).double().mean()) - IDEAL_COVERAGE[0]))
        gaps2.append(abs(float((d2 <= SIGMA_RADII_SQ[1]).double().mean()) - IDEAL_COVERAGE[1]))
    return tuple(float(grid[int(torch.tensor(v).argmin())]) for v in (nlls, gaps1, gaps2))
