"""A table's rows -> its report: the paper's rows in the paper's order with the paper's values,
ours as mean +- std over the runs of one protocol, the non-oracle columns, the claims, the
per-sequence view, what failed or was left out, and how the numbers were produced."""

from __future__ import annotations

import csv
import io
import math

from nemo_lab.core.runfolder import git_revision
from nemo_lab.metrics.registry import key_of
from nemo_lab.report.aggregate import RowResult, claims, per_video
from nemo_lab.report.document import Document
from nemo_lab.report.paper import TABLES

TITLES = {1: "Table I: future ego-motion prediction", 2: "Table II: future object localisation"}


def _mean_std(mean: float | None, std: float | None, digits: int) -> str:
    if mean is None:
        return "-"
    return _fmt(mean, digits) if std is None else f"{_fmt(mean, digits)} ± {_fmt(std, digits)}"


def _fmt(value: float | None, digits: int) -> str:
    return (
        "-"
        if value is None or (isinstance(value, float) and math.isnan(value))
        else f"{value:.{digits}f}"
    )


def _baseline(results: list[RowResult]) -> RowResult | None:
    """The reference row (Const-Vel), what the ratios divide by, if it has runs."""
    reference = next((r for r in results if r.row.role == "reference"), None)
    return reference if reference is not None and reference.group is not None else None


def render(
    table: int,
    results: list[RowResult],
    left_out: list[str],
    command: str | None = None,
    wall_time_s: float | None = None,
    figures: dict[str, str] | None = None,
) -> tuple[Document, str]:
    """The report document and its CSV (one line per row and protocol group)."""
    stream, metrics, extra = TABLES[table].stream, TABLES[table].metrics, TABLES[table].extras
    groups = [(r, g) for r in results for g in r.groups]
    ks = sorted({k for _, g in groups for k in g.ks})
    folds = sorted({f for _, g in groups for f in g.folds})
    doc = Document(TITLES[table])
    k_text = ", ".join(map(str, ks)) if ks else "-"
    doc.paragraph(
        f"Paper = Malla et al., NEMO, Table {'I' if table == 1 else 'II'} (HEV-I). Ours = mean ± "
        f"std over the runs of a row ({'seeds x folds' if folds else 'seeds'}); best-of-K with "
        f"**K = {k_text}** (the mode with the lowest ADE: an oracle); top-1 = the mode the "
        "model itself ranks first (no oracle). Ratio = row / Const-Vel of the same runs. Lower "
        "is better except FIOU."
    )
    if len(ks) > 1:
        doc.paragraph("**Warning: the runs used different K; rows are not comparable.**")
    base = _baseline(results)
    header = ["Row", "Runs"]
    for metric in metrics:
        name = metric.title(stream)
        header += [f"{name} paper", f"{name} ours", f"{name} / Const-Vel"]
    header += [metric.title(stream) for metric in extra]
    rows, csv_rows = [], []
    csv_header = ["row", "experiment", "group", "runs", "seeds", "folds", "debug", "status"]
    for metric in (*metrics, *extra):
        key = metric.name(stream)
        csv_header += [f"paper {key}", f"ours {key} mean", f"ours {key} std"]
    for res in results:
        listed = res.groups or [None]
        for i, group in enumerate(listed):
            label = res.row.label + (f" [protocol {i + 1}]" if len(res.groups) > 1 else "")
            status = "ok" if group else ("FAILED" if res.failed else "MISSING")
            if group and group.debug:
                label += f" (debug: {group.debug})"
            cells = [
                label + ("" if group else f" **{status}**"),
                str(len(group.runs) if group else 0),
            ]
            line = [res.row.label, res.row.experiment, *_identity(group), status]
            for m, metric in enumerate(metrics):
                key, digits = metric.name(stream), metric.digits(stream)
                paper = None if res.row.paper is None else res.row.paper[m]
                mean = group.mean(stream, key) if group else None
                std = group.std(stream, key) if group else None
                ref = (
                    base.group.mean(stream, key)
                    if base and group and base.group.protocol == group.protocol
                    else None
                )
                ratio = None if mean is None or not ref else mean / ref
                cells += [
                    _fmt(paper, digits),
                    _mean_std(mean, std, digits),
                    _fmt(ratio, 2),
                ]
                line += [paper, mean, std]
            for metric in extra:
                key = metric.name(stream)
                mean = group.mean(stream, key) if group else None
                cells.append(_fmt(mean, metric.digits(stream)))
                line += [None, mean, group.std(stream, key) if group else None]
            rows.append(cells)
            csv_rows.append(line)
    doc.table(header, rows)
    doc.heading("The paper's claims on our runs")
    doc.items(
        [f"{text}: **{verdict}** ({detail})" for text, verdict, detail in claims(table, results)]
    )
    _against_baselines(doc, table, results)
    _non_oracle(doc, table, results)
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
        doc.heading("Left out (debug runs; report allow_debug=true to include them, marked)")
        doc.items(left_out)
    _provenance(doc, groups, command, wall_time_s)
    if figures:
        doc.heading("Figures")
        for caption, path in figures.items():
            doc.image(caption, path)
    out = io.StringIO()
    writer = csv.writer(out)
    writer.writerow(csv_header)
    for line in csv_rows:
        writer.writerow(["" if v is None else v for v in line])
    return doc, out.getvalue()


