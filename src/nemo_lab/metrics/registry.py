"""The one table of metrics: each key of ``metrics.json`` with its label, unit, direction and
decimals, and the ``Metric`` class that computes it. The tasks' results and per-video
breakdowns, the report's columns and the README's schema all read this table, so a new metric
is a pure function (``functional``), a ``Metric`` class (``classes``) and one line here
(``register_metric``).

A key may hold ``{unit}``, the stream's length unit (``ade_{unit}`` is ``ade_m`` for the ego
stream and ``ade_px`` for boxes).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn
from torchmetrics import Metric

from nemo_lab.metrics.classes import BestOfK, EqualK, PriorTop1, SceneBestOfK, Scored
from nemo_lab.metrics.distribution import GaussianCalibration, MixtureNLL


@dataclass(frozen=True)
class StreamSpec:
    """What a stream's metrics share: the unit of its lengths and their decimals, the variance
    floor of its predictive distribution, its Gaussian pairs (box: centre and size), what makes
    a sample a miss (no mode's final error within ``miss_beyond``; boxes: no mode's final IoU
    of ``miss_below_iou``)."""

    unit: str
    length_decimals: int
    min_variance: float
    pairs: int
    miss_beyond: float = 2.0
    miss_below_iou: float = 0.5


STREAMS = {
    # (0.01 m)^2 on the path, (0.01 m/s)^2 and (0.01 rad/s)^2 before Eq. 7: below what a
    # vehicle's odometry resolves
    "ego": StreamSpec(unit="m", length_decimals=4, min_variance=1e-4, pairs=1),
    # one square pixel, the resolution of the labels
    "box": StreamSpec(unit="px", length_decimals=2, min_variance=1.0, pairs=2),
}
HORIZONS_S = (0.5, 1.0, 1.5, 2.0)  # the top-1 ADE is also given up to each of these


@dataclass(frozen=True)
class MetricContext:
    """What the data says that some metrics need: seconds a step and the steps forecast."""

    dt: float = 0.1
    steps: int = 20

    def horizons(self) -> dict[str, int]:
        """Name (``1.5s``) -> steps, for the horizons within the forecast."""
        out = {}
        for seconds in HORIZONS_S:
            steps = round(seconds / self.dt)
            if 1 <= steps <= self.steps and abs(steps * self.dt - seconds) < 1e-6:
                out[f"{seconds:g}s"] = steps
        return out


@dataclass(frozen=True)
class MetricDef:
    """One metric of ``metrics.json``.

    ``key``: its name there (``{unit}`` -> the stream's unit); ``label``: the report's column;
    ``source``: the metric group (a ``Metric`` class in ``GROUPS``) and ``value`` the name its
    ``compute()`` gives it; ``higher_is_better``: None where neither is (coverage has an
    ideal); ``length``: a distance in the stream's unit (its decimals), else ``decimals``;
    ``table``: the report's table it belongs to (``top1``: the model's own most likely
    forecast, the headline; ``distribution``: proper scores and calibration; ``equal_k``:
    best-of-K with K guesses for every row; ``paper``: the paper's protocol, its own columns;
    ``prior``: top-1 with other ego priors; ``more``); ``measure``: what it measures across
    protocols (``ade``, ``fde``, ``fiou``: the claims compare the same measure under each);
    ``per_video``: also broken down per video; ``low`` / ``high``: the values it can take
    (None: unbounded; a length, overlap, coverage or rate is never negative, a fraction at most
    1, an NLL either way), which a report holds a run's ``metrics.json`` to.
    """

    key: str
    label: str
    source: str
    value: str
    higher_is_better: bool | None = False
    streams: tuple[str, ...] = ("ego", "box")
    length: bool = True
    decimals: int = 4
    table: str = "more"
    measure: str | None = None
    per_video: bool = True
    low: float | None = 0.0
    high: float | None = None

    @property
    def paper(self) -> bool:
        return self.table == "paper"

    def name(self, stream: str) -> str:
        return self.key.format(unit=STREAMS[stream].unit)

    def title(self, stream: str) -> str:
        """The report's label, with the unit of a length: ``ADE (px)``."""
        return f"{self.label} ({STREAMS[stream].unit})" if self.length else self.label

    def digits(self, stream: str) -> int:
        return STREAMS[stream].length_decimals if self.length else self.decimals


def _best_of_k(stream: str, groups: int, context: MetricContext) -> Metric:
    spec = STREAMS[stream]
    return BestOfK(
        with_iou=stream == "box",
        groups=groups,
        horizons=context.horizons(),
        miss_beyond=spec.miss_beyond,
        miss_below_iou=spec.miss_below_iou,
    )


def _equal_k(stream: str, groups: int, context: MetricContext) -> Metric:
    return EqualK(with_iou=stream == "box", groups=groups)


