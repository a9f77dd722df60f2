"""``nemo-lab replay runs=DIR every=[2,4] patience=[8] stage=box``: what other validation
intervals and early-stopping patiences would have chosen, without training again.

Training does not depend on validation: ``StepSeed`` reseeds every random stream before each
training batch and a validation pass changes no weight, so the validation curve a run logged is the
curve that any schedule validating a subset of its epochs would have seen. Replaying a schedule
(validate every ``every``-th epoch, stop after ``patience`` epochs without a new best, as
``run.build.trainer`` turns it into validations) on the curve gives that schedule's
stopping epoch, its checkpoint and the checkpoint's validation score exactly, provided it
validates only epochs the run validated and stops no later than the run did; otherwise the run
cannot say (``?``). The current schedule replayed gives the run's own choice back. An interval
is replayed as the trainer runs it (at most the stage's epochs), and one the trainer refuses
(it does not divide the stage's epochs: ``run.checks``) is reported as refused, not replayed.
"""

from __future__ import annotations

import logging
import math
import statistics
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf
from omegaconf.errors import OmegaConfBaseException

from nemo_lab.core.errors import DataError
from nemo_lab.core.runfolder import CONFIG_FILE, MAX_LOG_BYTES, stage_logs
from nemo_lab.core.tables import csv_rows
from nemo_lab.lit.ego_task import EGO_MONITORS
from nemo_lab.lit.task import stream_monitor
from nemo_lab.report.collect import check_fields, check_logged_score, find_runs, run_identity
from nemo_lab.run.build import (
    clipped_interval,
    interval_divides,
    patience_validations,
    stage_epochs,
    stage_stream,
)

log = logging.getLogger(__name__)
# What a run's config holds where replay reads it (beyond the report's own keys): the epochs
# each stage trains.
_STAGE_CONFIG = {
    "trainer.max_epochs": ((int,), True),
    **{stream: ((dict,), False) for stream in ("ego", "box")},
    **{f"{stream}.epochs": ((int,), False) for stream in ("ego", "box")},
}


@dataclass(frozen=True)
class Curve:
    """One stage of one run: its monitored validation score per (0-based) epoch."""

    folder: Path
    experiment: str
    fold: int | str | None  # a fold's index, or ``dev`` (the development split)
    stage: str
    values: dict[int, float]
    last_epoch: int  # the last epoch the stage trained
    max_epochs: int


@dataclass(frozen=True)
class Choice:
    """What a schedule picks: the best score, its epoch, epochs trained, validations run."""

    score: float
    best_epoch: int
    epochs: int
    validations: int


def replay(curve: Curve, every: int, patience_epochs: int) -> Choice | None:
    """The schedule's choice on ``curve``, or None where the run cannot tell (see module);
    ``every`` must be an interval the trainer accepts for the stage (``interval_divides``)."""
    every = clipped_interval(every, curve.max_epochs)
    patience = patience_validations(patience_epochs, every)
    best, best_epoch, waited, validations = math.inf, -1, 0, 0
    for epoch in range(every - 1, curve.max_epochs, every):
        if epoch > curve.last_epoch or epoch not in curve.values:
            return None
        validations += 1
        if not math.isfinite(curve.values[epoch]):  # EarlyStopping's check_finite stops here
            return Choice(best, best_epoch, epoch + 1, validations) if best_epoch >= 0 else None
        if curve.values[epoch] < best:  # ModelCheckpoint / EarlyStopping: strictly better
            best, best_epoch, waited = curve.values[epoch], epoch, 0
        else:
            waited += 1
            if waited >= patience:
                return Choice(best, best_epoch, epoch + 1, validations)
    if best_epoch < 0:
        return None
    return Choice(best, best_epoch, curve.max_epochs, validations)


def _rows(path: Path, columns: tuple[str, ...]) -> list[tuple[str, dict[str, str]]]:
    """Each row of a CSV log with where it is (``file:line``; line 1 is the header), only the
    ``columns`` a replay reads (through the bounded reader: a FIFO, ``/dev/zero`` or a huge
    file is refused, never read without end)."""
    header, rows = csv_rows(path, "csv log", limit=MAX_LOG_BYTES)
    keep = [(i, name) for i, name in enumerate(header) if name in columns]
    return [(f"{path}:{n}", {name: row[i] for i, name in keep}) for n, row in rows]


def _number(where: str, row: dict[str, str], key: str, cast: type) -> Any:
    """``row[key]`` as a number: one that is not is an error naming file, line and column."""
    try:
        return cast(row[key])
    except ValueError:
        raise DataError(where, key, repr(row[key]), f"{cast.__name__} values") from None


