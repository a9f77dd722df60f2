"""The report's figures: each row's own figures (from its first run), minADE / minFDE against K
for the stochastic rows with the deterministic baselines as reference lines, and the paper's
numbers beside ours."""

from __future__ import annotations

from pathlib import Path

from nemo_lab.core.files import atomic_write
from nemo_lab.core.runfolder import FIGURES
from nemo_lab.metrics.classes import CURVE_KEYS
from nemo_lab.metrics.registry import STREAMS
from nemo_lab.report.aggregate import RowResult
from nemo_lab.report.paper import TABLES


def _label(res: RowResult) -> str:
    """A row's label in figures, marked when its runs used a debug preset (as in the tables)."""
    return res.row.label + (f" (debug: {res.group.debug})" if res.group.debug else "")


def report_figures(table: int, results: list[RowResult], out: Path) -> dict[str, str]:
    """Figures written under ``out/figures``; caption -> path relative to ``out``."""
    from nemo_lab.viz.figures import min_error_vs_k_figure, paper_vs_ours_figure

    stream, metrics = TABLES[table].stream, TABLES[table].metrics
    unit = STREAMS[stream].unit
    folder = out / FIGURES
    figures: dict[str, str] = {}
    curves, references = {}, {}
    for res in results:
        if res.group is None:
            continue
        label = _label(res)
        run = res.group.first
        for png in sorted((run.folder / FIGURES).glob("*.png")):
            if png.name.startswith(("min_error_vs_k", "training_curves")):
                continue
            target = folder / f"{res.row.task_name}_{png.name}"
            target.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(target, lambda handle, png=png: handle.write(png.read_bytes()))
            figures[f"{label}: {png.stem}"] = f"{FIGURES}/{target.name}"
        curve = (run.payload.get("min_error_vs_k") or {}).get(stream)
        if curve and CURVE_KEYS[0] in curve:
            curves[label] = curve
        elif res.row.baseline:
            ade, fde = (res.group.mean(stream, m.name(stream)) for m in metrics[:2])
            references[label] = (ade, fde)
    if curves:
        path = min_error_vs_k_figure(
            folder / f"min_error_vs_k_{stream}.png", curves, unit, references
        )
        figures[f"minADE / minFDE against K ({stream})"] = f"{FIGURES}/{path.name}"
    shown = [r for r in results if r.group is not None]
    if shown:
        path = paper_vs_ours_figure(
            folder / f"paper_vs_ours_{stream}.png",
            [_label(r) for r in shown],
            [m.title(stream) for m in metrics],
            [r.row.paper for r in shown],
            [[r.group.mean(stream, m.name(stream)) for m in metrics] for r in shown],
            [[r.group.std(stream, m.name(stream)) for m in metrics] for r in shown],
        )
        figures["the paper's numbers beside ours"] = f"{FIGURES}/{path.name}"
    return figures
