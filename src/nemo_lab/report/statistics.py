"""Intervals for the report: 95 % bootstrap intervals over test videos (sequences), the unit
a test set is drawn in (windows of one video overlap and share its scene, so they are not
independent), paired over videos for a difference between two rows.

A row's value is its test windows' mean pooled over videos: each video's per-video mean
(averaged over the runs that tested it: the seeds) weighted by its windows. A bootstrap draws
the videos with replacement (``DRAWS`` times, a fixed seed: the report is deterministic) and
takes the 2.5 and 97.5 percentiles of that mean. A difference of two rows is taken video by
video (the same videos: paired; each row's video mean is over the seeds it ran, the same seeds
where both rows ran them all) before it is drawn, so what the two rows share (a hard video)
cancels. A difference over fewer than ``MIN_VIDEOS`` videos gives no verdict:
a percentile interval of so few excludes 0 whenever they all favour one row, which chance
alone gives 1 time in 16 with 5 videos (two-sided); 6 is the fewest a sign test needs to
reach 5 %.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

DRAWS = 2000
LEVEL = 0.95
MIN_VIDEOS = 6


@dataclass(frozen=True)
class Estimate:
    """A pooled mean and its bootstrap interval (``low``/``high`` None with one video) over
    ``videos`` test videos (0: not recorded)."""

    value: float
    low: float | None
    high: float | None
    videos: int = 0

    def excludes_zero(self) -> int:
        """+1 when the whole interval is above 0, -1 below, 0 when it holds 0, is unknown or
        rests on fewer than ``MIN_VIDEOS`` videos."""
        if self.low is None or self.high is None or self.videos < MIN_VIDEOS:
            return 0
        return 1 if self.low > 0 else (-1 if self.high < 0 else 0)


def per_video_means(runs: list[dict], key: str) -> dict[str, tuple[int, float]]:
    """Video -> (windows, mean of ``key`` over the runs' ``per_video`` entries of it)."""
    values: dict[str, list[float]] = {}
    windows: dict[str, int] = {}
    for per_video in runs:
        for video, entry in (per_video or {}).items():
            if isinstance(entry.get(key), int | float):
                values.setdefault(video, []).append(float(entry[key]))
                windows[video] = int(entry["windows"])
    return {v: (windows[v], float(np.mean(x))) for v, x in values.items()}


def _bootstrap(values: np.ndarray, weights: np.ndarray) -> Estimate:
    value = float(np.average(values, weights=weights))
    if len(values) < 2:
        return Estimate(value, None, None, len(values))
    rng = np.random.default_rng(0)
    picks = rng.integers(0, len(values), size=(DRAWS, len(values)))
    w = weights[picks]
    means = (values[picks] * w).sum(1) / w.sum(1)
    tail = (1 - LEVEL) / 2 * 100
    low, high = np.percentile(means, [tail, 100 - tail])
    return Estimate(value, float(low), float(high), len(values))


def estimate(runs: list[dict], key: str) -> Estimate | None:
    """The pooled mean of ``key`` over the runs' per-video breakdowns, with its interval."""
    table = per_video_means(runs, key)
    if not table:
        return None
    windows = np.array([w for w, _ in table.values()], dtype=float)
    return _bootstrap(np.array([m for _, m in table.values()]), windows)


def difference(better: list[dict], worse: list[dict], key: str) -> Estimate | None:
    """The pooled difference ``better - worse`` of ``key`` over the videos both rows tested,
    paired video by video (and so over the seeds that tested them), with its interval."""
    a, b = per_video_means(better, key), per_video_means(worse, key)
    common = sorted(set(a) & set(b))
    if not common:
        return None
    windows = np.array([a[v][0] for v in common], dtype=float)
    return _bootstrap(np.array([a[v][1] - b[v][1] for v in common]), windows)
