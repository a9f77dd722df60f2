"""``torchmetrics.Metric`` classes: sums and counts as states (``dist_reduce_fx='sum'``), so
the value is the same on one process or many."""

from __future__ import annotations

import torch
from torchmetrics import Metric

from nemo_lab.metrics.functional import (
    best_of_k,
    calibration,
    chosen,
    displacement,
    final_ious,
)


class BestOfK(Metric):
    """Displacement errors of K-mode forecasts, oracle and not, over all samples seen.

    ``update(trajectories (B, K, T, 2), target (B, T, 2), boxes=None (B, K, T, 4),
    target_boxes=None (B, T, 4), scores=None (B, K))``. ``compute()`` returns the means of:
    - ``ade``, ``fde`` (and ``fiou``): best-of-K, the mode with the lowest ADE (it needs the
      truth to be chosen: an oracle), its FDE and final IoU;
    - ``ade_top1``, ``fde_top1`` (and ``fiou_top1``): the mode the model itself ranks first
      (highest ``scores``; the first mode when no scores are given): what a driver would get;
    - ``min_fde`` (and ``max_fiou``): the independent minimum FDE (maximum final IoU) over modes.

    Example:
        >>> m = BestOfK()
        >>> pred = torch.tensor([[[[0., 0.], [1., 0.]], [[0., 1.], [1., 1.]]]])
        >>> m.update(pred, torch.tensor([[[0., 1.], [1., 2.]]]), scores=torch.tensor([[1., 0.]]))
        >>> {k: round(v.item(), 3) for k, v in m.compute().items()}
        {'ade': 0.5, 'fde': 1.0, 'ade_top1': 1.5, 'fde_top1': 2.0, 'min_fde': 1.0}
    """

    is_differentiable = False
    higher_is_better = False
    full_state_update = False
    DISPLACEMENT = ("ade", "fde", "ade_top1", "fde_top1", "min_fde")
    OVERLAP = ("fiou", "fiou_top1", "max_fiou")

    def __init__(self, with_iou: bool = False, groups: int = 0, **kwargs):
        super().__init__(**kwargs)
        self.with_iou = with_iou
        self.groups = groups  # > 0: also sums per group (``update(..., group=)``, e.g. videos)
        for name in (*self.DISPLACEMENT, *self.OVERLAP, "count"):
            self.add_state(
                f"{name}_sum" if name != "count" else name,
                default=torch.tensor(0.0, dtype=torch.float64),
                dist_reduce_fx="sum",
            )
            if groups:
                self.add_state(
                    f"{name}_by_group",
                    default=torch.zeros(groups, dtype=torch.float64),
                    dist_reduce_fx="sum",
                )

    def update(
        self,
        trajectories: torch.Tensor,
        target: torch.Tensor,
        boxes: torch.Tensor | None = None,
        target_boxes: torch.Tensor | None = None,
        scores: torch.Tensor | None = None,
        group: torch.Tensor | None = None,
    ) -> None:
        if trajectories.ndim != 4 or target.ndim != 3 or trajectories.shape[0] != target.shape[0]:
            raise ValueError(
                f"expected trajectories (B, K, T, 2) and target (B, T, 2), got "
                f"{tuple(trajectories.shape)} and {tuple(target.shape)}"
            )
        if self.with_iou != (boxes is not None):
            raise ValueError("boxes must be given exactly when the metric was built with_iou=True")
        if scores is not None and scores.shape != trajectories.shape[:2]:
            raise ValueError(f"scores must be (B, K), got {tuple(scores.shape)}")
        dist = displacement(trajectories, target)
        ade, fde, best = best_of_k(trajectories, target)
        top = torch.zeros_like(best) if scores is None else scores.argmax(1)
        ade_top, fde_top = chosen(dist, top)
        values = {
            "ade": ade,
            "fde": fde,
            "ade_top1": ade_top,
            "fde_top1": fde_top,
            "min_fde": dist[..., -1].amin(1),
        }
        if boxes is not None:
            ious = final_ious(boxes, target_boxes)
            rows = torch.arange(ious.shape[0], device=ious.device)
            values.update(fiou=ious[rows, best], fiou_top1=ious[rows, top], max_fiou=ious.amax(1))
        for name, value in values.items():
            state = getattr(self, f"{name}_sum")
            state += value.double().sum()
        self.count += ade.shape[0]
        if self.groups and group is not None:
            for name, value in {**values, "count": torch.ones_like(ade)}.items():
                getattr(self, f"{name}_by_group").index_add_(0, group, value.double())

    def by_group(self) -> dict[str, torch.Tensor]:
        """Per group (G,): ``count`` and the mean of every value ``compute`` returns."""
        n = self.count_by_group.clamp_min(1)
        names = self.DISPLACEMENT + (self.OVERLAP if self.with_iou else ())
        out = {"count": self.count_by_group}
        out.update({name: getattr(self, f"{name}_by_group") / n for name in names})
        return out

    def compute(self) -> dict[str, torch.Tensor]:
        n = self.count.clamp_min(1)
        names = self.DISPLACEMENT + (self.OVERLAP if self.with_iou else ())
        order = ("ade", "fde", "fiou", "ade_top1", "fde_top1", "fiou_top1", "min_fde", "max_fiou")
        return {name: getattr(self, f"{name}_sum") / n for name in order if name in names}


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

    def update(
        self,
        mean: torch.Tensor,
        cov: torch.Tensor,
        target: torch.Tensor,
        temperature: torch.Tensor | tuple[float, float, float] = (1.0, 1.0, 1.0),
    ) -> None:
        """``temperature``: the scales of the NLL, 1-sigma and 2-sigma (``fit_calibration``)."""
        if mean.shape != target.shape or cov.shape != (*mean.shape, 2):
            raise ValueError(
                f"expected mean (..., 2), cov (..., 2, 2), target like mean; got "
                f"{tuple(mean.shape)}, {tuple(cov.shape)}, {tuple(target.shape)}"
            )
        scales = tuple(float(t) for t in temperature)
        nll, in1, in2 = calibration(
            mean.double(), cov.double(), target.double(), self.min_variance, scales
        )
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
    """minADE and minFDE as a function of K: over the first k of K exchangeable samples, the
    lowest ADE and (independently) the lowest FDE.

    ``update(trajectories (B, K, T, 2), target (B, T, 2))``; ``compute()`` ->
    ``{"min_ade": (K,), "min_fde": (K,)}``, entry k-1 being the minimum over k samples.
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
        dist = displacement(trajectories, target)  # (B, K, T)
        ade = torch.cummin(dist.mean(-1), dim=1).values  # (B, K): best of the first k
        fde = torch.cummin(dist[..., -1], dim=1).values
        self.ade_sum += ade.double().sum(0)
        self.fde_sum += fde.double().sum(0)
        self.count += target.shape[0]

    def compute(self) -> dict[str, torch.Tensor]:
        n = self.count.clamp_min(1)
        return {"min_ade": self.ade_sum / n, "min_fde": self.fde_sum / n}
