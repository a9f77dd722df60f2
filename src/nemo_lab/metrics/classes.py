"""``torchmetrics.Metric`` classes over the pure functions: each only holds sums and counts as
states (``dist_reduce_fx='sum'``), so a value is the same on one process or many, overall and
per group (a test video). Every class takes one ``Scored`` batch: what a forecast of a test
batch is to a metric, whatever the stream."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torchmetrics import Metric

from nemo_lab.metrics.functional import (
    best_of_k,
    brier_min_fde,
    chosen,
    displacement,
    final_ious,
    scene_best_of_k,
)


@dataclass(frozen=True)
class Pair:
    """One Gaussian pair of a forecast's predictive distribution and its truth ``target``
    (B, T, 2): the one normal of Eq. 4 over the modes (``mean`` (B, T, 2), ``cov`` (B, T, 2,
    2)), the validation-fitted ``temperature`` of its standard deviations, and the modes'
    own normals, the components of Eq. 4's mixture (``mode_means`` (B, K, T, 2),
    ``mode_covs`` (B, K, T, 2, 2) or None where the modes carry no covariance)."""

    mean: torch.Tensor
    cov: torch.Tensor
    target: torch.Tensor
    temperature: float = 1.0
    mode_means: torch.Tensor | None = None
    mode_covs: torch.Tensor | None = None


@dataclass(frozen=True)
class Scored:
    """A test batch as every metric sees it, in physical units.

    - ``paths`` (B, K, T, 2): each mode's scored path (ego: metres, Eq. 7; boxes: centres px)
      and ``target`` (B, T, 2) the true one;
    - ``scores`` (B, K): the model's own ranking of its modes (highest first), or None;
      ``probabilities`` (B, K): what it gives each mode, or None (equal weights);
    - ``boxes`` (B, K, T, 4) and ``target_boxes`` (B, T, 4): centre x, y, width, height (box
      stream only);
    - ``pairs``: the predictive distribution per Gaussian pair, or empty without one;
    - ``group`` (B,): each sample's group (its test video), or None; ``dt``: seconds a step;
    - ``equal_k``: the same batch with K guesses for every row (a row whose modes do not
      differ: K draws of the Gaussian of its own errors), or None;
    - ``priors``: the same batch forecast with other ego priors, by name (``true_ego``,
      ``constant_ego``), or None;
    - ``scene`` (B,): each sample's scene (the agents forecast with one set of ego futures), or
      None.
    """

    paths: torch.Tensor
    target: torch.Tensor
    scores: torch.Tensor | None = None
    boxes: torch.Tensor | None = None
    target_boxes: torch.Tensor | None = None
    pairs: tuple[Pair, ...] = ()
    group: torch.Tensor | None = None
    probabilities: torch.Tensor | None = None
    dt: float | None = None
    equal_k: Scored | None = None
    priors: dict[str, Scored] | None = None
    scene: torch.Tensor | None = None


class SummedMetric(Metric):
    """Means of per-sample values: ``values`` turns a ``Scored`` batch into tensors whose first
    dimension is the batch (a value may have more, e.g. one per step: it is averaged over all of
    them); the sums, and with ``groups`` > 0 the sums per group, are the states.
    ``compute()`` -> {name: mean}; ``by_group()`` -> {"count": samples per group, name: mean}.
    A subclass names its ``VALUES`` and writes ``values``."""

    is_differentiable = False
    full_state_update = False
    VALUES: tuple[str, ...] = ()

    def __init__(self, groups: int = 0, **kwargs):
        super().__init__(**kwargs)
        self.groups = groups
        zero = torch.tensor(0.0, dtype=torch.float64)
        for name in (*self.VALUES, "count", "samples"):
            self.add_state(f"{name}_sum", default=zero.clone(), dist_reduce_fx="sum")
            if groups:
                by_group = torch.zeros(groups, dtype=torch.float64)
                self.add_state(f"{name}_by_group", default=by_group, dist_reduce_fx="sum")

    def values(self, scored: Scored) -> dict[str, torch.Tensor]:
        raise NotImplementedError

    def applies(self, scored: Scored) -> bool:
        """Whether the batch has what this metric scores (else ``update`` skips it)."""
        return True

    def update(self, scored: Scored) -> None:
        if not self.applies(scored):
            return
        values = self.values(scored)
        first = next(iter(values.values()))
        per_sample = first[0].numel() if first.ndim > 1 else 1
        batch = first.shape[0]
        ones = torch.ones(batch, dtype=torch.float64, device=first.device)
        values = {**values, "count": ones * per_sample, "samples": ones}
        for name, value in values.items():
            state = getattr(self, f"{name}_sum")
            state += value.double().sum()
            if self.groups and scored.group is not None:
                flat = value.double().reshape(batch, -1).sum(1)
                getattr(self, f"{name}_by_group").index_add_(0, scored.group, flat)

    def _means(self, suffix: str) -> dict[str, torch.Tensor]:
        count = getattr(self, f"count_{suffix}").clamp_min(1)
        return {name: getattr(self, f"{name}_{suffix}") / count for name in self.VALUES}

    def derived(self, means: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Values computed from the means (none by default)."""
        return means

    def compute(self) -> dict[str, torch.Tensor]:
        return self.derived(self._means("sum"))

    def by_group(self) -> dict[str, torch.Tensor]:
        """Per group (G,): ``count`` (samples) and the mean of every value ``compute`` gives,
        over every process (``compute`` syncs its states itself; this reads them in the same
        synchronised context, or a DDP run would give one process's share)."""
        with self.sync_context():
            return {
                "count": self.samples_by_group.clone(),
                **self.derived(self._means("by_group")),
            }


