"""A table's rows -> its report: one table per protocol (the top-1 headline, the distribution,
equal K, the paper's with its values), each value with its interval over the test videos;
the paper's claims under each protocol; the learned rows against the baselines; the
per-sequence view; what failed or was left out; how the numbers were produced."""

from __future__ import annotations

from nemo_lab.core.provenance import git_revision
from nemo_lab.metrics.registry import by_measure, metrics_of
from nemo_lab.report.aggregate import RowResult, other_videos, per_video
from nemo_lab.report.claims import PROTOCOLS, claims
from nemo_lab.report.document import Document
from nemo_lab.report.paper import TABLES
from nemo_lab.report.statistics import MIN_VIDEOS
from nemo_lab.report.tables import fmt, metric_tables, table_csv

TITLES = {1: "Table I: future ego-motion prediction", 2: "Table II: future object localisation"}


def _protocol(name: str) -> str:
    return PROTOCOLS[name].split(" (")[0]


def render(
    table: int,
    results: list[RowResult],
    left_out: list[str],
    command: str | None = None,
    wall_time_s: float | None = None,
    figures: dict[str, str] | None = None,
) -> tuple[Document, str]:
    """The report document and its CSV (one line per row and protocol group)."""
    groups = [(r, g) for r in results for g in r.groups]
    ks = sorted({k for _, g in groups for k in g.ks})
    folds = sorted({f for _, g in groups for f in g.folds})
    doc = Document(TITLES[table])
    k_text = ", ".join(map(str, ks)) if ks else "-"
    runs = "seeds x folds" if folds else "seeds"
    doc.paragraph(
        f"Paper = Malla et al., NEMO, Table {'I' if table == 1 else 'II'} (HEV-I). Ours = the "
        f"test windows' mean pooled over the runs of a row ({runs}) and, in brackets, its 95 % "
        f"bootstrap interval over the test videos (sequences). **K = {k_text}**. Quote the "
        "headline (top-1: each row's own most likely forecast, no oracle) and the proper "
        "scores; equal K compares rows that all get K guesses; the paper's protocol (best-of-K "
        "of each row's own modes) is kept for comparison with the paper: it gives a row "
        "without sampling one guess against the others' K. Lower is better except FIOU; "
        "coverage has an ideal."
    )
    if len(ks) > 1:
        doc.paragraph("**Warning: the runs used different K; rows are not comparable.**")
    metric_tables(doc, table, results)
    doc.heading("The paper's claims on our runs, under each protocol")
    doc.paragraph(
        "A measure holds when the 95 % interval of the paired difference over the test videos "
        "favours the claim, does not hold when it favours the other row, and is not resolved "
        f"when it holds 0 or rests on fewer than {MIN_VIDEOS} test videos (a sign test's "
        "fewest for 5 %); a claim holds only when every measure does. Otherwise: partly "
        "(some measures hold, none goes against), partly fails (some go against, none holds), "
        "mixed (some hold, some go against)."
    )
    lines = []
    for claim in claims(table, results):
        parts = [f"{_protocol(v.protocol)}: **{v.verdict}** ({v.detail})" for v in claim.verdicts]
        lines.append(f"{claim.text}: " + "; ".join(parts))
    doc.items(lines)
    _against_baselines(doc, table, results)
    _sequences(doc, table, results)
    failed = [f for r in results for f in r.failed]
    if failed:
        doc.heading("Failed runs")
        doc.items(failed)
    missing = [r.row.label for r in results if not r.groups and not r.failed]
    if missing:
        doc.heading("Missing rows")
        doc.items([", ".join(missing)])
    if left_out:
        doc.heading("Left out (debug runs are included only with allow_debug=true, marked)")
        doc.items(left_out)
    _provenance(doc, groups, command, wall_time_s)
    if figures:
        doc.heading("Figures")
        for caption, path in figures.items():
            doc.image(caption, path)
    return doc, table_csv(table, results)


def _beaten(res: RowResult, peers: list[RowResult], stream: str, protocol: str) -> list[str]:
    """Per measure: whether ``res`` beats every baseline of ``peers``, else which do it."""
    cells = []
    for metric in by_measure(stream, protocol):
        key, higher = metric.name(stream), metric.higher_is_better
        ours = res.group.estimate(stream, key)
        theirs = [(b.row.label, b.group.estimate(stream, key)) for b in peers]
        theirs = [(label, e.value) for label, e in theirs if e is not None]
        if ours is None or not theirs:
            continue
        better = [(lb, v) for lb, v in theirs if (v >= ours.value if higher else v <= ours.value)]
        if better:
            beaten_by = ", ".join(f"{label} {v:.4g}" for label, v in better)
            cells.append(f"{key} {ours.value:.4g} **does not beat** {beaten_by}")
        else:
            cells.append(f"{key} {ours.value:.4g} beats all")
    return cells


