"""Pure metric functions (tensors in, per-sample values out)."""

from __future__ import annotations

import torch

from nemo_lab.core.gaussian import Bivariate
from nemo_lab.core.geometry import box_iou, cxcywh_to_xyxy

# Squared Mahalanobis radii of the 1-sigma and 2-sigma ellipses of a 2-D normal; the ideal
# fractions inside are 1 - exp(-r^2 / 2): 0.3935 and 0.8647.
SIGMA_RADII_SQ = (1.0, 4.0)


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
    dist = torch.linalg.vector_norm(trajectories - target[:, None], dim=-1)  # (B, K, T)
    ade_all = dist.mean(-1)
    best = ade_all.argmin(1)
    rows = torch.arange(trajectories.shape[0], device=trajectories.device)
    return ade_all[rows, best], dist[rows, best, -1], best


def final_iou(boxes: torch.Tensor, target: torch.Tensor, best: torch.Tensor) -> torch.Tensor:
    """IoU (B,) of the chosen mode's final box with the true final box.

    ``boxes`` (B, K, T, 4) and ``target`` (B, T, 4) are centre x, centre y, width, height;
    widths and heights are floored at 1 px before the IoU.
    """
    rows = torch.arange(boxes.shape[0], device=boxes.device)
    final = boxes[rows, best, -1]
    final = torch.cat([final[:, :2], final[:, 2:].clamp_min(1.0)], -1)
    return box_iou(cxcywh_to_xyxy(final), cxcywh_to_xyxy(target[:, -1]))


def calibration(
    mean: torch.Tensor, cov: torch.Tensor, target: torch.Tensor, min_variance: float = 1e-9
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per-point NLL and whether the truth lies inside the 1- and 2-sigma ellipses.

    ``mean`` (..., 2), ``cov`` (..., 2, 2), ``target`` (..., 2) -> three tensors of shape (...);
    ``min_variance`` is added to both variances first.
    """
    dist = Bivariate.from_moments(mean, cov, min_variance)
    d2 = dist.mahalanobis_sq(target)
    return dist.nll(target), d2 <= SIGMA_RADII_SQ[0], d2 <= SIGMA_RADII_SQ[1]
