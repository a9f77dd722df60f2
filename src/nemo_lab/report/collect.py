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
import math
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import read_json
from nemo_lab.core.runfolder import (
    CONFIG_FILE,
    ERROR_FILE,
    METRICS_FILE,
    VOLATILE_KEYS,
    drop_keys,
)
from nemo_lab.core.tables import read_yaml
from nemo_lab.metrics.classes import CURVE_KEYS
from nemo_lab.metrics.registry import metrics_of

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
            value = trainer.get(key, 1.0)
            if value != 1.0 or isinstance(value, int):  # an int counts batches: 1 is one batch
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


def run_identity(run: RunRecord) -> tuple[str, Any, Any]:
    """Runs with the same identity are one run (a copied run folder), not two seeds or folds."""
    fold = ((run.config.get("data") or {}).get("folds") or {}).get("index")
    return group_key(run), run.config.get("seed"), fold


def protocol_key(run: RunRecord) -> str:
    """Rows with the same key were run under one protocol (data, sizes, K, trainer...)."""
    return _digest(
        [drop_keys(run.config, (*VOLATILE_KEYS, *RUN_KEYS, *ROW_KEYS)), data_fingerprint(run)]
    )


def _load_yaml(path: Path) -> dict[str, Any]:
    """A run's config through the bounded YAML reader (an alias bomb is refused, not built)."""
    return read_yaml(path, "config") or {}


# What a run's metrics.json holds where the report and replay read it: a field of the wrong type
# is an error naming file and field, never a row averaged over fewer runs than it shows.
_NUMBER = (int, float)
_TOP_LEVEL = {
    "experiment": (str,),
    "seed": (int,),
    "k": (int,),
    "data": (dict,),
    "runtime_s": _NUMBER,
    "reused_stages": (dict,),
    "code": (list,),  # the package sources of the run's attempts
    "min_error_vs_k": (dict,),
    "ego": (dict,),
    "box": (dict,),
}
_NOT_NULL = {"k", "data", "runtime_s"}  # null where the report reads a value it must have
_STREAM_PARTS = {
    "per_video": (dict,),
    "temperature": (dict,),
    "reliability": (dict,),
    "flow": (bool,),
}


MAX_METRIC = 1e12  # no metric of ours comes near it; 1e308 would overflow a mean


def _expect(path: Path, field: str, value: Any, types: tuple[type, ...], nullable: bool) -> None:
    ok = (value is None and nullable) or (
        isinstance(value, types) and not (isinstance(value, bool) and bool not in types)
    )
    if not ok:
        names = " or ".join(t.__name__ for t in types) + (" or null" if nullable else "")
        raise DataError(str(path), field, f"{type(value).__name__} {str(value)[:40]!r}", names)
    if isinstance(value, float) and not abs(value) <= MAX_METRIC:
        raise DataError(str(path), field, f"{value!r}", f"a finite number below {MAX_METRIC:g}")


def _within(path: Path, field: str, value: Any, low: float | None, high: float | None) -> None:
    """A number no run can write (a negative ADE, an FIOU of 7) is a damaged or forged file,
    not a row to average."""
    if value is None or ((low is None or value >= low) and (high is None or value <= high)):
        return
    span = f"[{'-inf' if low is None else f'{low:g}'}, {'inf' if high is None else f'{high:g}'}]"
    raise DataError(str(path), field, f"{value!r}", f"a value in {span}")


def check_logged_score(where: str, field: str, stream: str, value: float) -> None:
    """A score a run logged (``val/ade_m_top1`` at ``file:line``) within its metric's bounds
    where ``field`` names a metric of ``stream`` (NaN and inf pass: a validation of a
    diverging model logs them, and the checkpoint and early-stopping rules know them)."""
    name = field.rsplit("/", 1)[-1]
    for metric in metrics_of(stream):
        if metric.name(stream) == name and math.isfinite(value):
            _within(Path(where), field, value, metric.low, metric.high)


def _check_metrics(path: Path, prefix: str, stream: str, values: dict[str, Any]) -> None:
    """Each registered metric of ``stream`` in ``values`` within the bounds it can take."""
    for metric in metrics_of(stream):
        name = metric.name(stream)
        _within(path, f"{prefix}.{name}", values.get(name), metric.low, metric.high)


def _mapping(path: Path, value: Any) -> dict[str, Any]:
    if not isinstance(value, dict):
        raise DataError(str(path), "file", f"holds a {type(value).__name__}", "a mapping of fields")
    return value


