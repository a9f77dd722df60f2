"""Failure-resistant sweeps: in a multirun one job's exception is recorded in its run folder
(``error.json``) and the other jobs go on; when the sweep ends, a Hydra callback reports the
failed jobs and makes the command exit non-zero. A sweep folder that already holds the runs of
an earlier sweep is refused at the start (unless ``ckpt_path=last`` resumes that sweep), and an
interrupted sweep says which of its jobs finished, which stopped and which never ran."""

from __future__ import annotations

import logging
import os
import traceback
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from hydra.experimental.callback import Callback
from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.cpus import available_cpus
from nemo_lab.core.errors import DataError, describe_error
from nemo_lab.core.files import atomic_write_json, read_json
from nemo_lab.core.runfolder import (
    ERROR_FILE,
    METRICS_FILE,
    RUN_RECORD,
    foreign_entries,
    is_ddp_worker,
    refuse_taken,
)
from nemo_lab.core.tables import read_yaml
from nemo_lab.data.windows import is_whole_at_least

log = logging.getLogger(__name__)
BASIC_SWEEPER = "hydra._internal.core_plugins.basic_sweeper.BasicSweeper"
SWEEP_RECORD = "multirun.yaml"  # Hydra's record of a sweep's config, written as it starts


def owns_folder(output_dir: str | Path, fresh_at_start: bool) -> bool:
    """Whether a job may write into ``output_dir``: it was new when the job started, or it
    holds the run record of an attempt of this process."""
    folder = Path(output_dir)
    if fresh_at_start:
        return True
    if not (folder / RUN_RECORD).is_file():
        return False
    try:
        attempts = read_json(folder / RUN_RECORD).get("attempts") or [{}]
    except Exception:  # an unreadable record is no proof of ownership
        return False
    return attempts[-1].get("pid") == os.getpid()


def record_failure(
    output_dir: str | Path,
    experiment: str | None,
    seed: int,
    error: BaseException,
    fresh_at_start: bool,
) -> Path | None:
    """Write what went wrong into the job's run folder (atomically) and log it; never into a
    folder that holds somebody else's files or another run (then it is only logged)."""
    log.error("job failed: %s: %s", type(error).__name__, error)
    if not owns_folder(output_dir, fresh_at_start):
        log.error("not recorded in %s: the folder is not this job's", output_dir)
        return None
    return atomic_write_json(
        Path(output_dir) / ERROR_FILE,
        {
            "experiment": experiment,
            "seed": seed,
            "error": f"{type(error).__name__}: {error}",
            "traceback": traceback.format_exception(error),
        },
    )


@dataclass
class SweepPlan:
    """The sweep this process launched: its folder and, for the basic sweeper, every job's
    overrides in launch order (job n runs in ``folder/n``)."""

    folder: Path | None = None
    jobs: list[list[str]] = field(default_factory=list)


PLAN = SweepPlan()  # set by the callback when a multirun starts in this process


def _planned_jobs(config: DictConfig) -> list[list[str]]:
    if OmegaConf.select(config, "hydra.sweeper._target_") != BASIC_SWEEPER:
        return []
    from hydra._internal.core_plugins.basic_sweeper import BasicSweeper
    from hydra.core.override_parser.overrides_parser import OverridesParser

    parsed = OverridesParser.create().parse_overrides(list(config.hydra.overrides.task))
    batches = BasicSweeper.split_arguments(parsed, None)
    return [job for batch in batches for job in batch]


def _earlier_runs(sweep_dir: Path) -> list[Path]:
    if not sweep_dir.is_dir():
        return []
    return sorted(p for p in sweep_dir.iterdir() if (p / RUN_RECORD).is_file())


def job_status(folder: Path) -> str:
    """finished | failed | interrupted | stopped (running when the sweep stopped) | not run"""
    if (folder / METRICS_FILE).is_file():
        return "finished"
    if (folder / ERROR_FILE).is_file():
        return "failed"
    if not (folder / RUN_RECORD).is_file():
        return "not run"
    try:
        last = (read_json(folder / RUN_RECORD).get("attempts") or [{}])[-1]
    except Exception:
        return "stopped"
    return "interrupted" if "interrupted" in last else "stopped"