def _calibration(stream: str, groups: int, context: MetricContext) -> Metric:
    spec = STREAMS[stream]
    return GaussianCalibration(spec.min_variance, spec.pairs, groups=groups)


def _mixture(stream: str, groups: int, context: MetricContext) -> Metric:
    spec = STREAMS[stream]
    return MixtureNLL(spec.min_variance, spec.pairs, groups=groups)


PRIORS = ("true_ego", "constant_ego")  # the other ego priors a prior row is scored with


def _prior(stream: str, groups: int, context: MetricContext) -> Metric:
    return PriorTop1(PRIORS, groups=groups)


def _scene(stream: str, groups: int, context: MetricContext) -> Metric:
    return SceneBestOfK(groups=groups)


# The metric groups: name -> (stream, groups, context) -> the Metric that computes their values.
GROUPS: dict[str, Callable[[str, int, MetricContext], Metric]] = {
    "best_of_k": _best_of_k,
    "equal_k": _equal_k,
    "calibration": _calibration,
    "mixture": _mixture,
    "prior": _prior,
    "scene": _scene,
}


def _length(key: str, label: str, source: str, value: str, table: str, measure: str) -> MetricDef:
    return MetricDef(key, label, source, value, table=table, measure=measure)


def _overlap(key: str, label: str, source: str, value: str, table: str) -> MetricDef:
    return MetricDef(
        key, label, source, value, True, ("box",), False, table=table, measure="fiou", high=1.0
    )


def _score(
    key: str,
    label: str,
    value: str,
    better: bool | None,
    decimals: int,
    table: str = "more",
    **bounds: float | None,
) -> MetricDef:
    """A distribution score; ``bounds``: its ``low`` / ``high`` where not [0, unbounded)."""
    source = "mixture" if key == "nll_mixture" else "calibration"
    return MetricDef(
        key, label, source, value, better, length=False, decimals=decimals, table=table, **bounds
    )


METRICS: list[MetricDef] = [
    # the headline: the model's own most likely forecast, no oracle
    _length("ade_{unit}_top1", "ADE top-1", "best_of_k", "ade_top1", "top1", "ade"),
    _length("fde_{unit}_top1", "FDE top-1", "best_of_k", "fde_top1", "top1", "fde"),
    _overlap("fiou_top1", "FIOU top-1", "best_of_k", "fiou_top1", "top1"),
    # the distribution: proper scores and calibration (one temperature per pair)
    _score("nll", "NLL", "nll", False, 2, "distribution", low=None),
    _score("nll_mixture", "NLL mixture", "nll_mixture", False, 2, "distribution", low=None),
    _score("coverage_1sigma", "cov 1σ", "coverage_1sigma", None, 3, "distribution", high=1.0),
    _score("coverage_2sigma", "cov 2σ", "coverage_2sigma", None, 3, "distribution", high=1.0),
    _score("coverage_gap", "cov gap", "coverage_gap", False, 3, "distribution", high=1.0),
    # K guesses for every row (a row without its own sampling: draws of its errors' Gaussian)
    _length("ade_{unit}_eqk", "ADE eq-K", "equal_k", "ade_eqk", "equal_k", "ade"),
    _length("fde_{unit}_eqk", "FDE eq-K", "equal_k", "fde_eqk", "equal_k", "fde"),
    _overlap("fiou_eqk", "FIOU eq-K", "equal_k", "fiou_eqk", "equal_k"),
    # the paper's protocol: best-of-K over the row's own modes (an oracle picks)
    _length("ade_{unit}", "ADE", "best_of_k", "ade", "paper", "ade"),
    _length("fde_{unit}", "FDE", "best_of_k", "fde", "paper", "fde"),
    _overlap("fiou", "FIOU", "best_of_k", "fiou", "paper"),
    # the ego prior's worth: the box stream's top-1 with the true and a constant ego future
    *(
        MetricDef(
            f"{m}_{{unit}}_top1_{p}",
            f"{m.upper()} top-1 {p.replace('_', ' ')}",
            "prior",
            f"{m}_top1_{p}",
            streams=("box",),
            table="prior",
        )
        for p in PRIORS
        for m in ("ade", "fde")
    ),
    # one oracle choice per scene (the agents of a frame share their ego futures)
    MetricDef("ade_{unit}_scene", "ADE scene", "scene", "ade_scene", streams=("box",)),
    MetricDef("fde_{unit}_scene", "FDE scene", "scene", "fde_scene", streams=("box",)),
    # more of the field's measures
    MetricDef("min_fde_{unit}", "minFDE", "best_of_k", "min_fde"),
    MetricDef("max_fiou", "max FIOU", "best_of_k", "max_fiou", True, ("box",), False, high=1.0),
    MetricDef(
        "miss_rate", "miss rate", "best_of_k", "miss_rate", length=False, decimals=3, high=1.0
    ),
    MetricDef("brier_min_fde_{unit}", "Brier-minFDE", "best_of_k", "brier_min_fde"),
    *(
        MetricDef(
            f"ade_{{unit}}_top1_{h:g}s", f"ADE top-1 {h:g} s", "best_of_k", f"ade_top1_{h:g}s"
        )
        for h in HORIZONS_S
    ),
    _score("coverage_raw_1sigma", "raw cov 1σ", "coverage_raw_1sigma", None, 3, high=1.0),
    _score("coverage_raw_2sigma", "raw cov 2σ", "coverage_raw_2sigma", None, 3, high=1.0),
    _score("coverage_raw_gap", "raw cov gap", "coverage_raw_gap", False, 3, high=1.0),
]