def check_payload(path: Path, payload: Any) -> dict[str, Any]:
    """``payload`` (a run's metrics.json) with every field the report reads of its type."""
    payload = _mapping(path, payload)
    if "k" not in payload:
        raise DataError(str(path), "k", "missing", "the K the run was tested with")
    for key, types in _TOP_LEVEL.items():
        if key in payload:
            _expect(path, key, payload[key], types, nullable=key not in _NOT_NULL)
    _expect(path, "data.generator", payload.get("data", {}).get("generator"), (dict,), True)
    _within(path, "k", payload["k"], 1, None)
    for key in ("seed", "runtime_s"):
        _within(path, key, payload.get(key), 0, None)
    for stream in ("ego", "box"):
        for key, value in (payload.get(stream) or {}).items():
            _expect(path, f"{stream}.{key}", value, _STREAM_PARTS.get(key, _NUMBER), True)
        _check_metrics(path, stream, stream, payload.get(stream) or {})
        for video, values in ((payload.get(stream) or {}).get("per_video") or {}).items():
            field = f"{stream}.per_video.{video}"
            _expect(path, field, values, (dict,), False)
            # a video is in the breakdown because windows of it were tested: one at least
            _expect(path, f"{field}.windows", values.get("windows"), (int,), False)
            _within(path, f"{field}.windows", values["windows"], 1, None)
            for key, value in values.items():
                _expect(path, f"{field}.{key}", value, _NUMBER, True)
            _check_metrics(path, field, stream, values)
        curve = (payload.get("min_error_vs_k") or {}).get(stream)
        _expect(path, f"min_error_vs_k.{stream}", curve, (dict,), True)
        for key, values in (curve or {}).items():
            field = f"min_error_vs_k.{stream}.{key}"
            _expect(path, field, values, (list,), False)
            for value in values:
                _expect(path, field, value, _NUMBER, False)
                _within(path, field, value, 0, None)  # best-of-K distances
        for key in CURVE_KEYS if curve else ():  # the figure draws both
            _expect(path, f"min_error_vs_k.{stream}.{key}", curve.get(key), (list,), False)
    return payload


# What a run's config holds where the report reads it (its row, seed, fold, debug profile);
# (types, nullable) by dotted key. A key may be absent: its reader has a default.
_CONFIG = {
    "task_name": ((str,), False),
    "experiment": ((str,), True),
    "seed": ((int,), True),  # null in an evaluation's config; a training run's: below
    "debug": ((str,), True),
    "data": ((dict,), True),  # null in an evaluation of the checkpoint's own data
    "data.folds": ((dict,), True),
    "data.folds.index": ((int, str), True),  # a fold, or "dev" (the development split)
    "trainer": ((dict,), False),
    "trainer.fast_dev_run": ((bool, int), True),
    "trainer.overfit_batches": (_NUMBER, True),
    "trainer.max_epochs": ((int,), True),
    "trainer.max_steps": ((int,), True),
    **{f"trainer.limit_{s}_batches": (_NUMBER, True) for s in ("train", "val", "test")},
}
# What a failed job's error.json holds where the report reads it (its row, its seed).
_FAILURE = {"experiment": ((str,), True), "seed": ((int,), True)}
_ABSENT = object()  # a key a mapping does not hold (None is a value)


def check_fields(path: Path, values: dict[str, Any], fields: dict) -> dict[str, Any]:
    """``values`` with every dotted key of ``fields`` (``{key: (types, nullable)}``) that is
    there of its type, or a ``DataError`` naming ``path`` and the key."""
    for key, (types, nullable) in fields.items():
        node: Any = values
        for part in key.split("."):
            node = node.get(part, _ABSENT) if isinstance(node, dict) else _ABSENT
        if node is not _ABSENT:
            _expect(path, key, node, types, nullable)
    return values


def read_run(folder: Path) -> RunRecord:
    config_path = folder / CONFIG_FILE
    error_path = folder / ERROR_FILE
    config = (
        check_fields(config_path, _mapping(config_path, _load_yaml(config_path)), _CONFIG)
        if config_path.is_file()
        else {}
    )
    error = None
    if error_path.is_file():
        failure = check_fields(error_path, _mapping(error_path, read_json(error_path)), _FAILURE)
        error = str(failure.get("error"))
        config = config or {"experiment": failure.get("experiment"), "seed": failure.get("seed")}
    metrics_path = folder / METRICS_FILE
    payload = (
        check_payload(metrics_path, read_json(metrics_path)) if metrics_path.is_file() else None
    )
    if payload is None and error is None:
        error = "no metrics.json (killed, or still running)"
    if payload is not None and "evaluated" not in payload and config.get("seed", 0) is None:
        raise DataError(str(config_path), "seed", "null", "the seed the run trained with")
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
