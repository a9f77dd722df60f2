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

from nemo_lab.metrics.classes import BestOfK, GaussianCalibration, Scored


@dataclass(frozen=True)
class StreamSpec:
    """What a stream's metrics share: the unit of its lengths and their decimals, the variance
    floor of its predictive distribution, its Gaussian pairs (box: centre and size)."""

    unit: str
    length_decimals: int
    min_variance: float
    pairs: int


STREAMS = {
    # (0.01 m/s)^2 and (0.01 rad/s)^2: below what a vehicle's odometry resolves
    "ego": StreamSpec(unit="m", length_decimals=4, min_variance=1e-4, pairs=1),
    # one square pixel, the resolution of the labels
    "box": StreamSpec(unit="px", length_decimals=2, min_variance=1.0, pairs=2),
}


@dataclass(frozen=True)
class MetricDef:
    """One metric of ``metrics.json``.

    ``key``: its name there (``{unit}`` -> the stream's unit); ``label``: the report's column;
    ``source``: the metric group (a ``Metric`` class in ``GROUPS``) and ``value`` the name its
    ``compute()`` gives it; ``higher_is_better``: None where neither is (coverage has an
    ideal); ``length``: a distance in the stream's unit (its decimals), else ``decimals``;
    ``paper``: a column of the paper's own table; ``per_video``: also broken down per video.
    """

    key: str
    label: str
    source: str
    value: str
    higher_is_better: bool | None = False
    streams: tuple[str, ...] = ("ego", "box")
    length: bool = True
    decimals: int = 4
    paper: bool = False
    per_video: bool = True

    def name(self, stream: str) -> str:
        return self.key.format(unit=STREAMS[stream].unit)

    def title(self, stream: str) -> str:
        """The report's label, with the unit of a length: ``ADE (px)``."""
        return f"{self.label} ({STREAMS[stream].unit})" if self.length else self.label

    def digits(self, stream: str) -> int:
        return STREAMS[stream].length_decimals if self.length else self.decimals


# The metric groups: name -> (stream, groups) -> the Metric that computes their values.
GROUPS: dict[str, Callable[[str, int], Metric]] = {
    "best_of_k": lambda stream, groups: BestOfK(with_iou=stream == "box", groups=groups),
    "calibration": lambda stream, groups: GaussianCalibration(
        STREAMS[stream].min_variance, STREAMS[stream].pairs, groups=groups
    ),
}

BOX = ("box",)
METRICS: list[MetricDef] = [
    MetricDef("ade_{unit}", "ADE", "best_of_k", "ade", paper=True),
    MetricDef("fde_{unit}", "FDE", "best_of_k", "fde", paper=True),
    MetricDef("fiou", "FIOU", "best_of_k", "fiou", True, BOX, length=False, paper=True),
    MetricDef("ade_{unit}_top1", "ADE top-1", "best_of_k", "ade_top1"),
    MetricDef("fde_{unit}_top1", "FDE top-1", "best_of_k", "fde_top1"),
    MetricDef("fiou_top1", "FIOU top-1", "best_of_k", "fiou_top1", True, BOX, length=False),
    MetricDef("min_fde_{unit}", "minFDE", "best_of_k", "min_fde"),
    MetricDef("max_fiou", "max FIOU", "best_of_k", "max_fiou", True, BOX, length=False),
    MetricDef("nll", "NLL", "calibration", "nll", length=False, decimals=2, per_video=False),
    MetricDef(
        "coverage_1sigma",
        "cov 1σ",
        "calibration",
        "coverage_1sigma",
        None,
        length=False,
        decimals=3,
        per_video=False,
    ),
    MetricDef(
        "coverage_2sigma",
        "cov 2σ",
        "calibration",
        "coverage_2sigma",
        None,
        length=False,
        decimals=3,
        per_video=False,
    ),
]


def register_metric(
    metric: MetricDef, group: Callable[[str, int], Metric] | None = None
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


def metrics_of(stream: str, paper: bool | None = None) -> list[MetricDef]:
    """The table's metrics of ``stream`` in its order (``paper``: only / not the paper's)."""
    return [m for m in METRICS if stream in m.streams and (paper is None or m.paper == paper)]


def key_of(stream: str, value: str) -> str:
    """The ``metrics.json`` key of the metric its group computes as ``value``."""
    return next(m.name(stream) for m in metrics_of(stream) if m.value == value)


class MetricSet(nn.Module):
    """The Metric objects of one stream's metrics (one per group the table uses), updated with
    ``Scored`` batches; ``results()`` is the stream's block of ``metrics.json`` (every key, None
    where its group saw nothing), ``per_group()`` its per-video breakdown."""

    def __init__(self, stream: str, groups: int = 0, only: tuple[str, ...] | None = None):
        super().__init__()
        self.stream = stream
        self.defs = [m for m in metrics_of(stream) if only is None or m.source in only]
        sources = dict.fromkeys(m.source for m in self.defs)
        self.groups = nn.ModuleDict({name: GROUPS[name](stream, groups) for name in sources})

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
            if m.source in computed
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
        count = parts[shown[0].source]["count"]
        out = {}
        for i, name in enumerate(names):
            if int(count[i]):
                values = {
                    m.name(self.stream): round(float(parts[m.source][m.value][i]), 4) for m in shown
                }
                out[name] = {"windows": int(count[i]), **values}
        return out
