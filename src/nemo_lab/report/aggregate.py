"""Runs of a table -> its rows: each row's groups of comparable runs and their statistics
(means, spreads, intervals over the test videos)."""

from __future__ import annotations

import statistics
from dataclasses import dataclass, field
from typing import Any

from nemo_lab.report.collect import RunRecord, protocol_key, run_identity
from nemo_lab.report.paper import TABLES, Row
from nemo_lab.report.statistics import Estimate, estimate


@dataclass
class Group:
    """Comparable runs of one row (seeds and folds of one config on one dataset)."""

    key: str
    runs: list[RunRecord] = field(default_factory=list)

    @property
    def protocol(self) -> str:
        return protocol_key(self.runs[0])

    def values(self, stream: str, key: str) -> list[float]:
        parts = ((run.payload or {}).get(stream) or {} for run in self.runs)
        return [float(part[key]) for part in parts if isinstance(part.get(key), int | float)]

    def mean(self, stream: str, key: str) -> float | None:
        values = self.values(stream, key)
        return statistics.fmean(values) if values else None

    def std(self, stream: str, key: str) -> float | None:
        values = self.values(stream, key)
        return statistics.stdev(values) if len(values) > 1 else None  # one run: no spread

    def per_video(self, stream: str) -> list[dict]:
        """Each run's per-video breakdown of ``stream`` (what the intervals are drawn from)."""
        return [((run.payload or {}).get(stream) or {}).get("per_video") or {} for run in self.runs]

    def videos(self, stream: str) -> frozenset[str]:
        """The test videos its runs tested (what its values pool over)."""
        return frozenset(video for part in self.per_video(stream) for video in part)

    def estimate(self, stream: str, key: str) -> Estimate | None:
        """The pooled mean of ``key`` over the test videos and its 95 % bootstrap interval; a
        run without a per-video breakdown gives its mean only."""
        pooled = estimate(self.per_video(stream), key)
        if pooled is not None:
            return pooled
        mean = self.mean(stream, key)
        return None if mean is None else Estimate(mean, None, None)

    @property
    def seeds(self) -> list[int]:
        return sorted({int(run.config.get("seed", 0)) for run in self.runs})

    @property
    def folds(self) -> list[int]:
        folds = {
            ((run.config.get("data") or {}).get("folds") or {}).get("index") for run in self.runs
        }
        return sorted((f for f in folds if f is not None), key=str)

    @property
    def ks(self) -> set[int]:
        return {int(run.payload["k"]) for run in self.runs if run.payload}

    @property
    def debug(self) -> str | None:
        return self.runs[0].debug

    @property
    def first(self) -> RunRecord:
        """The run whose figures the report shows: the lowest seed, then the lowest fold (not
        the job number, which depends on the order a sweep launched its jobs in)."""

        def order(run: RunRecord) -> tuple[int, str, str]:
            folds = (run.config.get("data") or {}).get("folds") or {}
            return (int(run.config.get("seed", 0)), str(folds.get("index") or 0), str(run.folder))

        return min(self.runs, key=order)


def other_videos(a: Group, b: Group, stream: str) -> str | None:
    """Why two groups' values cannot be set side by side: they pool over different test videos
    (a row run on fewer folds, under another split), or None (the same, or not recorded)."""
    mine, theirs = a.videos(stream), b.videos(stream)
    if mine == theirs or not mine or not theirs:
        return None
    return (
        f"the rows tested different test videos ({len(mine)} and {len(theirs)}, "
        f"{len(mine & theirs)} in common)"
    )


def tested_videos(results: list[RowResult]) -> dict[str, frozenset[str]]:
    """Per protocol: every test video some row of it tested (a row that tested fewer is
    partial)."""
    tested: dict[str, frozenset[str]] = {}
    for res in results:
        for group in res.groups:
            videos = group.videos(res.stream)
            tested[group.protocol] = tested.get(group.protocol, frozenset()) | videos
    return tested


@dataclass
class RowResult:
    """A table row: its groups of successful runs and its failed runs."""

    row: Row
    stream: str
    groups: list[Group] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)

    @property
    def group(self) -> Group | None:
        """The row's one group, or None when it has none or several (then nothing is
        averaged across them, and the row takes part in no claim)."""
        return self.groups[0] if len(self.groups) == 1 else None


def rows_of(
    table: int, runs: list[RunRecord], allow_debug: bool
) -> tuple[list[RowResult], list[str]]:
    """The table's rows in the paper's order, and the runs of the table left out, each with
    why (an evaluation, a debug run when not allowed, a copy of another run). Runs of other
    tables are ignored."""
    stream, metrics, rows = TABLES[table].stream, TABLES[table].metrics, TABLES[table].rows
    by_task = {row.task_name: RowResult(row, stream) for row in rows}
    by_experiment = {row.experiment: by_task[row.task_name] for row in rows}
    left_out = []
    seen: dict[tuple, RunRecord] = {}
    for run in runs:
        result = by_task.get(run.task_name) or by_experiment.get(run.experiment)
        if result is None:
            continue
        if run.payload is not None and "evaluated" in run.payload:
            left_out.append(f"{run.folder}: an evaluation (nemo-lab eval), not a training run")
            continue
        if run.error is not None:
            result.failed.append(f"{run.folder} (seed {run.config.get('seed')}): {run.error}")
            continue
        part = (run.payload or {}).get(stream) or {}
        if any(part.get(m.name(stream)) is None for m in metrics):
            result.failed.append(f"{run.folder}: metrics.json lacks {stream} metrics")
            continue
        if run.debug and not allow_debug:
            left_out.append(f"{run.folder}: a {run.debug} run (allow_debug=true includes it)")
            continue
        identity = run_identity(run)
        key = identity[0]  # the group: runs of one experiment under one config
        if identity in seen:  # a copied run folder is the same run, not another seed
            left_out.append(
                f"{run.folder}: the same run as {seen[identity].folder} (config, seed and fold), "
                "counted once"
            )
            continue
        seen[identity] = run
        group = next((g for g in result.groups if g.key == key), None)
        if group is None:
            group = Group(key)
            result.groups.append(group)
        group.runs.append(run)
    return [by_task[row.task_name] for row in rows], left_out


def per_video(results: list[RowResult], keys: tuple[str, ...]) -> dict[str, dict[str, Any]]:
    """Per test video: its windows (as tested, summed over runs of one row) and, per row, the
    mean of ``keys`` over the runs that tested it."""
    table: dict[str, dict[str, Any]] = {}
    for res in results:
        if res.group is None:
            continue
        for run in res.group.runs:
            videos = ((run.payload or {}).get(res.stream) or {}).get("per_video") or {}
            for video, values in videos.items():
                entry = table.setdefault(video, {"windows": values["windows"], "rows": {}})
                cell = entry["rows"].setdefault(res.row.label, {k: [] for k in keys})
                for key in keys:
                    if isinstance(values.get(key), int | float):  # null: not scored there
                        cell[key].append(values[key])
    for entry in table.values():
        for label, cell in entry["rows"].items():
            entry["rows"][label] = {k: statistics.fmean(v) if v else None for k, v in cell.items()}
    return table