def interrupted_summary(signal_name: str) -> str:
    """What an interrupted sweep leaves: each job's status, the jobs that never ran by their
    overrides, and how to go on."""
    if PLAN.folder is None:
        return f"interrupted by {signal_name}"
    if not PLAN.jobs:
        runs = _earlier_runs(PLAN.folder)
        done = sum(job_status(p) == "finished" for p in runs)
        return (
            f"sweep in {PLAN.folder} interrupted by {signal_name}: {done} of the {len(runs)} "
            "jobs started had finished; the sweeper's remaining trials did not run"
        )
    statuses = [job_status(PLAN.folder / str(n)) for n in range(len(PLAN.jobs))]
    counts = {s: statuses.count(s) for s in dict.fromkeys(statuses)}
    lines = [
        f"sweep in {PLAN.folder} interrupted by {signal_name}: "
        + ", ".join(f"{n} {status}" for status, n in counts.items())
        + f" of {len(PLAN.jobs)} jobs"
    ]
    for n, (status, job) in enumerate(zip(statuses, PLAN.jobs, strict=True)):
        if status != "finished":
            lines.append(f"  job {n} ({status}): {' '.join(job)}")
    lines.append(
        "go on with the same command plus ckpt_path=last (finished jobs are kept, stopped ones "
        "resume, the rest start)"
    )
    return "\n".join(lines)


def _makeable(folder: Path, key: str) -> None:
    """Make ``folder`` (Hydra writes its log there first) or exit with one line saying why."""
    try:
        folder.mkdir(parents=True, exist_ok=True)
        if not os.access(folder, os.W_OK | os.X_OK):
            raise PermissionError(13, "Permission denied", str(folder))
    except OSError as err:
        raise SystemExit(f"error: {folder}: {key}: cannot be written ({err.strerror})") from None


def _is_sweep_record(path: Path) -> bool:
    """Whether ``path`` is Hydra's record of a sweep (a file of ours to replace), not a
    user's file of that name."""
    if path.is_symlink() or not path.is_file():
        return False
    try:
        record = read_yaml(path, "sweep record")
    except DataError:
        return False
    hydra = record.get("hydra") if isinstance(record, dict) else None
    return isinstance(hydra, dict) and hydra.get("mode") == "MULTIRUN"


def _foreign_in_sweep(sweep_dir: Path) -> list[str]:
    """What a sweep folder without runs holds that no sweep of ours wrote. A sweep that ran
    no job (a job's override Hydra could not apply, a signal before the first) leaves only its
    record, which had made the folder refused as holding a file we did not write."""
    return [
        name
        for name in foreign_entries(sweep_dir)
        if not (name == SWEEP_RECORD and _is_sweep_record(sweep_dir / name))
    ]


def _refuse_chdir(config: DictConfig) -> None:
    """Every path a user gives (``data.root``, ``ckpt``, ``paths.*``) is read from where the
    command starts; a job that changed into its run folder would look for them there."""
    if OmegaConf.select(config, "hydra.job.chdir") is True:
        raise SystemExit(
            "error: config: hydra.job.chdir: true (expected false: relative paths such as "
            "data.root and ckpt are read from where nemo-lab starts, and every run writes into "
            "hydra.run.dir without changing into it)"
        )


