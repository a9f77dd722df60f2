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
import warnings
from pathlib import Path

import hydra
from hydra.core.hydra_config import HydraConfig
from hydra.types import RunMode
from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.errors import (
    DataError,
    Interrupted,
    UserError,
    describe_error,
    is_out_of_memory,
)
from nemo_lab.core.files import read_text
from nemo_lab.core.runfolder import CONFIG_DIR, METRICS_FILE, RUN_RECORD, foreign_entries
from nemo_lab.core.signals import interruptible
from nemo_lab.core.tables import check_yaml_text
from nemo_lab.run.overrides import checkpoint_data_changes, given_data_keys, normalise_overrides
from nemo_lab.run.schema import EvalConfig, TrainConfig, register_configs
from nemo_lab.run.sweep import interrupted_summary, record_failure

log = logging.getLogger(__name__)
SHARED_STAGES = "stages"
MAX_CONFIG_FILES = 10_000
MAX_CONFIG_BYTES = 1 << 20  # in a sweep's folder: the stages its jobs share (run/stage_cache.py)


def _hydra_files() -> dict[str, str]:
    hc = HydraConfig.get()
    return {
        "hydra.yaml": OmegaConf.to_yaml({"hydra": hc}),
        "overrides.yaml": OmegaConf.to_yaml(list(hc.overrides.task)),
    }


def _fresh(folder: Path) -> bool:
    """Whether ``folder`` holds nothing but what this process made (the lock, its Hydra log)."""
    return not (folder / RUN_RECORD).exists() and not foreign_entries(folder)


def _forget_new_folder(folder: Path, fresh_at_start: bool) -> None:
    """After an error before any run started there, remove the folder made for it, but only
    one that was new when the job started and still holds nothing but its log and lock."""
    if fresh_at_start and folder.is_dir() and _fresh(folder):
        shutil.rmtree(folder, ignore_errors=True)


def _resume_hint(output_dir: Path) -> str:
    overrides = [
        o
        for o in HydraConfig.get().overrides.task
        if not o.startswith(("ckpt_path=", "hydra.run.dir="))
    ]
    command = " ".join(["python -m nemo_lab", *overrides, "ckpt_path=last"])
    return f"{command} hydra.run.dir={output_dir}"


def run_job(job, cfg: DictConfig) -> float | None:
    """Run ``job(cfg, output_dir, experiment)`` as a Hydra job; returns the value to minimise."""
    logging.getLogger("lightning.pytorch.utilities.rank_zero").setLevel(logging.WARNING)
    hc = HydraConfig.get()
    output_dir = Path(hc.runtime.output_dir)
    experiment = hc.runtime.choices.get("experiment")
    fresh = _fresh(output_dir)
    try:
        with interruptible():
            return job(cfg, output_dir, experiment)
    except Interrupted as stop:
        if hc.mode != RunMode.MULTIRUN:
            _forget_new_folder(output_dir, fresh)
            print(f"error: {stop}", file=sys.stderr)
            if output_dir.is_dir() and (output_dir / RUN_RECORD).is_file():
                print(f"resume with: {_resume_hint(output_dir)}", file=sys.stderr)
            raise SystemExit(stop.exit_code) from None
        raise  # stops the sweep; the entry point says which jobs ran
    except Exception as error:
        if hc.mode == RunMode.MULTIRUN:
            # One failed job must not stop the sweep: record it, let the others run; a
            # search (Optuna) records the trial as infinitely bad and goes on.
            record_failure(output_dir, experiment, cfg.get("seed"), error, fresh)
            return math.inf
        if isinstance(error, UserError | OSError) or is_out_of_memory(error):
            _forget_new_folder(output_dir, fresh)
            print(f"error: {describe_error(error)}", file=sys.stderr)
            raise SystemExit(1) from None
        raise


def _given_data() -> list[str]:
    """The ``data`` keys this job's command line sets (each must be read by its data)."""
    return given_data_keys(list(HydraConfig.get().overrides.task))