def _against_baselines(doc: Document, table: int, results: list[RowResult]) -> None:
    """Each learned row against every baseline row of its protocol, under top-1 and equal K,
    measure by measure: the bar a user would pick instead, stated row by row."""
    stream = TABLES[table].stream
    baselines = [r for r in results if r.row.baseline and r.group is not None]
    lines = []
    for protocol in ("top1", "equal_k"):
        for res in results:
            if res.row.baseline or res.group is None:
                continue
            peers = [b for b in baselines if b.group.protocol == res.group.protocol]
            apart = [b for b in peers if other_videos(res.group, b.group, stream)]
            peers = [b for b in peers if b not in apart]
            cells = _beaten(res, peers, stream, protocol)
            if cells and apart:
                names = ", ".join(b.row.label for b in apart)
                cells.append(f"not compared with {names} (other test videos)")
            if cells:
                lost = any("does not beat" in c for c in cells)
                verdict = "**below a baseline**" if lost else "beats every baseline"
                if apart and not lost:
                    verdict += " compared"
                head = f"{_protocol(protocol)}, {res.row.label} ({verdict}): "
                lines.append(head + "; ".join(cells))
    if lines:
        doc.heading("Learned rows against every baseline row (pooled values, same protocol)")
        doc.items(lines)


def _sequences(doc: Document, table: int, results: list[RowResult]) -> None:
    stream = TABLES[table].stream
    first = metrics_of(stream, table="top1")[0]
    key = first.name(stream)
    videos = per_video(results, (key,))
    folds = any(g.folds for r in results for g in r.groups)
    if not videos or not (folds or len(videos) <= 40):
        return
    total = sum(v["windows"] for v in videos.values()) or 1
    shown = [r.row.label for r in results if r.group is not None]
    doc.heading(f"Per test sequence ({key}; the share of the test windows each contributes)")
    header = ["Sequence", "Windows", "Share", *shown]
    rows = []
    for video in sorted(videos):
        entry = videos[video]
        cells = [video, str(entry["windows"]), f"{entry['windows'] / total:.1%}"]
        digits = first.digits(stream)
        cells += [fmt((entry["rows"].get(label) or {}).get(key), digits) for label in shown]
        rows.append(cells)
    doc.table(header, rows)


def _provenance(
    doc: Document, groups: list, command: str | None, wall_time_s: float | None
) -> None:
    runs = [run for _, g in groups for run in g.runs]
    doc.heading("How these numbers were produced")
    lines = []
    if command:
        lines.append(f"command: `{command}`")
    revisions = sorted({str(run.payload.get("git_rev")) for run in runs if run.payload})
    lines.append(
        f"git revision(s) of the runs: {', '.join(revisions) or '-'}; report by {git_revision()}"
    )
    datasets = sorted({_data(run) for run in runs})
    lines += [f"data: {d}" for d in datasets]
    seconds = sum(float(run.payload.get("runtime_s", 0.0)) for run in runs if run.payload)
    text = f"summed run time of the jobs: {seconds / 60:.1f} min"
    if wall_time_s:
        text += f"; wall clock of the sweep: {wall_time_s / 60:.1f} min"
    lines.append(text)
    shared = sum(bool(run.payload.get("reused_stages")) for run in runs if run.payload)
    if shared:
        lines.append(
            f"{shared} of {len(runs)} runs loaded their ego stage from another row's run "
            "(identical stage, the same numbers; `reused_stages` in metrics.json names it)"
        )
    mixed = [run for run in runs if run.payload and len(run.payload.get("code") or []) > 1]
    if mixed:
        lines.append(
            f"{len(mixed)} of {len(runs)} runs resumed under changed code (their stages ran "
            f"more than one package source; `code` in metrics.json), first: {mixed[0].folder}"
        )
    doc.items(lines)


def _data(run) -> str:
    data = run.payload.get("data", {})
    parts = [
        str(data.get("source")),
        f"{data.get('videos')} videos",
        f"{data.get('tracks')} tracks",
    ]
    generator = data.get("generator") or {}
    if "seed" in generator:
        parts.append(f"generator seed {generator['seed']}")
    # whether the data has flow (runs before it was recorded: whether their box stream read it)
    has_flow = data.get("has_flow", (run.payload.get("box") or {}).get("flow"))
    if run.payload.get("box") is not None:
        parts.append("flow" if has_flow else "no flow")
    return ", ".join(parts)
