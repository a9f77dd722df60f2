"""Run folders -> groups of comparable runs. The report reads nothing but each run folder's
``.hydra/config.yaml``, ``metrics.json`` and (for a job that failed) ``error.json``.

Two runs are averaged together only if their resolved configs agree in everything but the
seed and the fold (``group_key``) and their data agree (the data description in
``metrics.json``, without its split lists). The paper's claims are checked only between rows
of one protocol (``protocol_key``: everything but the row's own streams, seed and fold). Runs
of a debug profile (smoke, fast dev run, overfit, profiler, any batch limit) are refused unless
asked for, and then marked.
"""

from __future__ import annotations

import hashlib
import json
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import OmegaConf

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import read_json
from nemo_lab.core.runfolder import (
    CONFIG_FILE,
    ERROR_FILE,
    METRICS_FILE,
    VOLATILE_KEYS,
    drop_keys,
)

ROW_KEYS = ("ego", "box", "task_name")  # what makes a row a row (excluded from the protocol)
RUN_KEYS = ("seed", "data.folds.index")  # what varies between the runs of one row


@dataclass(frozen=True)
class RunRecord:
    """One run folder: its config and metrics, or the error its job left."""

    folder: Path
    config: dict[str, Any]
    payload: dict[str, Any] | None
    error: str | None

    @property
    def task_name(self) -> str | None:
        return self.config.get("task_name")

    @property
    def experiment(self) -> str | None:
        return (self.payload or {}).get("experiment") or self.config.get("experiment")

    @property
    def debug(self) -> str | None:
        """Why this run is not a real one (a debug profile, a batch limit), or None."""
        if self.config.get("debug"):
            return str(self.config["debug"])
        trainer = self.config.get("trainer", {})
        if trainer.get("fast_dev_run"):
            return "fast dev run"
        if trainer.get("overfit_batches"):
            return "overfit"
        for key in ("limit_train_batches", "limit_val_batches", "limit_test_batches"):
            if trainer.get(key, 1.0) != 1.0:
                return f"trainer.{key}={trainer[key]}"
        if trainer.get("max_epochs") is not None or trainer.get("max_steps", -1) != -1:
            return "trainer epochs/steps overridden"
        return None


def _digest(value: Any) -> str:
    return hashlib.sha256(json.dumps(value, sort_keys=True, default=str).encode()).hexdigest()[:10]


def data_fingerprint(run: RunRecord) -> str:
    data = dict((run.payload or {}).get("data", {}))
    data.pop("splits", None)
    return _digest(data)


def group_key(run: RunRecord) -> str:
    """Runs with the same key are seeds (and folds) of one experiment, and only those."""
    config = drop_keys(run.config, (*VOLATILE_KEYS, *RUN_KEYS))
    return _digest([config, data_fingerprint(run)])


def protocol_key(run: RunRecord) -> str:
    """Rows with the same key were run under one protocol (data, sizes, K, trainer...)."""
    return _digest(
        [drop_keys(run.config, (*VOLATILE_KEYS, *RUN_KEYS, *ROW_KEYS)), data_fingerprint(run)]
    )


def _load_yaml(path: Path) -> dict[str, Any]:
    try:
        return OmegaConf.to_container(OmegaConf.load(path), resolve=False) or {}
    except Exception as err:  # a broken config file is a problem of that run folder
        raise DataError(str(path), "file", f"not a readable config ({err})") from err


def read_run(folder: Path) -> RunRecord:
    config_path = folder / CONFIG_FILE
    error_path = folder / ERROR_FILE
    config = _load_yaml(config_path) if config_path.is_file() else {}
    error = None
    if error_path.is_file():
        failure = read_json(error_path)
        error = str(failure.get("error"))
        config = config or {"experiment": failure.get("experiment"), "seed": failure.get("seed")}
    payload = read_json(folder / METRICS_FILE) if (folder / METRICS_FILE).is_file() else None
    if payload is None and error is None:
        error = "no metrics.json (killed, or still running)"
    return RunRecord(folder, config, payload, error)


def find_runs(paths: Iterable[str | Path]) -> list[RunRecord]:
    """Every run folder at or below ``paths`` (each must exist; at least one run overall)."""
    folders: set[Path] = set()
    given = list(paths)
    if not given:
        raise DataError("report", "runs", "no folder given", "runs=DIR or runs=[DIR1,DIR2]")
    for path in map(Path, given):
        if not path.exists():
            raise DataError(str(path), "runs", "no such run or multirun folder")
        folders |= {p.parent.parent for p in path.rglob(CONFIG_FILE)}
        folders |= {p.parent for p in path.rglob(ERROR_FILE)}
    if not folders:
        raise DataError(
            ", ".join(given), "runs", "no run folder inside", "folders of nemo_lab runs"
        )
    return [read_run(folder) for folder in sorted(folders)]
