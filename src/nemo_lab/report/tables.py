"""The report's metric tables: one per protocol (``metrics.registry`` ``table``), each row a
table row of one protocol group, each cell the pooled value and its 95 % interval over the
test videos, the paper's values beside ours in the paper's table, the ratio to Const-Vel
where a length is a length. Also the CSV of every metric of every row."""

from __future__ import annotations

import csv
import io
import math

from nemo_lab.metrics.registry import MetricDef, metrics_of
from nemo_lab.report.aggregate import Group, RowResult, other_videos, tested_videos
from nemo_lab.report.document import Document
from nemo_lab.report.paper import TABLES

SECTIONS = (
    (
        "top1",
        "Headline: each row's own most likely forecast (top-1, no oracle)",
        "What a driver gets: the mode the model ranks first (a point row's one forecast).",
    ),
    (
        "distribution",
        "The predictive distribution: proper scores and calibration",
        "NLL of the truth under Eq. 4's normal and under its mixture (a point row: the normal of "
        "its own training errors), each pair's one temperature fitted on validation; coverage of "
        "the 1- and 2-sigma ellipses (ideal 0.393 / 0.865) and the largest gap over the levels "
        "0.39, 0.5, 0.8, 0.86, 0.95 (a row whose gap stays large cannot be right at every level "
        "under one scale: its errors are not normal).",
    ),
    (
        "equal_k",
        "Equal K: best-of-K with K guesses for every row",
        "The oracle picks among K guesses for every row: the rows that sample their own modes, "
        "K draws of the Gaussian of its own errors for the others.",
    ),
    (
        "paper",
        "The paper's protocol: best-of-K over each row's own modes",
        "As the paper reports: an oracle picks the best of each row's own modes, so a row "
        "without sampling has one guess against the sampling rows' K. Kept for comparison "
        "with the paper, not the figure to quote.",
    ),
    (
        "prior",
        "The ego prior's worth: top-1 with the model's own, the true and a constant ego future",
        "The rows with an ego prior, their box stream conditioned on the ego stream's own "
        "futures (the headline's top-1), on the true future ego motion (an oracle: what the "
        "prior can give) and on the last observed ego motion held (what no ego forecast gives).",
    ),
    ("more", "More measures", "Miss rate, Brier-minFDE, top-1 ADE by horizon, raw coverage."),
)


def section_metrics(stream: str, section: str) -> list[MetricDef]:
    """The metrics of one report section (the prior section leads with the top-1 it varies)."""
    metrics = metrics_of(stream, table=section)
    if section == "prior" and metrics:
        top1 = [m for m in metrics_of(stream, table="top1") if m.measure in ("ade", "fde")]
        metrics = top1 + metrics
    return metrics


def fmt(value: float | None, digits: int) -> str:
    if value is None or (isinstance(value, float) and math.isnan(value)):
        return "-"
    return f"{value:.{digits}f}"


def reference(results: list[RowResult]) -> RowResult | None:
    """The reference row (Const-Vel), what the ratios divide by, if it has runs."""
    ref = next((r for r in results if r.row.role == "reference"), None)
    return ref if ref is not None and ref.group is not None else None


def _cell(group: Group | None, stream: str, metric: MetricDef) -> str:
    est = None if group is None else group.estimate(stream, metric.name(stream))
    if est is None:
        return "-"
    digits = metric.digits(stream)
    if est.low is None:
        return fmt(est.value, digits)
    return f"{fmt(est.value, digits)} [{fmt(est.low, digits)}, {fmt(est.high, digits)}]"


def _partial(group: Group, stream: str, tested: dict[str, frozenset[str]]) -> str | None:
    """The "N of M test videos" of a group that tested fewer videos than its protocol's rows
    did (fewer folds, say): its values pool over other videos than theirs. None otherwise."""
    mine, every = group.videos(stream), tested.get(group.protocol, frozenset())
    return None if not mine or mine == every else f"{len(mine)} of {len(every)} test videos"


