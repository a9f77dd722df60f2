"""The run folder, the unit of record: its file names (one place), who owns it, and what ran.

::

    RUN/.hydra/config.yaml, hydra.yaml, overrides.yaml   the exact config (written by nemo_lab)
    RUN/run.json              config hash, experiment, seed, every attempt (start, resume, the
                              package source it ran: a resume under changed code is logged)
    RUN/checkpoints/<stage>/  best-epochNNN.ckpt, last.ckpt (each holds the config hash)
    RUN/csv/<stage>/attempt_<n>/metrics.csv, RUN/tensorboard/<stage>/attempt_<n>/
    RUN/metrics.json          the report's only input; RUN/error.json when a sweep job failed
    RUN/figures/

A run takes the folder's lock for as long as it runs (a second run into it fails at once). A
folder that holds a run is written again only to resume that same run: the resolved config's
hash must match the recorded one, checked before anything is written.
"""

from __future__ import annotations

import fcntl
import hashlib
import json
import logging
import os
import shutil
import time
from collections.abc import Iterable
from pathlib import Path
from typing import IO, Any

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import atomic_write_json, open_lock_file, read_json
from nemo_lab.core.provenance import PACKAGE_DIR, source_digest

log = logging.getLogger(__name__)
CONFIG_DIR = PACKAGE_DIR / "conf"
HYDRA_DIR = ".hydra"
CONFIG_FILE = f"{HYDRA_DIR}/config.yaml"
RUN_RECORD = "run.json"
METRICS_FILE = "metrics.json"
ERROR_FILE = "error.json"
CHECKPOINTS = "checkpoints"
FIGURES = "figures"
LOCK_FILE = ".lock"
LAST_CHECKPOINT = "last.ckpt"
MAX_LOG_BYTES = 64 << 20  # a stage's CSV log as readers take it (a 100-epoch run's: under 1 MB)
# Config keys that do not change what a run computes: a resume may differ in these.
VOLATILE_KEYS = (
    "ckpt_path",
    "paths",
    "logger",
    "trainer.enable_progress_bar",
    "figures",
    "tags",
    "reuse_stages",
)


def stage_logs(run_folder: Path, stage: str) -> list[Path]:
    """A stage's CSV logs, one per attempt, in the order the attempts ran (by number: as text
    ``attempt_10`` had sorted before ``attempt_2``, and passed for the latest)."""
    logs = (run_folder / "csv" / stage).glob("attempt_*/metrics.csv")
    numbered = [(log.parent.name.removeprefix("attempt_"), log) for log in logs]
    return [log for n, log in sorted((int(n), log) for n, log in numbered if n.isdigit())]


def _codes(attempts: list[Any]) -> list[str]:
    codes = (a.get("code") for a in attempts if isinstance(a, dict))
    return list(dict.fromkeys(c for c in codes if isinstance(c, str)))


def drop_keys(config: dict[str, Any], keys: Iterable[str]) -> dict[str, Any]:
    """A JSON copy of a resolved config (plain dict) without the dotted ``keys``."""
    trimmed = json.loads(json.dumps(config, default=str))
    for key in keys:
        *parents, leaf = key.split(".")
        holder: Any = trimmed
        for part in parents:
            holder = holder.get(part) if isinstance(holder, dict) else None
        if isinstance(holder, dict):
            holder.pop(leaf, None)
    return trimmed


def config_hash(config: dict[str, Any]) -> str:
    """sha256 of a resolved config (plain dict) without the ``VOLATILE_KEYS``."""
    trimmed = drop_keys(config, VOLATILE_KEYS)
    return hashlib.sha256(json.dumps(trimmed, sort_keys=True).encode()).hexdigest()[:16]


# When this process started: a Hydra job log written since is this run's, not the user's.
PROCESS_STARTED = time.time()


def foreign_entries(folder: Path) -> list[str]:
    """What ``folder`` holds that no run of this process wrote: anything but the lock, this
    process's Hydra log (``*.log`` written since it started) and, once claimed, the run's own
    files (a folder with our ``run.json`` is a run's and holds nothing foreign)."""
    if not folder.is_dir() or (folder / RUN_RECORD).is_file():
        return []
    out = []
    for entry in sorted(folder.iterdir()):
        if entry.name == LOCK_FILE and not entry.is_symlink():
            continue
        fresh = entry.stat(follow_symlinks=False).st_mtime >= PROCESS_STARTED - 1.0
        if entry.suffix == ".log" and entry.is_file() and not entry.is_symlink() and fresh:
            continue
        out.append(entry.name)
    return out


