"""``torchmetrics.Metric`` classes: sums and counts as states (``dist_reduce_fx='sum'``), so
the value is the same on one process or many."""

from __future__ import annotations

import torch
from torchmetrics import Metric

from nemo_lab.metrics.functional import best_of_k, calibration, final_iou


class BestOfK(Metric):
    """Mean best-of-K ADE and FDE (and FIOU when boxes are given) over all samples seen.

    ``update(trajectories (B, K, T, 2), target (B, T, 2), boxes=None (B, K, T, 4),
    target_boxes=None (B, T, 4))``; ``compute()`` -> ``{"ade", "fde"[, "fiou"]}``.

    Example:
        >>> m = BestOfK()
        >>> pred = torch.tensor([[[[0., 0.], [1., 0.]], [[0., 1.], [1., 1.]]]])
        >>> m.update(pred, torch.tensor([[[0., 1.], [1., 2.]]]))
        >>> {k: round(v.item(), 3) for k, v in m.compute().items()}
        {'ade': 0.5, 'fde': 1.0}
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, with_iou: bool = False, **kwargs):
        super().__init__(**kwargs)
        self.with_iou = with_iou
        for name in ("ade_sum", "fde_sum", "fiou_sum", "count"):
            self.add_state(
                name, default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum"
            )

    def update(
        self,
        trajectories: torch.Tensor,
        target: torch.Tensor,
        boxes: torch.Tensor | None = None,
        target_boxes: torch.Tensor | None = None,
    ) -> None:
        if trajectories.ndim != 4 or target.ndim != 3 or trajectories.shape[0] != target.shape[0]:
            raise ValueError(
                f"expected trajectories (B, K, T, 2) and target (B, T, 2), got "
                f"{tuple(trajectories.shape)} and {tuple(target.shape)}"
            )
        if self.with_iou != (boxes is not None):
            raise ValueError("boxes must be given exactly when the metric was built with_iou=True")
        ade, fde, best = best_of_k(trajectories, target)
        self.ade_sum += ade.double().sum()
        self.fde_sum += fde.double().sum()
        self.count += ade.shape[0]
        if boxes is not None:
            self.fiou_sum += final_iou(boxes, target_boxes, best).double().sum()

    def compute(self) -> dict[str, torch.Tensor]:
        n = self.count.clamp_min(1)
        out = {"ade": self.ade_sum / n, "fde": self.fde_sum / n}
        if self.with_iou:
            out["fiou"] = self.fiou_sum / n
        return out


class GaussianCalibration(Metric):
    """Mean NLL of the truth under the predicted 2-D normal, and the fraction of true points
    inside its 1-sigma and 2-sigma ellipses (ideal 0.393 and 0.865).

    ``update(mean (..., 2), cov (..., 2, 2), target (..., 2))``; ``compute()`` ->
    ``{"nll", "coverage_1sigma", "coverage_2sigma"}``. ``min_variance`` is added to both
    variances before scoring, so a collapsed covariance cannot make the NLL unbounded.
    """

    is_differentiable = False
    higher_is_better = None
    full_state_update = False

    def __init__(self, min_variance: float = 1e-9, **kwargs):
        super().__init__(**kwargs)
        if min_variance <= 0:
            raise ValueError(f"min_variance must be positive, got {min_variance}")
        self.min_variance = min_variance
        for name in ("nll_sum", "in1_sum", "in2_sum", "count"):
            self.add_state(
                name, default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum"
            )

    def update(self, mean: torch.Tensor, cov: torch.Tensor, target: torch.Tensor) -> None:
        if mean.shape != target.shape or cov.shape != (*mean.shape, 2):
            raise ValueError(
                f"expected mean (..., 2), cov (..., 2, 2), target like mean; got "
                f"{tuple(mean.shape)}, {tuple(cov.shape)}, {tuple(target.shape)}"
            )
        nll, in1, in2 = calibration(mean.double(), cov.double(), target.double(), self.min_variance)
        self.nll_sum += nll.sum()
        self.in1_sum += in1.sum()
        self.in2_sum += in2.sum()
        self.count += nll.numel()

    def compute(self) -> dict[str, torch.Tensor]:
        n = self.count.clamp_min(1)
        return {
            "nll": self.nll_sum / n,
            "coverage_1sigma": self.in1_sum / n,
            "coverage_2sigma": self.in2_sum / n,
        }


class MinErrorCurve(Metric):
    """minADE and minFDE as a function of K: best of the first k of K exchangeable samples.

    ``update(trajectories (B, K, T, 2), target (B, T, 2))``; ``compute()`` ->
    ``{"ade": (K,), "fde": (K,)}``, entry k-1 being best-of-k.
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False

    def __init__(self, max_k: int, **kwargs):
        super().__init__(**kwargs)
        if max_k < 1:
            raise ValueError(f"max_k must be at least 1, got {max_k}")
        self.max_k = max_k
        zeros = torch.zeros(max_k, dtype=torch.float64)
        self.add_state("ade_sum", default=zeros.clone(), dist_reduce_fx="sum")
        self.add_state("fde_sum", default=zeros.clone(), dist_reduce_fx="sum")
        self.add_state(
            "count", default=torch.tensor(0.0, dtype=torch.float64), dist_reduce_fx="sum"
        )

    def update(self, trajectories: torch.Tensor, target: torch.Tensor) -> None:
        if trajectories.shape[1] != self.max_k:
            raise ValueError(f"expected {self.max_k} samples, got {trajectories.shape[1]}")
        for k in range(1, self.max_k + 1):
            ade, fde, _ = best_of_k(trajectories[:, :k], target)
            self.ade_sum[k - 1] += ade.double().sum()
            self.fde_sum[k - 1] += fde.double().sum()
        self.count += target.shape[0]

    def compute(self) -> dict[str, torch.Tensor]:
        n = self.count.clamp_min(1)
        return {"ade": self.ade_sum / n, "fde": self.fde_sum / n}
