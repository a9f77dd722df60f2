"""``python -m nemo_lab.report.tables RUN_OR_MULTIRUN_DIR... [--table 1|2] [--out DIR]``.

Reads only ``metrics.json`` and ``.hydra/config.yaml`` of each run folder (and, for a failed
job, the ``error.json`` the sweep left there) and writes
``results.md`` and ``results.csv``: the paper's rows in the paper's order with its reported
values (Malla et al., Tables I and II), ours as mean +- std over seeds, the number of seeds, the
ratio to Const-Vel, rows whose runs failed or are missing marked as such, and whether each of
the paper's claims holds on our runs.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import math
import statistics
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

from omegaconf import OmegaConf

from nemo_lab.core.files import atomic_write, atomic_write_text
from nemo_lab.core.runfolder import ERROR_FILE, git_revision
from nemo_lab.report.paper import CLAIMS, TABLES, Row


@dataclass(frozen=True)
class Run:
    """One successful run folder of a row."""

    seed: int
    folder: Path
    payload: dict


@dataclass
class RowResult:
    """A table row: its successful runs and the runs that failed; everything else derives."""

    row: Row
    stream: str
    runs: list[Run] = field(default_factory=list)
    failed: list[str] = field(default_factory=list)

    @property
    def seeds(self) -> list[int]:
        return [run.seed for run in self.runs]

    def _values(self, key: str) -> list[float]:
        parts = (run.payload[self.stream] for run in self.runs)
        return [float(part[key]) for part in parts if part.get(key) is not None]

    def mean(self, key: str) -> float | None:
        vals = self._values(key)
        return statistics.fmean(vals) if vals else None

    def std(self, key: str) -> float | None:
        vals = self._values(key)
        return statistics.stdev(vals) if len(vals) > 1 else (0.0 if vals else None)

    @property
    def flow(self) -> set[bool]:
        parts = (run.payload[self.stream] for run in self.runs)
        return {bool(part["flow"]) for part in parts if "flow" in part}

    @property
    def data(self) -> set[str]:
        return {str(run.payload.get("data", {}).get("source", "?")) for run in self.runs}

    @property
    def git_revs(self) -> set[str]:
        return {str(run.payload.get("git_rev")) for run in self.runs}

    @property
    def datasets(self) -> set[str]:
        described = set()
        for run in self.runs:
            data = run.payload.get("data", {})
            described.add(
                json.dumps(
                    {
                        "source": data.get("source"),
                        "videos": data.get("videos"),
                        "tracks": data.get("tracks"),
                        "generator_seed": data.get("generator", {}).get("seed"),
                    },
                    sort_keys=True,
                )
            )
        return described

    @property
    def runtime_s(self) -> float:
        return sum(float(run.payload.get("runtime_s", 0.0)) for run in self.runs)

    @property
    def first_run(self) -> Run | None:
        """The run with the lowest seed: the one whose figures the report shows."""
        return min(self.runs, key=lambda run: run.seed) if self.runs else None


def find_run_folders(paths: Iterable[str | Path]) -> list[Path]:
    """Every folder at or below ``paths`` that holds ``.hydra/config.yaml``."""
    found = []
    for path in paths:
        path = Path(path)
        if not path.exists():
            raise FileNotFoundError(f"{path}: no such run or multirun folder")
        found += sorted(p.parent.parent for p in path.rglob(".hydra/config.yaml"))
        found += sorted(p.parent for p in path.rglob(ERROR_FILE))
    return sorted(set(found))


def collect(table: int, folders: Iterable[Path]) -> list[RowResult]:
    stream, metrics, rows = TABLES[table]
    by_task = {row.task_name: RowResult(row, stream) for row in rows}
    by_experiment = {row.experiment: by_task[row.task_name] for row in rows}
    for folder in folders:
        config_path = folder / ".hydra" / "config.yaml"
        if config_path.is_file():
            config = OmegaConf.load(config_path)
            result = by_task.get(config.get("task_name"))
        else:  # a job that failed before its run started: only its error.json says which
            config = json.loads((folder / ERROR_FILE).read_text())
            result = by_experiment.get(config.get("experiment"))
        if result is None:
            continue
        metrics_path = folder / "metrics.json"
        if not metrics_path.is_file():
            error_path = folder / ERROR_FILE
            why = (
                json.loads(error_path.read_text())["error"]
                if error_path.is_file()
                else "no metrics.json (killed, or still running)"
            )
            result.failed.append(f"{folder} (seed {config.get('seed')}): {why}")
            continue
        payload = json.loads(metrics_path.read_text())
        part = payload.get(stream)
        if part is None or any(part.get(k) is None for k, _, _ in metrics):
            result.failed.append(f"{folder}: metrics.json lacks {stream} metrics")
            continue
        result.runs.append(Run(int(payload["seed"]), folder, payload))
    return [by_task[row.task_name] for row in rows]


def _fmt(value: float | None, digits: int) -> str:
    return "-" if value is None or math.isnan(value) else f"{value:.{digits}f}"


def _claim_holds(
    results: dict[str, RowResult],
    better: str,
    worse: str,
    metrics: tuple,
    only: tuple[str, ...] | None,
) -> tuple[str, str]:
    a, b = results[better], results[worse]
    keys = [(k, hib) for k, _, hib in metrics if only is None or k in only]
    if not a.seeds or not b.seeds:
        return "unknown", "a row has no successful run"
    details, verdicts = [], []
    for key, higher_is_better in keys:
        x, y = a.mean(key), b.mean(key)
        ok = x > y if higher_is_better else x < y
        verdicts.append(ok)
        details.append(f"{key} {x:.4g} vs {y:.4g}")
    verdict = "holds" if all(verdicts) else ("partly" if any(verdicts) else "does not hold")
    return verdict, "; ".join(details)


def render(
    table: int,
    results: list[RowResult],
    command: str | None = None,
    wall_time_s: float | None = None,
    figures: dict[str, str] | None = None,
) -> tuple[str, str]:
    """``results.md`` and ``results.csv`` text for one table."""
    _, metrics, _ = TABLES[table]
    baseline = results[0]
    by_exp = {r.row.experiment: r for r in results}
    header = ["row", "experiment", "seeds", "status"]
    for _, name, _ in metrics:
        header += [
            f"paper {name}",
            f"ours {name} mean",
            f"ours {name} std",
            f"paper {name} / Const-Vel",
            f"ours {name} / Const-Vel",
        ]
    extra = ("nll", "coverage_1sigma", "coverage_2sigma")
    header += [f"ours {k}" for k in extra]
    out_csv = io.StringIO()
    writer = csv.writer(out_csv)
    writer.writerow(header)
    md = [
        f"# Table {'I' if table == 1 else 'II'}: "
        f"{'future ego-motion prediction' if table == 1 else 'future object localisation'}",
        "",
        "Paper = Malla et al., NEMO, Table "
        + ("I" if table == 1 else "II")
        + " (HEV-I). Ours = mean +- std over seeds on the data named below; ratio = row / "
        "Const-Vel of the same source. Best-of-K (K=10) errors; lower is better except FIOU.",
        "",
    ]
    cols = ["Row", "Seeds"]
    for _, name, _ in metrics:
        cols += [f"{name} paper", f"{name} ours", f"{name} / Const-Vel: paper, ours"]
    cols += ["NLL", "cov 1σ", "cov 2σ"]
    md += ["| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    for res in results:
        status = "ok" if res.seeds else ("FAILED" if res.failed else "MISSING")
        if res.seeds and res.failed:
            status = f"ok, {len(res.failed)} run(s) FAILED"
        cells = [res.row.label + ("" if res.seeds else f" **{status}**"), str(len(res.seeds))]
        line = [res.row.label, res.row.experiment, len(res.seeds), status]
        for i, (key, _, _) in enumerate(metrics):
            digits = 2 if key.endswith("_px") else 4
            paper = None if res.row.paper is None else res.row.paper[i]
            paper_ratio = None if paper is None else paper / baseline.row.paper[i]
            mean, std = res.mean(key), res.std(key)
            base = baseline.mean(key)
            ratio = None if mean is None or not base else mean / base
            cells += [
                _fmt(paper, digits),
                f"{_fmt(mean, digits)} ± {_fmt(std, digits)}",
                f"{_fmt(paper_ratio, 2)}, {_fmt(ratio, 2)}",
            ]
            line += [
                paper,
                mean,
                std,
                None if paper_ratio is None else round(paper_ratio, 4),
                None if ratio is None else round(ratio, 4),
            ]
        for key in extra:
            cells.append(_fmt(res.mean(key), 3))
            line.append(res.mean(key))
        md.append("| " + " | ".join(cells) + " |")
        writer.writerow(["" if v is None else v for v in line])
    md += ["", "## The paper's claims on our runs", ""]
    rows_claims = list(CLAIMS[table])
    for better, worse, text, *only in rows_claims:
        keys = None if not only else ((only[0],) if isinstance(only[0], str) else only[0])
        verdict, detail = _claim_holds(by_exp, better, worse, metrics, keys)
        md.append(f"- {text}: **{verdict}** ({detail})")
    best = by_exp[results[-1].row.experiment]
    if best.seeds:
        trained = [r for r in results if r.seeds]
        wins = []
        for key, _, hib in metrics:
            values = {r.row.experiment: r.mean(key) for r in trained}
            winner = (max if hib else min)(values, key=values.get)
            wins.append((key, winner == best.row.experiment, winner))
        verdict = "holds" if all(w for _, w, _ in wins) else "does not hold"
        detail = "; ".join(f"{k}: best is {w}" for k, _, w in wins)
        md.append(f"- RNN-AE is best on every metric: **{verdict}** ({detail})")
    failed = [f for r in results for f in r.failed]
    if failed:
        md += ["", "## Failed runs", ""] + [f"- {f}" for f in failed]
    missing = [r.row.label for r in results if not r.seeds and not r.failed]
    if missing:
        md += ["", "## Missing rows", "", "- " + ", ".join(missing)]
    flows = {f for r in results for f in r.flow}
    md += ["", "## How these numbers were produced", ""]
    if command:
        md.append(f"- command: `{command}`")
    revisions = ", ".join(sorted({g for r in results for g in r.git_revs}))
    md.append(
        f"- git revision(s) that produced the runs: {revisions}; this report written by "
        f"{git_revision()}"
    )
    for dataset in sorted({d for r in results for d in r.datasets}):
        md.append(
            f"- data: {dataset}"
            + (" (box stream without flow: no flow)" if flows == {False} else "")
        )
    total = sum(r.runtime_s for r in results)
    md.append(
        f"- summed run time of the jobs: {total / 60:.1f} min"
        + (f"; wall clock of the sweep: {wall_time_s / 60:.1f} min" if wall_time_s else "")
    )
    if figures:
        md += ["", "## Figures", ""]
        md += [f"![{name}]({path})" for name, path in figures.items()]
    return "\n".join(md) + "\n", out_csv.getvalue()


def copy_figures(results: list[RowResult], out: Path) -> dict[str, str]:
    """Copy each row's figures from its lowest-seed run folder into ``out/figures``; also draw
    minADE / minFDE against K for every stochastic row (from the metrics.json curves)."""
    from nemo_lab.viz.figures import min_error_vs_k_figure

    copied: dict[str, str] = {}
    curves: dict[str, dict[str, dict]] = {"ego": {}, "box": {}}
    for res in results:
        run = res.first_run
        if run is None:
            continue
        for png in sorted((run.folder / "figures").glob("*.png")):
            if png.name.startswith("min_error_vs_k"):
                continue
            target = out / "figures" / f"{res.row.task_name}_{png.name}"
            target.parent.mkdir(parents=True, exist_ok=True)
            atomic_write(target, lambda handle, png=png: handle.write(png.read_bytes()))
            copied[f"{res.row.label}: {png.stem}"] = f"figures/{target.name}"
        for stream, curve in run.payload.get("min_error_vs_k", {}).items():
            curves[stream][res.row.label] = curve
    for stream, unit in (("ego", "m"), ("box", "px")):
        if curves[stream]:
            path = min_error_vs_k_figure(
                out / "figures" / f"min_error_vs_k_{stream}.png", curves[stream], unit
            )
            copied[f"min error vs K ({stream})"] = f"figures/{path.name}"
    return copied


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Tabulate run folders against the paper.")
    parser.add_argument("paths", nargs="+", help="run or multirun folders")
    parser.add_argument(
        "--table",
        type=int,
        choices=(1, 2),
        action="append",
        help="which table (default: both that have runs)",
    )
    parser.add_argument("--out", default=".", help="folder for results.md / results.csv")
    parser.add_argument("--command", help="the command that produced the runs (recorded)")
    parser.add_argument("--wall-time-s", type=float, help="the sweep's wall clock (recorded)")
    args = parser.parse_args(argv)
    folders = find_run_folders(args.paths)
    tables = args.table or [1, 2]
    out = Path(args.out)
    for table in tables:
        results = collect(table, folders)
        if not any(r.seeds or r.failed for r in results) and not args.table:
            continue
        figures = copy_figures(results, out)
        md, table_csv = render(table, results, args.command, args.wall_time_s, figures)
        suffix = "" if len(tables) == 1 else f"_table{table}"
        atomic_write_text(out / f"results{suffix}.md", md)
        atomic_write_text(out / f"results{suffix}.csv", table_csv)
        print(md)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