def is_ddp_worker() -> bool:
    """Whether this process is a non-zero rank that Lightning's DDP launcher started: the rank-0
    process owns the run folder (its checks, lock, record and results)."""
    return int(os.environ.get("RANK", os.environ.get("LOCAL_RANK", "0"))) != 0


def refuse_taken(folder: Path, evaluation: bool) -> None:
    """Refuse a run folder that holds files no run of nemo_lab wrote (the user's own) or, for
    an ``evaluation`` (whose folder is always new), one that holds a run. The job checks this
    before it writes; the apps check it before Hydra opens its log there, so a refused folder
    is left exactly as it was."""
    foreign = foreign_entries(folder)
    if evaluation:
        held = foreign or ([RUN_RECORD] if (folder / RUN_RECORD).exists() else [])
        if held:
            raise DataError(
                str(folder),
                "hydra.run.dir",
                f"holds files this evaluation did not write ({', '.join(held[:3])})",
                "a new or empty folder for the evaluation's results",
            )
    elif foreign:
        raise DataError(
            str(folder),
            "run folder",
            f"holds files nemo_lab did not write ({', '.join(foreign[:3])})",
            "a new or empty folder, or the folder of an earlier run (its run.json)",
        )


def _checked_record(path: Path, record: Any) -> dict[str, Any]:
    """A ``run.json`` as a resume reads it: attempts a list of objects, and each finished
    stage its best score and a kept checkpoint of that stage in this folder, or none (a path
    elsewhere would load another run's weights as this one's)."""
    if not isinstance(record, dict):
        raise DataError(str(path), "file", f"holds a {type(record).__name__}", "a JSON object")
    attempts, stages = record.get("attempts", []), record.get("stages") or {}
    if not isinstance(attempts, list) or not all(isinstance(a, dict) for a in attempts):
        raise DataError(str(path), "attempts", f"{attempts!r}"[:80], "a list of objects")
    if not isinstance(stages, dict):
        raise DataError(str(path), "stages", f"{stages!r}"[:80], "an object of stages")
    for stage, done in stages.items():
        kept = done.get("checkpoint") if isinstance(done, dict) else ""
        own = kept is None or (
            isinstance(kept, str) and Path(kept).parent == Path(CHECKPOINTS, str(stage))
        )
        if not (isinstance(done, dict) and isinstance(done.get("best"), dict) and own):
            wanted = f"its best score and a checkpoint in {CHECKPOINTS}/{stage}/, or none"
            raise DataError(str(path), f"stages.{stage}", f"{done!r}"[:80], wanted)
    return record