def _train_job(cfg: DictConfig, output_dir: Path, experiment: str | None) -> float | None:
    from nemo_lab.data.unread import check_given_read
    from nemo_lab.run.train import format_metrics, run

    hc = HydraConfig.get()
    check_given_read(cfg.data, _given_data())
    shared = None
    if hc.mode == RunMode.MULTIRUN and cfg.reuse_stages:
        shared = Path(cfg.paths.stage_dir or Path(hc.sweep.dir) / SHARED_STAGES)
    payload = run(
        cfg,
        output_dir,
        experiment=experiment,
        hydra_files=_hydra_files(),
        stage_cache=shared,
        start_if_new=hc.mode == RunMode.MULTIRUN,
    )
    print(format_metrics(payload))
    return (payload.get("best_val") or {}).get("value")


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="train")
def _train_app(cfg: DictConfig) -> float | None:
    return run_job(_train_job, cfg)


def _config_dirs(argv: list[str]) -> list[Path]:
    """The config folders a command composes from besides ours: ``--config-dir``/``-cd``
    and our ``conf/local/`` (a user's machine settings)."""
    dirs = [CONFIG_DIR / "local"]
    for i, arg in enumerate(argv):
        if arg in ("--config-dir", "-cd") and i + 1 < len(argv):
            dirs.append(Path(argv[i + 1]))
        elif arg.startswith("--config-dir="):
            dirs.append(Path(arg.split("=", 1)[1]))
    return [d for d in dirs if d.is_dir()]


def check_config_files(argv: list[str]) -> None:
    """Every YAML file Hydra may read from a user's config folder, through the bounded YAML
    check first: an alias bomb is refused in one line instead of hanging the composition."""
    for folder in _config_dirs(argv):
        for count, path in enumerate(sorted(folder.rglob("*.yaml"))):
            if count >= MAX_CONFIG_FILES:
                raise DataError(str(folder), "config files", f"more than {MAX_CONFIG_FILES}")
            check_yaml_text(read_text(path, MAX_CONFIG_BYTES, "config"), str(path), "config")


def quiet_dependencies() -> None:
    """Silence what a user cannot act on: Lightning's own deprecation warning about a pytree
    call inside it, and the INFO lines of Optuna's database migrations (alembic)."""
    warnings.filterwarnings("ignore", message=r".*isinstance\(treespec, LeafSpec\).*")
    logging.getLogger("alembic").setLevel(logging.WARNING)


def _call(app, argv: list[str]) -> int:
    register_configs()
    quiet_dependencies()
    try:
        check_config_files(argv)
    except UserError as error:
        print(f"error: {error}", file=sys.stderr)
        return 1
    sys.argv = [sys.argv[0], *argv]
    try:
        with interruptible():
            app()
    except SystemExit as exit_:
        if isinstance(exit_.code, str):  # a message, e.g. the failed jobs of a sweep
            print(exit_.code, file=sys.stderr)
            return 1
        return exit_.code or 0
    except Interrupted as stop:  # a sweep stopped by a signal: say what ran and what did not
        print(f"error: {interrupted_summary(stop.name)}", file=sys.stderr)
        return stop.exit_code
    except OSError as error:  # Hydra could not make the run folder or write its log
        print(f"error: {describe_error(error)}", file=sys.stderr)
        return 1
    return 0


def train_main(argv: list[str]) -> int:
    """``python -m nemo_lab OVERRIDES``: train and test one row (or a sweep with ``-m``)."""
    return _call(_train_app, normalise_overrides(argv, TrainConfig))


def _eval_job(cfg: DictConfig, output_dir: Path, experiment: str | None) -> None:
    from nemo_lab.run.eval import evaluate
    from nemo_lab.run.train import format_metrics

    payload = evaluate(cfg, output_dir, _given_data())
    scored = payload["evaluated"]
    streams = " and ".join(s for s in ("ego", "box") if s in payload)
    prior = f", {scored['prior']} ego prior" if scored.get("prior") else ""
    print(f"evaluated {streams} on the {scored['split']} split (K={scored['k']}{prior})")
    print(format_metrics(payload))
    print(f"wrote {Path(output_dir) / METRICS_FILE}")


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="eval")
def _eval_app(cfg: DictConfig) -> None:
    run_job(_eval_job, cfg)


def eval_main(argv: list[str]) -> int:
    """``nemo-lab eval ckpt=RUN_OR_FILE [k=20] [data=kitti] [data.KEY=VALUE] [split=test]``."""
    return _call(_eval_app, checkpoint_data_changes(normalise_overrides(argv, EvalConfig)))
