"""``nemo-lab report runs=DIR [table=2] [out=DIR]``: tabulate run folders against the paper,
writing ``results.md``, ``results.csv`` and ``results.html`` (``results_table1.*`` ... when
both tables are written) and ``figures/`` into ``out``."""

from __future__ import annotations

import logging
import math
from pathlib import Path

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import atomic_write_text
from nemo_lab.core.outputs import writable_output
from nemo_lab.core.runfolder import FIGURES
from nemo_lab.report.aggregate import rows_of
from nemo_lab.report.collect import find_runs
from nemo_lab.report.figures import report_figures
from nemo_lab.report.render import render

log = logging.getLogger(__name__)


def _refuse_inputs_as_output(out: Path, records: list) -> None:
    """The report writes ``out/results.*`` and ``out/figures/``: refuse an ``out`` that is or
    lies inside one of the run folders it reads (it would replace that run's own figures), or
    whose ``figures/`` holds one."""
    figures = out / FIGURES
    for record in records:
        run = record.folder.resolve()
        if out == run or out.is_relative_to(run) or run.is_relative_to(figures):
            raise DataError(
                str(out),
                "out",
                f"would write into the run folder {record.folder}, an input",
                "a folder apart from the run folders the report reads",
            )


def report(
    runs: list[str],
    table: int | None,
    out: str,
    command: str | None = None,
    wall_time_s: float | None = None,
    allow_debug: bool = False,
) -> list[Path]:
    """Write the report of every requested table (default: each that has runs); the files."""
    tables = [table] if table is not None else [1, 2]
    if any(t not in (1, 2) for t in tables):
        raise DataError("report", "table", f"{table}", "1 or 2")
    if wall_time_s is not None and not 0.0 <= wall_time_s < math.inf:
        raise DataError("report", "wall_time_s", f"{wall_time_s}", "the sweep's seconds, >= 0")
    folder = writable_output(out, "out", folder=True)
    records = find_runs(runs)
    _refuse_inputs_as_output(folder, records)
    written, unshown = [], []
    for number in tables:
        results, left_out = rows_of(number, records, allow_debug)
        if not any(r.groups or r.failed for r in results):
            why = f"no run of Table {number}"
            if left_out:
                more = f"; {len(left_out) - 1} more" if len(left_out) > 1 else ""
                why += f" to show, {len(left_out)} left out ({left_out[0]}{more})"
            if table is not None:
                raise DataError(", ".join(runs), "runs", why)
            if left_out:  # runs of this table that cannot be shown: said, not dropped silently
                log.warning("%s", why)
                unshown.append(why)
            continue
        figures = report_figures(number, results, folder)
        doc, table_csv = render(number, results, left_out, command, wall_time_s, figures)
        stem = "results" if len(tables) == 1 else f"results_table{number}"
        for suffix, text in (
            (".md", doc.markdown()),
            (".csv", table_csv),
            (".html", doc.html(folder)),
        ):
            written.append(atomic_write_text(folder / f"{stem}{suffix}", text))
    if not written:
        raise DataError(", ".join(runs), "runs", "; ".join(unshown) or "no run of Table I or II")
    return written


def report_command(
    runs: list[str],
    table: int | None,
    out: str,
    command: str | None,
    wall_time_s: float | None,
    allow_debug: bool,
) -> int:
    for path in report(runs, table, out, command, wall_time_s, allow_debug):
        print(f"wrote {path}")
    return 0
