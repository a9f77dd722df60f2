"""``nemo-lab report runs=DIR [table=2] [out=DIR]``: tabulate run folders against the paper."""

from __future__ import annotations


def report_command(
    runs: list[str],
    table: int | None,
    out: str,
    command: str | None,
    wall_time_s: float | None,
    allow_debug: bool,
) -> int:
    from nemo_lab.report.tables import main

    argv = [*runs, "--out", out]
    if table is not None:
        argv += ["--table", str(table)]
    if command:
        argv += ["--command", command]
    if wall_time_s is not None:
        argv += ["--wall-time-s", str(wall_time_s)]
    return main(argv)