class RunFolder:
    """One run folder: ``claim`` it (lock + run record), then the paths of what a run writes."""

    def __init__(self, path: str | Path):
        self.path = Path(path)
        self._lock: IO[str] | None = None

    def checkpoint_dir(self, stage: str) -> Path:
        return self.path / CHECKPOINTS / stage

    def last_checkpoint(self, stage: str) -> Path:
        return self.checkpoint_dir(stage) / LAST_CHECKPOINT

    @property
    def record_path(self) -> Path:
        return self.path / RUN_RECORD

    def record(self) -> dict[str, Any] | None:
        path = self.record_path
        return _checked_record(path, read_json(path)) if path.exists() else None

    def lock(self) -> None:
        """Own the folder until ``release`` (or the process ends); refuse if another run does.
        The lock file is opened without following a symlink (a link planted there cannot make
        us truncate or write its target)."""
        self.path.mkdir(parents=True, exist_ok=True)
        handle = open_lock_file(self.path / LOCK_FILE, "run folder lock")
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            owner = handle.read(64).strip() or "another process"
            handle.close()
            raise DataError(
                str(self.path), "run folder", f"in use by {owner}", "a folder no run owns now"
            ) from None
        handle.seek(0)
        handle.truncate()
        handle.write(f"pid {os.getpid()}")
        handle.flush()
        self._lock = handle

    def release(self) -> None:
        """Give the folder up; a finished run leaves no lock file behind."""
        if self._lock is not None:
            (self.path / LOCK_FILE).unlink(missing_ok=True)
            fcntl.flock(self._lock, fcntl.LOCK_UN)
            self._lock.close()
            self._lock = None

    def saved_anything(self) -> bool:
        """Whether a checkpoint was written into the folder."""
        return any((self.path / CHECKPOINTS).rglob("*.ckpt"))

    def discard(self) -> None:
        """After a first attempt ended in a user error: remove what the run wrote (everything
        but the lock and this process's Hydra log: ``claim`` admits only a folder that holds
        nothing else), so the folder holds no run and nothing of one."""
        for entry in self.path.iterdir():
            if entry.name == LOCK_FILE or entry.suffix == ".log":
                continue
            if entry.is_dir() and not entry.is_symlink():
                shutil.rmtree(entry, ignore_errors=True)
            else:
                entry.unlink(missing_ok=True)

    def _update(self, change: Any) -> None:
        record = self.record()
        if record is not None:
            change(record)
            atomic_write_json(self.record_path, record)

    def end_attempt(self, outcome: dict[str, Any]) -> None:
        """Record how the current attempt ended: ``{"finished": time}``, ``{"interrupted":
        "SIGTERM"}`` or ``{"failed": "Error: message"}``."""
        self._update(lambda record: record["attempts"][-1].update(outcome))

    def stage_done(self, stage: str, best: dict[str, Any], checkpoint: Path | None) -> None:
        """Record that ``stage`` trained to its end and which checkpoint holds its weights, so a
        resume loads it instead of training any of its epochs again."""
        entry = {"best": best, "checkpoint": None if checkpoint is None else str(checkpoint)}

        def add(record: dict[str, Any]) -> None:
            record.setdefault("stages", {})[stage] = entry

        self._update(add)

    def finished_stage(self, stage: str) -> dict[str, Any] | None:
        """What ``stage_done`` recorded for ``stage`` (None: it has not finished)."""
        return ((self.record() or {}).get("stages") or {}).get(stage)

    def codes(self) -> list[str]:
        """The package sources (``source_digest``) the run's attempts ran, each once, in order:
        more than one where a resume ran under changed code."""
        return _codes((self.record() or {}).get("attempts") or [])

    def claim(self, digest: str, resume: bool, identity: dict[str, Any]) -> int:
        """Start (or, with ``resume``, continue) the run with config hash ``digest``; returns the
        attempt number. Refuses, before writing anything, a folder that holds another run, a
        resume of a different config, and a resume of a folder that holds no run."""
        recorded = self.record()
        refuse_taken(self.path, evaluation=False)
        if recorded is None and resume:
            raise DataError(
                str(self.path),
                "ckpt_path",
                "`last`, but this folder holds no run to resume",
                "hydra.run.dir=RUN of an earlier run",
            )
        if recorded is not None and not resume:
            raise DataError(
                str(self.path),
                "run folder",
                f"already holds the run of {recorded.get('experiment')} seed "
                f"{recorded.get('seed')}",
                "a new folder, or ckpt_path=last to resume that run",
            )
        if recorded is not None and recorded.get("config_hash") != digest:
            raise DataError(
                str(self.path),
                "ckpt_path",
                f"resume with another config (hash {digest}, the run was {recorded['config_hash']}:"
                f" {recorded.get('experiment')} seed {recorded.get('seed')})",
                "the same experiment, seed and settings as the run being resumed",
            )
        attempts = [] if recorded is None else list(recorded.get("attempts", []))
        code = source_digest()
        earlier = _codes(attempts)
        if any(c != code for c in earlier):
            log.warning(
                "%s: resumed under other code (package source %s; earlier attempts ran %s): "
                "the stages they finished are that code's (metrics.json lists every one)",
                self.path,
                code,
                ", ".join(earlier),
            )
        attempts.append(
            {
                "started": time.strftime("%Y-%m-%dT%H:%M:%S"),
                "resume": resume,
                "pid": os.getpid(),
                "code": code,
            }
        )
        stages = {} if recorded is None else dict(recorded.get("stages") or {})
        record = {**identity, "config_hash": digest, "attempts": attempts, "stages": stages}
        atomic_write_json(self.record_path, record)
        return len(attempts)