def _labelled(res: RowResult, tested: dict[str, frozenset[str]]) -> list[tuple[str, Group | None]]:
    out = []
    for i, group in enumerate(res.groups or [None]):
        label = res.row.label + (f" [protocol {i + 1}]" if len(res.groups) > 1 else "")
        if group is None:
            label += " **FAILED**" if res.failed else " **MISSING**"
        else:
            partial = _partial(group, res.stream, tested)
            if partial:
                label += f" **PARTIAL** ({partial})"
            if group.debug:
                label += f" (debug: {group.debug})"
        out.append((label, group))
    return out


def metric_tables(doc: Document, table: int, results: list[RowResult]) -> None:
    """One table per protocol section, each metric as pooled value [95 % interval]."""
    stream = TABLES[table].stream
    base, tested = reference(results), tested_videos(results)
    for section, title, text in SECTIONS:
        metrics = section_metrics(stream, section)
        if not metrics:
            continue
        header = ["Row", "Runs"]
        for metric in metrics:
            name = metric.title(stream)
            header += [f"{name} paper", f"{name} ours"] if section == "paper" else [name]
            if metric.length and metric.measure and section in ("top1", "paper"):
                header.append(f"{name} / Const-Vel")
        rows = []
        for res in results:
            for label, group in _labelled(res, tested):
                if section == "prior" and not _has(group, stream, metrics[-1]):
                    continue  # a row without an ego prior
                cells = [label, str(len(group.runs) if group else 0)]
                for m, metric in enumerate(metrics):
                    if section == "paper":
                        paper = None if res.row.paper is None else res.row.paper[m]
                        cells.append(fmt(paper, metric.digits(stream)))
                    cells.append(_cell(group, stream, metric))
                    if metric.length and metric.measure and section in ("top1", "paper"):
                        cells.append(_ratio(group, base, stream, metric))
                rows.append(cells)
        if rows:
            doc.heading(title)
            doc.paragraph(text)
            doc.table(header, rows)


def _has(group: Group | None, stream: str, metric: MetricDef) -> bool:
    return group is not None and group.estimate(stream, metric.name(stream)) is not None


def _ratio(group: Group | None, base: RowResult | None, stream: str, metric: MetricDef) -> str:
    if group is None or base is None or base.group.protocol != group.protocol:
        return "-"
    if other_videos(group, base.group, stream):
        return "-"  # a ratio of means over different videos compares the videos too
    ours, ref = (g.estimate(stream, metric.name(stream)) for g in (group, base.group))
    return "-" if ours is None or ref is None or not ref.value else fmt(ours.value / ref.value, 2)


def table_csv(table: int, results: list[RowResult]) -> str:
    """One line per row and protocol group: identity, then for every metric the paper's value,
    our pooled value and interval, and the mean and std over runs."""
    stream = TABLES[table].stream
    metrics = metrics_of(stream)
    header = ["row", "experiment", "group", "runs", "seeds", "folds", "debug", "status"]
    for metric in metrics:
        key = metric.name(stream)
        header += [f"paper {key}", f"ours {key}", f"ours {key} ci low", f"ours {key} ci high"]
        header += [f"ours {key} mean", f"ours {key} std"]
    paper_metrics = [m.name(stream) for m in metrics if m.paper]
    tested = tested_videos(results)
    lines = []
    for res in results:
        for _, group in _labelled(res, tested):
            status = "ok" if group else ("FAILED" if res.failed else "MISSING")
            if group and _partial(group, stream, tested):
                status = "PARTIAL"
            line = [res.row.label, res.row.experiment, *_identity(group), status]
            for metric in metrics:
                key = metric.name(stream)
                paper = None
                if res.row.paper is not None and key in paper_metrics:
                    paper = res.row.paper[paper_metrics.index(key)]
                est = None if group is None else group.estimate(stream, key)
                pooled = (None, None, None) if est is None else (est.value, est.low, est.high)
                spread = (group.mean(stream, key), group.std(stream, key)) if group else (None,) * 2
                line += [paper, *pooled, *spread]
            lines.append(line)
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(header)
    for line in lines:
        writer.writerow(["" if v is None else v for v in line])
    return out.getvalue()


def _identity(group: Group | None) -> list:
    """group key, runs, seeds, folds, debug of a group (empty for a row without runs)."""
    if group is None:
        return ["", 0, "", "", ""]
    seeds = " ".join(map(str, group.seeds))
    folds = " ".join(map(str, group.folds))
    return [group.key, len(group.runs), seeds, folds, group.debug or ""]