def _check_sweep_settings(config: DictConfig) -> None:
    """The launcher's and the Optuna sweeper's settings, before any job: Optuna's
    ``n_trials=0`` had ended in its traceback ("no trials are completed yet"), its
    ``n_jobs=0`` launched 0 jobs forever, joblib's ``n_jobs=0`` was joblib's traceback, and
    more joblib jobs at once than CPUs (each a process with its data) only share the cores."""
    launcher = OmegaConf.select(config, "hydra.launcher") or {}
    target = str(launcher.get("_target_", ""))
    n_jobs = launcher.get("n_jobs")  # joblib's: negative counts back from every CPU
    cpus = available_cpus()
    whole = is_whole_at_least(n_jobs, -(2**31))
    at_once = (n_jobs if n_jobs > 0 else cpus + 1 + n_jobs) if whole else 0
    if "joblib" in target and not 1 <= at_once <= cpus:  # more only wait for the cores
        raise SystemExit(
            f"error: config: hydra.launcher.n_jobs: {n_jobs!r} with {cpus} CPUs available "
            f"(expected 1 to {cpus} jobs at once, or -1 for as many as there are CPUs)"
        )
    if "submitit" in target:
        value = launcher.get("timeout_min")
        if not is_whole_at_least(value, 1):
            message = f"hydra.launcher.timeout_min: {value!r} (expected >= 1 minute)"
            raise SystemExit(f"error: config: {message}")
    sweeper = OmegaConf.select(config, "hydra.sweeper") or {}
    if "optuna" not in str(sweeper.get("_target_", "")):
        return
    for key in ("n_trials", "n_jobs"):
        value = sweeper.get(key)
        if not is_whole_at_least(value, 1):
            raise SystemExit(f"error: config: hydra.sweeper.{key}: {value!r} (expected >= 1)")
    if sweeper.get("direction") != "minimize":  # maximize would look for the worst row
        raise SystemExit(
            f"error: config: hydra.sweeper.direction: {sweeper.get('direction')!r} (expected "
            "minimize: the search minimises the best validation score)"
        )


class FolderChecks(Callback):
    """The folders a Hydra app writes into, checked before any job: a run folder that cannot
    be made, or that the job would refuse (``evaluation``: the eval app's rule), is one line
    (not Hydra's traceback) and is left as it was, without Hydra's log; a sweep folder holding
    an earlier sweep's runs is refused and the plan noted; at a sweep's end the jobs that left
    an ``error.json`` are listed and the command fails."""

    def __init__(self, evaluation: bool = False) -> None:
        self.evaluation = evaluation

    def on_run_start(self, config: DictConfig, **kwargs: Any) -> None:
        if is_ddp_worker():  # the rank-0 process checked the folder it made
            return
        _refuse_chdir(config)
        folder = Path(config.hydra.run.dir)
        try:
            refuse_taken(folder, self.evaluation)
        except DataError as err:
            raise SystemExit(f"error: {describe_error(err)}") from None
        _makeable(folder, "hydra.run.dir")

    def on_multirun_start(self, config: DictConfig, **kwargs: Any) -> None:
        _refuse_chdir(config)
        _check_sweep_settings(config)
        sweep_dir = Path(config.hydra.sweep.dir)
        earlier = _earlier_runs(sweep_dir)
        if earlier and OmegaConf.select(config, "ckpt_path") != "last":
            raise SystemExit(
                f"error: {sweep_dir}: hydra.sweep.dir: already holds the runs of an earlier "
                f"sweep ({len(earlier)} run folders) (expected a new folder, or ckpt_path=last "
                "to go on with that sweep)"
            )
        _makeable(sweep_dir.parent, "hydra.sweep.dir")
        foreign = [] if earlier else _foreign_in_sweep(sweep_dir)
        if foreign:
            raise SystemExit(
                f"error: {sweep_dir}: hydra.sweep.dir: holds files nemo_lab did not write "
                f"({', '.join(foreign[:3])}) (expected a new or empty folder)"
            )
        PLAN.folder, PLAN.jobs = sweep_dir, _planned_jobs(config)

    def on_multirun_end(self, config: DictConfig, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        failed = sorted(sweep_dir.rglob(ERROR_FILE))
        if failed:
            lines = [f"  {path.parent}" for path in failed]
            # Hydra turns exceptions raised by callbacks into warnings; SystemExit gets through.
            raise SystemExit(
                f"{len(failed)} job(s) of the sweep in {sweep_dir} failed (the "
                "others finished; see error.json in each):\n" + "\n".join(lines)
            )
