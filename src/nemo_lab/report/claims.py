"""Whether the paper's claims hold on our runs, under each protocol, with their intervals.

A claim ("A improves on B") is checked for each measure it names (ADE, FDE, FIOU) under three
protocols: the paper's (best-of-K over each row's own modes: an oracle picks, and a row
without sampling has one guess), ``top1`` (each row's own most likely forecast: no oracle,
what a driver gets) and ``equal_k`` (best-of-K with K guesses for every row: the point rows'
guesses drawn from the Gaussian of their own errors). A measure's verdict comes from the 95 %
bootstrap interval of the paired difference over the test videos (``report.statistics``):
``holds`` when the whole interval favours A, ``does not hold`` when it favours B, ``not
resolved`` when it holds 0 or rests on fewer than ``MIN_VIDEOS`` videos. A claim holds under
a protocol only when every measure does.
"""

from __future__ import annotations

from dataclasses import dataclass

from nemo_lab.metrics.registry import MetricDef, by_measure
from nemo_lab.report.aggregate import RowResult, other_videos
from nemo_lab.report.paper import CLAIMS, TABLES
from nemo_lab.report.statistics import MIN_VIDEOS, difference

PROTOCOLS = {
    "paper": "the paper's protocol (best-of-K of each row's own modes, an oracle)",
    "top1": "top-1 (each row's own most likely forecast, no oracle)",
    "equal_k": "equal K (best-of-K with K guesses for every row)",
}


@dataclass(frozen=True)
class Verdict:
    protocol: str
    verdict: str  # holds, does not hold, partly, partly fails, mixed, not resolved, not checked
    detail: str


@dataclass(frozen=True)
class Claim:
    text: str
    verdicts: tuple[Verdict, ...]


def _measure_verdict(a: RowResult, b: RowResult, metric: MetricDef) -> tuple[int, str]:
    """+1 / -1 / 0 (favours A / B / unresolved) and the difference as text."""
    key = metric.name(a.stream)
    est = difference(a.group.per_video(a.stream), b.group.per_video(b.stream), key)
    if est is None:
        return 0, f"{key}: no per-video values"
    sign = est.excludes_zero()
    favour = sign if metric.higher_is_better else -sign
    digits = metric.digits(a.stream)
    interval = "" if est.low is None else f" [{est.low:+.{digits}f}, {est.high:+.{digits}f}]"
    if est.videos < MIN_VIDEOS:
        interval += f" over {est.videos} test videos (a verdict needs {MIN_VIDEOS})"
    return favour, f"{key} {est.value:+.{digits}f}{interval}"


def _combine(signs: list[int]) -> str:
    """One word for a claim's measures, never hiding a measure that goes against it: a mix of
    for and unresolved is ``partly``, of against and unresolved ``partly fails``, of for and
    against ``mixed``."""
    favour, against, unresolved = 1 in signs, -1 in signs, 0 in signs
    if favour and against:
        return "mixed"
    if favour:
        return "partly" if unresolved else "holds"
    if against:
        return "partly fails" if unresolved else "does not hold"
    return "not resolved"


def _comparable(a: RowResult, b: RowResult) -> str | None:
    """Why two rows cannot be compared, or None."""
    if a.group is None or b.group is None:
        return "a row has no run" if not (a.groups and b.groups) else "a row mixes protocols"
    if a.group.protocol != b.group.protocol:
        return "the two rows were run under different protocols"
    return other_videos(a.group, b.group, a.stream)


def _pair(a: RowResult, b: RowResult, measures: tuple[str, ...] | None) -> tuple[Verdict, ...]:
    why = _comparable(a, b)
    out = []
    for protocol in PROTOCOLS:
        if why is not None:
            out.append(Verdict(protocol, "not checked", why))
            continue
        metrics = [
            m for m in by_measure(a.stream, protocol) if measures is None or m.measure in measures
        ]
        results = [_measure_verdict(a, b, m) for m in metrics]
        verdict = _combine([s for s, _ in results])
        out.append(Verdict(protocol, verdict, "; ".join(d for _, d in results)))
    return tuple(out)


def _best(ours: RowResult, results: list[RowResult]) -> tuple[Verdict, ...]:
    """Ours against every other row with runs, measure by measure."""
    rivals = [r for r in results if r is not ours and r.group is not None]
    absent = [r.row.label for r in results if r.group is None]
    out = []
    for protocol in PROTOCOLS:
        if absent or ours.group is None:
            out.append(Verdict(protocol, "not checked", f"rows without runs: {absent}"))
            continue
        apart = [(r.row.label, why) for r in rivals if (why := _comparable(ours, r))]
        if apart:
            out.append(Verdict(protocol, "not checked", "; ".join(f"{r}: {w}" for r, w in apart)))
            continue
        signs, lost = [], []
        for metric in by_measure(ours.stream, protocol):
            for rival in rivals:
                sign, _ = _measure_verdict(ours, rival, metric)
                signs.append(sign)
                if sign == -1:
                    lost.append(f"{metric.name(ours.stream)}: {rival.row.label}")
        verdict = (
            "does not hold" if lost else ("holds" if all(s == 1 for s in signs) else "not resolved")
        )
        detail = (
            "better than it: " + ", ".join(lost)
            if lost
            else ("every interval favours it" if verdict == "holds" else "some intervals hold 0")
        )
        out.append(Verdict(protocol, verdict, detail))
    return tuple(out)


def claims(table: int, results: list[RowResult]) -> list[Claim]:
    """Every claim of ``table`` on ``results`` (rows in the paper's order), under each protocol."""
    by_exp = {r.row.experiment: r for r in results}
    out = []
    for better, worse, text, *only in CLAIMS[table]:
        measures = None if not only else ((only[0],) if isinstance(only[0], str) else only[0])
        measures = None if measures is None else tuple(m.split("_")[0] for m in measures)
        out.append(Claim(text, _pair(by_exp[better], by_exp[worse], measures)))
    ours = by_exp[TABLES[table].role("ours").experiment]
    label = ours.row.label.removesuffix(" (Ours)")
    out.append(Claim(f"{label} is best on every measure", _best(ours, results)))
    return out