def read_curves(runs: list[str], stage: str) -> list[Curve]:
    """Every run's curve of ``stage`` (``ego``; ``box`` means the box or joint stage), all
    attempts of a resumed run merged; a stage loaded from another run (``reused_stages``) is
    that run's, not this one's, and is skipped; so is a copy of a run already read (same
    config, seed and fold: the report's rule), which would count one run twice."""
    if stage not in ("ego", "box"):
        raise DataError("replay", "stage", repr(stage), "ego or box")
    curves = []
    seen: dict[tuple, Path] = {}
    for record in find_runs(runs):
        if record.payload is None or (record.payload.get("reused_stages") or {}).get(stage):
            continue
        identity = run_identity(record)
        if identity in seen:
            log.warning("%s: the same run as %s, counted once", record.folder, seen[identity])
            continue
        seen[identity] = record.folder
        cfg = OmegaConf.create(record.config)
        config_path = record.folder / CONFIG_FILE
        check_fields(config_path, record.config, _STAGE_CONFIG)
        for name in ("ego",) if stage == "ego" else ("box", "joint"):
            logs = stage_logs(record.folder, name)
            monitors = EGO_MONITORS if name == "ego" else (stream_monitor("box"),)
            rows = [row for log in logs for row in _rows(log, ("epoch", *monitors))]
            if not rows:
                continue
            key = next((m for m in monitors if m in rows[0][1]), None)
            if key is None:
                wanted = " or ".join(monitors)
                raise DataError(str(logs[0]), "columns", "no validation score", wanted)
            epochs = [(_number(w, r, "epoch", int), w, r) for w, r in rows if r.get("epoch")]
            values = {}
            for epoch, where, row in epochs:
                if row.get(key):
                    values[epoch] = _number(where, row, key, float)
                    check_logged_score(where, key, stage_stream(name), values[epoch])
            try:
                folds = (cfg.data or {}).get("folds")
                fold = None if not folds else folds.index
                max_epochs = stage_epochs(cfg, stage_stream(name))
            except OmegaConfBaseException as err:
                problem = str(err).splitlines()[0]
                raise DataError(str(config_path), "config", problem, "a run's config") from None
            if max_epochs < 1:
                raise DataError(
                    str(config_path), f"{stage_stream(name)}.epochs", f"{max_epochs}", ">= 1"
                )
            curves.append(
                Curve(
                    folder=record.folder,
                    experiment=str(record.experiment),
                    fold=fold,
                    stage=name,
                    values=values,
                    last_epoch=max(e for e, _, _ in epochs),
                    max_epochs=max_epochs,
                )
            )
    return curves


def replay_table(curves: list[Curve], schedules: list[tuple[int, int]]) -> list[str]:
    """Per experiment and schedule: the mean chosen score (only where every run can tell),
    epochs and validations summed, and each run's ``score@epochs`` (``?``: cannot tell); a
    schedule whose interval the trainer refuses for the runs' stage is one ``refused`` line."""
    lines = []
    experiments = sorted({c.experiment for c in curves})
    for experiment in experiments:
        mine = sorted((c for c in curves if c.experiment == experiment), key=_order)
        for every, patience in schedules:
            refused = [c.max_epochs for c in mine if not interval_divides(every, c.max_epochs)]
            if refused:
                lines.append(
                    f"{experiment:<12} every {every} patience {patience:>2}: refused "
                    f"(does not divide the stage's {refused[0]} epochs)"
                )
                continue
            choices = [replay(c, every, patience) for c in mine]
            known = [c for c in choices if c is not None]
            mean = (
                f"{statistics.fmean(c.score for c in known):.4f}"
                if len(known) == len(choices)
                else "   ?  "
            )
            cells = " ".join("?" if c is None else f"{c.score:.4g}@{c.epochs}" for c in choices)
            lines.append(
                f"{experiment:<12} every {every} patience {patience:>2}: mean {mean} "
                f"epochs {sum(c.epochs for c in known):>4} "
                f"validations {sum(c.validations for c in known):>4} | {cells}"
            )
    return lines


def _order(curve: Curve) -> tuple[int, int, str]:
    """Runs without folds, then the numbered folds in order, then the named split (``dev``)."""
    if curve.fold is None:
        return (0, 0, str(curve.folder))
    if isinstance(curve.fold, int):
        return (1, curve.fold, str(curve.folder))
    return (2, 0, f"{curve.fold}/{curve.folder}")


def replay_command(runs: list[str], every: list[int], patience: list[int], stage: str) -> int:
    for key, values in (("every", every), ("patience", patience)):
        if not values or min(values) < 1:
            raise DataError("replay settings", key, f"{values}", "a list of positive epochs")
    curves = read_curves(runs, stage)
    if not curves:
        raise DataError(", ".join(runs), "runs", f"no run trained a {stage} stage")
    every, patience = list(dict.fromkeys(every)), list(dict.fromkeys(patience))  # each once
    for line in replay_table(curves, [(e, p) for e in every for p in patience]):
        print(line)
    return 0