class BestOfK(SummedMetric):
    """Displacement errors of K-mode forecasts, oracle and not, over all samples seen:
    - ``ade``, ``fde`` (and ``fiou``): best-of-K, the mode with the lowest ADE (it needs the
      truth to be chosen: an oracle), its FDE and final IoU;
    - ``ade_top1``, ``fde_top1`` (and ``fiou_top1``): the mode the model itself ranks first
      (highest ``scores``; the first mode when no scores are given): what a driver would get,
      and ``ade_top1_<h>s`` the same ADE over the first ``h`` seconds (``horizons``: name ->
      steps);
    - ``min_fde`` (and ``max_fiou``): the independent minimum FDE (maximum final IoU) over modes;
    - ``miss_rate``: the share of samples no mode reaches (final error over ``miss_beyond``, or
      with boxes a best final IoU under ``miss_below_iou``); ``brier_min_fde``: minFDE plus
      (1 - p)^2 of that mode's probability (equal weights unless the forecast gives them).
    The box values (``with_iou``) need ``boxes`` and ``target_boxes``.

    Example:
        >>> m = BestOfK()
        >>> pred = torch.tensor([[[[0., 0.], [1., 0.]], [[0., 1.], [1., 1.]]]])
        >>> truth = torch.tensor([[[0., 1.], [1., 2.]]])
        >>> m.update(Scored(pred, truth, scores=torch.tensor([[1., 0.]])))
        >>> {k: round(v.item(), 3) for k, v in m.compute().items()}
        {'ade': 0.5, 'fde': 1.0, 'ade_top1': 1.5, 'fde_top1': 2.0, 'min_fde': 1.0, \
'miss_rate': 0.0, 'brier_min_fde': 1.25}
    """

    higher_is_better = False
    DISPLACEMENT = ("ade", "fde", "ade_top1", "fde_top1", "min_fde", "miss_rate", "brier_min_fde")
    OVERLAP = ("fiou", "fiou_top1", "max_fiou")

    def __init__(
        self,
        with_iou: bool = False,
        groups: int = 0,
        horizons: dict[str, int] | None = None,
        miss_beyond: float = 2.0,
        miss_below_iou: float = 0.5,
        **kwargs,
    ):
        self.horizons = dict(horizons or {})
        names = self.DISPLACEMENT + tuple(f"ade_top1_{h}" for h in self.horizons)
        self.VALUES = names + (self.OVERLAP if with_iou else ())
        self.with_iou = with_iou
        self.miss_beyond, self.miss_below_iou = miss_beyond, miss_below_iou
        super().__init__(groups, **kwargs)

    def source(self, scored: Scored) -> Scored:
        """The forecast this metric scores of the batch (the row's own modes)."""
        return scored

    def applies(self, scored: Scored) -> bool:
        return self.source(scored) is not None

    def values(self, scored: Scored) -> dict[str, torch.Tensor]:
        scored = self.source(scored)
        trajectories, target = scored.paths, scored.target
        if trajectories.ndim != 4 or target.ndim != 3 or trajectories.shape[0] != target.shape[0]:
            raise ValueError(
                f"expected trajectories (B, K, T, 2) and target (B, T, 2), got "
                f"{tuple(trajectories.shape)} and {tuple(target.shape)}"
            )
        if self.with_iou != (scored.boxes is not None):
            raise ValueError("boxes must be given exactly when the metric was built with_iou=True")
        scores = scored.scores
        if scores is not None and scores.shape != trajectories.shape[:2]:
            raise ValueError(f"scores must be (B, K), got {tuple(scores.shape)}")
        dist = displacement(trajectories, target)
        ade, fde, best = best_of_k(trajectories, target)
        top = torch.zeros_like(best) if scores is None else scores.argmax(1)
        ade_top, fde_top = chosen(dist, top)
        rows = torch.arange(dist.shape[0], device=dist.device)
        min_fde = dist[..., -1].amin(1)
        out = {
            "ade": ade,
            "fde": fde,
            "ade_top1": ade_top,
            "fde_top1": fde_top,
            "min_fde": min_fde,
            "miss_rate": (min_fde > self.miss_beyond).double(),
            "brier_min_fde": brier_min_fde(dist, scored.probabilities),
        }
        for name, steps in self.horizons.items():
            out[f"ade_top1_{name}"] = dist[rows, top, :steps].mean(-1)
        if self.with_iou:
            ious = final_ious(scored.boxes, scored.target_boxes)
            out.update(fiou=ious[rows, best], fiou_top1=ious[rows, top], max_fiou=ious.amax(1))
            out["miss_rate"] = (out["max_fiou"] < self.miss_below_iou).double()
        return out

    def derived(self, means: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        return {name: means[name] for name in self.VALUES if name in means}


class EqualK(BestOfK):
    """Best-of-K with K guesses for every row (``Scored.equal_k``): ``ade_eqk``, ``fde_eqk``
    (and ``fiou_eqk``), so a row without its own sampling is not scored on one guess against
    another row's ten."""

    def __init__(self, with_iou: bool = False, groups: int = 0, **kwargs):
        super().__init__(with_iou, groups, **kwargs)

    def source(self, scored: Scored) -> Scored | None:
        return scored.equal_k

    def derived(self, means: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        names = ("ade", "fde", "fiou") if self.with_iou else ("ade", "fde")
        return {f"{name}_eqk": means[name] for name in names}


class SceneBestOfK(SummedMetric):
    """Scene-consistent best-of-K: one mode for every agent of a scene (the lowest summed ADE
    over them), its ADE and FDE per agent: ``ade_scene``, ``fde_scene``. The agents of a frame
    share their K ego futures, so mode k of every agent is one world: this oracle picks a world,
    not a mode per agent (per-agent best-of-K, ``BestOfK``, is never worse)."""

    higher_is_better = False
    VALUES = ("ade_scene", "fde_scene")

    def applies(self, scored: Scored) -> bool:
        return scored.scene is not None

    def values(self, scored: Scored) -> dict[str, torch.Tensor]:
        dist = displacement(scored.paths, scored.target)
        ade, fde = chosen(dist, scene_best_of_k(dist, scored.scene))
        return {"ade_scene": ade, "fde_scene": fde}


class PriorTop1(SummedMetric):
    """Top-1 ADE and FDE of the batch forecast with each of ``priors`` as the ego prior
    (``Scored.priors``): ``ade_top1_<prior>``, ``fde_top1_<prior>``. Beside the model's own
    top-1 they say how much the ego prior is worth to the box stream (true against constant
    ego future) and how much of it the ego stream's forecast recovers."""

    higher_is_better = False

    def __init__(
        self, priors: tuple[str, ...] = ("true_ego", "constant_ego"), groups: int = 0, **kwargs
    ):
        self.priors = priors
        self.VALUES = tuple(f"{m}_top1_{p}" for p in priors for m in ("ade", "fde"))
        super().__init__(groups, **kwargs)

    def applies(self, scored: Scored) -> bool:
        return bool(scored.priors)

    def values(self, scored: Scored) -> dict[str, torch.Tensor]:
        out = {}
        for name in self.priors:
            alt = scored.priors[name]
            dist = displacement(alt.paths, alt.target)
            top = torch.zeros(dist.shape[0], dtype=torch.long, device=dist.device)
            if alt.scores is not None:
                top = alt.scores.argmax(1)
            out[f"ade_top1_{name}"], out[f"fde_top1_{name}"] = chosen(dist, top)
        return out


CURVE_KEYS = ("min_ade", "min_fde")  # what MinErrorCurve gives, in metrics.json's min_error_vs_k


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
        return dict(zip(CURVE_KEYS, (self.ade_sum / n, self.fde_sum / n), strict=True))
