"""The Hydra apps: ``train`` (``python -m nemo_lab ...``, ``nemo-lab train ...``) and ``eval``.

What a user sees: a bad config or bad data is one line naming the key or the file (exit 1),
not a traceback, and leaves no empty run folder behind; in a multirun a failed job writes
``error.json`` into its folder and the sweep goes on (the command exits non-zero at the end).
"""

from __future__ import annotations

import logging
import math
import shutil
import sys
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.errors import OUT_OF_MEMORY, UserError
from nemo_lab.core.runfolder import CONFIG_DIR, HYDRA_DIR, RUN_RECORD
from nemo_lab.run.schema import register_configs
from nemo_lab.run.sweep import record_failure

log = logging.getLogger(__name__)
SHARED_STAGES = "stages"  # in a sweep's folder: the stages its jobs share (run/stage_cache.py)


def normalise_overrides(argv: list[str]) -> list[str]:
    """``+experiment=X`` (the README's long-standing form) means ``experiment=X``: the group
    has a ``null`` default, so Hydra itself would refuse to append it."""
    return [a[1:] if a.startswith("+experiment=") else a for a in argv]


def _hydra_files() -> dict[str, str]:
    hc = HydraConfig.get()
    return {
        "hydra.yaml": OmegaConf.to_yaml({"hydra": hc}),
        "overrides.yaml": OmegaConf.to_yaml(list(hc.overrides.task)),
    }


def _forget_empty_folder(folder: Path) -> None:
    """After an error before any run started there, remove the folder Hydra made for it: one
    that holds nothing but logs and the copy of the config (no run record, no result)."""
    if folder.is_dir() and not (folder / RUN_RECORD).exists():
        left = {p.name for p in folder.iterdir()} - {".lock", HYDRA_DIR}
        if all(name.endswith(".log") for name in left):
            shutil.rmtree(folder, ignore_errors=True)


def run_job(job, cfg: DictConfig) -> float | None:
    """Run ``job(cfg, output_dir, experiment)`` as a Hydra job; returns the value to minimise."""
    logging.getLogger("lightning.pytorch.utilities.rank_zero").setLevel(logging.WARNING)
    hc = HydraConfig.get()
    output_dir = Path(hc.runtime.output_dir)
    experiment = hc.runtime.choices.get("experiment")
    try:
        return job(cfg, output_dir, experiment)
    except Exception as error:
        if hc.mode == RunMode.MULTIRUN:
            # One failed job must not stop the sweep: record it, let the others run; a
            # search (Optuna) records the trial as infinitely bad and goes on.
            record_failure(output_dir, experiment, cfg.get("seed"), error)
            return math.inf
        if isinstance(error, UserError):
            _forget_empty_folder(output_dir)
            print(f"error: {error}", file=sys.stderr)
            raise SystemExit(1) from None
        if isinstance(error, MemoryError):  # a folder with results so far stays
            _forget_empty_folder(output_dir)
            print(f"error: {OUT_OF_MEMORY} ({error})", file=sys.stderr)
            raise SystemExit(1) from None
        raise


def _train_job(cfg: DictConfig, output_dir: Path, experiment: str | None) -> float | None:
    from nemo_lab.run.train import format_metrics, run

    hc = HydraConfig.get()
    shared = None
    if hc.mode == RunMode.MULTIRUN and cfg.reuse_stages:
        shared = Path(cfg.paths.stage_dir or Path(hc.sweep.dir) / SHARED_STAGES)
    payload = run(
        cfg, output_dir, experiment=experiment, hydra_files=_hydra_files(), stage_cache=shared
    )
    print(format_metrics(payload))
    return (payload.get("best_val") or {}).get("value")


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="train")
def _train_app(cfg: DictConfig) -> float | None:
    return run_job(_train_job, cfg)


def _call(app, argv: list[str]) -> int:
    register_configs()
    sys.argv = [sys.argv[0], *normalise_overrides(argv)]
    try:
        app()
    except SystemExit as exit_:
        if isinstance(exit_.code, str):  # a message, e.g. the failed jobs of a sweep
            print(exit_.code, file=sys.stderr)
            return 1
        return exit_.code or 0
    return 0


def train_main(argv: list[str]) -> int:
    """``python -m nemo_lab OVERRIDES``: train and test one row (or a sweep with ``-m``)."""
    return _call(_train_app, argv)


def _eval_job(cfg: DictConfig, output_dir: Path, experiment: str | None) -> None:
    from nemo_lab.run.eval import evaluate
    from nemo_lab.run.train import format_metrics

    print(format_metrics(evaluate(cfg, output_dir)))


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="eval")
def _eval_app(cfg: DictConfig) -> None:
    run_job(_eval_job, cfg)


def eval_main(argv: list[str]) -> int:
    """``nemo-lab eval ckpt=RUN_OR_FILE [k=20] [data=kitti] [split=test]``."""
    return _call(_eval_app, argv)
