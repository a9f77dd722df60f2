"""Stages shared by the jobs of one sweep: a stage whose inputs are identical in two rows is
trained once. Table II's rows start from the ego stream of a Table I row (RNN-A from the
aleatoric ego stage, RNN-E and RNN-EP from the epistemic one, ...), and training is seeded and
deterministic, so the second row would only repeat the first row's work, bit for bit.

An entry is ``<folder>/<stage>-<key>/``: ``stage.ckpt`` (the stage's best weights, read back
with ``weights_only``), ``stage.json`` (its best validation score and the run that trained it)
and ``csv/`` (that run's training log of the stage, for the curves of the row that reuses it).
The key hashes every config section the stage reads and the package's source (its code and
configs, ``source_digest``: not the git revision, whose ``-dirty`` flag cannot tell two edits
apart and flips when a sweep writes its results into the checkout); an entry is
published whole (renamed into place) or not at all, so a killed job leaves nothing half-written.
A job holds the key's lock while it trains, so a second job that needs the same stage waits for
it instead of training it again.
"""

from __future__ import annotations

import logging
import shutil
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import torch

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import atomic_directory, atomic_write_json, held_lock, read_json
from nemo_lab.core.provenance import source_digest
from nemo_lab.core.runfolder import config_hash
from nemo_lab.run.checkpoint import read_checkpoint

log = logging.getLogger(__name__)

# The config sections the ego stage reads (data, model, schedule, trainer and its callbacks,
# seed, the K of its validation metric, threads and compilation, which round floats).
EGO_STAGE_INPUTS = (
    "data",
    "ego",
    "sampler",
    "trainer",
    "callbacks",
    "k",
    "seed",
    "threads",
    "compile",
    "debug",
)
STAGE_FILE, RECORD_FILE, LOG_DIR = "stage.ckpt", "stage.json", "csv"


def stage_key(resolved: dict[str, Any], stage: str) -> str:
    """The key of ``stage`` of the row whose resolved config is ``resolved``."""
    if stage != "ego":
        raise ValueError(f"only the ego stage is shared between rows, not {stage!r}")
    inputs = {name: resolved.get(name) for name in EGO_STAGE_INPUTS}
    return config_hash({"stage": stage, "inputs": inputs, "code": source_digest()})


@dataclass
class Entry:
    state_dict: dict[str, torch.Tensor]
    best: dict[str, Any]
    source: str
    folder: Path

    @property
    def logs(self) -> Path:
        return self.folder / LOG_DIR

    def load_into(self, task: Any) -> None:
        """The stage's weights into ``task``; weights of another model are named, not raised."""
        try:
            task.load_state_dict(self.state_dict)
        except RuntimeError as err:
            raise DataError(
                str(self.folder / STAGE_FILE),
                "state_dict",
                str(err).splitlines()[0],
                f"this row's weights (remove {self.folder} to train the stage again)",
            ) from err

    def copy_logs(self, run_folder: Path, stage: str) -> None:
        """The training log of the stage, into the run folder that reuses it (its curves)."""
        target = run_folder / LOG_DIR / stage
        if self.logs.is_dir() and not target.exists():
            shutil.copytree(self.logs, target)


class StageCache:
    """The shared stages of one sweep, in ``folder`` (the Makefile's sweeps: the sweep's own
    ``stages/``, removed with it)."""

    def __init__(self, folder: str | Path):
        self.folder = Path(folder)

    def _entry_dir(self, stage: str, key: str) -> Path:
        return self.folder / f"{stage}-{key}"

    @contextmanager
    def claim(self, stage: str, key: str) -> Iterator[None]:
        """Hold the key's lock (blocking: another job may be training this stage now)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        with held_lock(self.folder / f"{stage}-{key}.lock", "shared stage lock"):
            yield

    def load(self, stage: str, key: str) -> Entry | None:
        """The published entry, or None."""
        entry = self._entry_dir(stage, key)
        if not (entry / RECORD_FILE).is_file():
            return None
        record = read_json(entry / RECORD_FILE, what="stage record")
        if not (
            isinstance(record, dict)
            and isinstance(record.get("best"), dict)
            and isinstance(record.get("source"), str)
        ):
            raise DataError(
                str(entry / RECORD_FILE),
                "stage record",
                "not the record a trained stage leaves",
                f"{{best: {{...}}, source: RUN}} (remove {entry} to train the stage again)",
            )
        state = read_checkpoint(entry / STAGE_FILE)["state_dict"]
        return Entry(state, record["best"], record["source"], entry)

    def store(
        self, stage: str, key: str, task: Any, best: dict[str, Any], run_folder: Path
    ) -> None:
        """Publish ``task``'s weights (its best checkpoint, restored), the best score and the
        stage's CSV log of ``run_folder``."""
        with atomic_directory(self._entry_dir(stage, key)) as tmp:
            content = {"state_dict": task.state_dict(), "hyper_parameters": dict(task.hparams)}
            torch.save(content, tmp / STAGE_FILE)
            logs = run_folder / LOG_DIR / stage
            if logs.is_dir():
                shutil.copytree(logs, tmp / LOG_DIR)
            atomic_write_json(tmp / RECORD_FILE, {"best": best, "source": str(run_folder)})
        log.info("%s stage shared as %s", stage, self._entry_dir(stage, key))