def _identity(group) -> list:
    """group key, runs, seeds, folds, debug of a group (empty for a row without runs)."""
    if group is None:
        return ["", 0, "", "", ""]
    seeds = " ".join(map(str, group.seeds))
    folds = " ".join(map(str, group.folds))
    return [group.key, len(group.runs), seeds, folds, group.debug or ""]


def _against_baselines(doc: Document, table: int, results: list[RowResult]) -> None:
    """Each learned row against every baseline row of its protocol, metric by metric: the bar
    a user would pick instead (issue 14), stated row by row rather than left to the reader."""
    stream, metrics = TABLES[table].stream, TABLES[table].metrics
    baselines = [r for r in results if r.row.baseline and r.group is not None]
    lines = []
    for res in results:
        if res.row.baseline or res.group is None:
            continue
        peers = [b for b in baselines if b.group.protocol == res.group.protocol]
        cells, lost = [], False
        for metric in metrics:
            key, higher_better = metric.name(stream), metric.higher_is_better
            ours = res.group.mean(stream, key)
            means = ((b.row.label, b.group.mean(stream, key)) for b in peers)
            theirs = [(label, v) for label, v in means if v is not None]
            if ours is None or not theirs:
                continue
            better = [(lb, v) for lb, v in theirs if (v >= ours if higher_better else v <= ours)]
            if better:
                lost = True
                beaten_by = ", ".join(f"{label} {v:.4g}" for label, v in better)
                cells.append(f"{key} {ours:.4g} **does not beat** {beaten_by}")
            else:
                cells.append(f"{key} {ours:.4g} beats all")
        if cells:
            verdict = "**below a baseline**" if lost else "beats every baseline"
            lines.append(f"{res.row.label} ({verdict}): " + "; ".join(cells))
    if lines:
        doc.heading("Learned rows against every baseline row (means of the same protocol)")
        doc.items(lines)


def _non_oracle(doc: Document, table: int, results: list[RowResult]) -> None:
    stream = TABLES[table].stream
    base = _baseline(results)
    if base is None:
        return
    key, top_key = key_of(stream, "ade"), key_of(stream, "ade_top1")
    ref = base.group.mean(stream, key)
    lines = []
    for res in results:
        if res is base or res.group is None or res.group.protocol != base.group.protocol:
            continue
        top = res.group.mean(stream, top_key)
        if top is None:
            continue
        verdict = "beats" if top < ref else "does not beat"
        lines.append(f"{res.row.label}: top-1 {key} {top:.4g} **{verdict}** Const-Vel {ref:.4g}")
    if lines:
        doc.heading("Without the oracle: the model's own top mode against Const-Vel")
        doc.items(lines)


def _sequences(doc: Document, table: int, results: list[RowResult]) -> None:
    stream = TABLES[table].stream
    first = TABLES[table].metrics[0]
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
        cells += [_fmt((entry["rows"].get(label) or {}).get(key), digits) for label in shown]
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
    if run.payload.get("box") is not None:
        parts.append("flow" if run.payload["box"].get("flow") else "no flow")
    return ", ".join(parts)