def register_metric(
    metric: MetricDef, group: Callable[[str, int, MetricContext], Metric] | None = None
) -> MetricDef:
    """Add ``metric`` to the table (and, when it comes from a new Metric class, its group)."""
    if group is not None:
        GROUPS[metric.source] = group
    if metric.source not in GROUPS:
        raise ValueError(f"metric {metric.key}: no metric group {metric.source!r}")
    METRICS.append(metric)
    return metric


def unregister_metric(metric: MetricDef) -> None:
    """Take ``metric`` out of the table again (tests that add one)."""
    METRICS.remove(metric)


def metrics_of(stream: str, paper: bool | None = None, table: str | None = None) -> list[MetricDef]:
    """The table's metrics of ``stream`` in its order (``paper``: only / not the paper's;
    ``table``: only those of one report table)."""
    return [
        m
        for m in METRICS
        if stream in m.streams
        and (paper is None or m.paper == paper)
        and (table is None or m.table == table)
    ]


def by_measure(stream: str, table: str) -> list[MetricDef]:
    """The ADE / FDE / FIOU of one protocol's table (what a claim compares under it)."""
    return [m for m in metrics_of(stream, table=table) if m.measure is not None]


def key_of(stream: str, value: str) -> str:
    """The ``metrics.json`` key of the metric its group computes as ``value``."""
    return next(m.name(stream) for m in metrics_of(stream) if m.value == value)


class MetricSet(nn.Module):
    """The Metric objects of one stream's metrics (one per group the table uses), updated with
    ``Scored`` batches; ``results()`` is the stream's block of ``metrics.json`` (every key, None
    where its group saw nothing), ``per_group()`` its per-video breakdown."""

    def __init__(
        self,
        stream: str,
        groups: int = 0,
        only: tuple[str, ...] | None = None,
        context: MetricContext | None = None,
    ):
        super().__init__()
        self.stream = stream
        self.defs = [m for m in metrics_of(stream) if only is None or m.source in only]
        sources = dict.fromkeys(m.source for m in self.defs)
        context = context or MetricContext()
        self.groups = nn.ModuleDict(
            {name: GROUPS[name](stream, groups, context) for name in sources}
        )

    def update(self, scored: Scored) -> None:
        for metric in self.groups.values():
            metric.update(scored)

    def reset(self) -> None:
        for metric in self.groups.values():
            metric.reset()

    def seen(self, source: str) -> bool:
        return bool(self.groups[source].update_called) and bool(self.groups[source].samples_sum > 0)

    def tensors(self) -> dict[str, torch.Tensor]:
        """Every key whose group saw data, as the float64 tensor its Metric computes."""
        computed = {s: m.compute() for s, m in self.groups.items() if self.seen(s)}
        return {
            m.name(self.stream): computed[m.source][m.value]
            for m in self.defs
            if m.source in computed and m.value in computed[m.source]
        }

    def results(self) -> dict[str, float | None]:
        tensors = self.tensors()
        return {
            m.name(self.stream): float(tensors[m.name(self.stream)])
            if m.name(self.stream) in tensors
            else None
            for m in self.defs
        }

    def per_group(self, names: list[str]) -> dict[str, dict[str, Any]] | None:
        """Per group with samples: ``{"windows": n, key: value}`` for the per-video metrics."""
        shown = [m for m in self.defs if m.per_video and self.seen(m.source)]
        if not shown:
            return None
        parts = {s: self.groups[s].by_group() for s in dict.fromkeys(m.source for m in shown)}
        shown = [m for m in shown if m.value in parts[m.source]]
        count = parts[shown[0].source]["count"]
        out = {}
        for i, name in enumerate(names):
            if int(count[i]):
                values = {
                    m.name(self.stream): round(float(parts[m.source][m.value][i]), 4) for m in shown
                }
                out[name] = {"windows": int(count[i]), **values}
        return out
