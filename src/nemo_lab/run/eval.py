"""``nemo-lab eval ckpt=RUN_OR_FILE [k=20] [split=val] [data=kitti]``: evaluate a trained row.

The checkpoint describes its task (nets, normalisation, K, the data it was trained on), so any
split or dataset can be scored with any K; ``metrics.json`` goes into this evaluation's own run
folder, with what was evaluated, never into the training run's. Which data is scored, and
which may not be (the model's own training videos as a test): ``run/eval_data.py``.
"""

from __future__ import annotations

import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import torch
from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.cpus import check_threads
from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.core.files import atomic_write_json, atomic_write_text
from nemo_lab.core.instantiate import plain
from nemo_lab.core.provenance import git_revision
from nemo_lab.core.runfolder import (
    CONFIG_FILE,
    METRICS_FILE,
    RunFolder,
    is_ddp_worker,
    refuse_taken,
)
from nemo_lab.core.seeding import check_seed, seed_for
from nemo_lab.data.datamodule import WindowDataModule
from nemo_lab.data.splits import SPLITS
from nemo_lab.data.unread import check_given_read
from nemo_lab.lit.ego_task import EgoTask
from nemo_lab.models.nemo import PriorSource
from nemo_lab.run.build import eval_modes, lightning_settings
from nemo_lab.run.checkpoint import final_checkpoint, load_task, stored_data_config
from nemo_lab.run.checks import check_output_dir
from nemo_lab.run.eval_data import (
    check_same_steps,
    check_seen_videos,
    data_config,
    ego_calibration_data,
)
from nemo_lab.run.trainer_checks import check_eval_trainer

log = logging.getLogger(__name__)


def evaluate(
    cfg: DictConfig, output_dir: str | Path, given_data: Sequence[str] = ()
) -> dict[str, Any]:
    """Score the checkpoint on ``cfg.split``; write and return the ``metrics.json`` payload.
    ``given_data``: the ``data`` keys the command line sets (each must be read by the data)."""
    started = time.perf_counter()
    check_output_dir(cfg)
    if OmegaConf.is_missing(cfg, "ckpt") or not str(cfg.ckpt).strip():
        raise ConfigError("ckpt", "not given", "ckpt=RUN_FOLDER or ckpt=FILE.ckpt")
    if cfg.split not in SPLITS:
        raise ConfigError("split", f"{cfg.split!r}", " | ".join(SPLITS))
    if cfg.prior not in tuple(PriorSource):
        raise ConfigError("prior", f"{cfg.prior!r}", " | ".join(PriorSource))
    if cfg.k is not None and cfg.k < 1:
        raise ConfigError("k", f"{cfg.k}", ">= 1")
    if cfg.masks is not None and cfg.masks < 1:
        raise ConfigError("masks", f"{cfg.masks}", ">= 1 (or null: the checkpoint's)")
    if cfg.seed is not None:
        check_seed(cfg.seed)
    check_threads(cfg.threads)
    check_eval_trainer(cfg.trainer)
    folder = RunFolder(output_dir)
    if is_ddp_worker():  # the rank-0 process owns the folder and writes the results
        return _evaluate(cfg, folder, started, given_data)
    folder.lock()
    try:
        refuse_taken(folder.path, evaluation=True)
        try:
            return _evaluate(cfg, folder, started, given_data)
        except BaseException:
            folder.discard()  # the folder was new: an evaluation leaves its metrics or nothing
            raise
    finally:
        folder.release()


def _evaluate(
    cfg: DictConfig, folder: RunFolder, started: float, given_data: Sequence[str]
) -> dict[str, Any]:
    """``evaluate`` in its claimed, new folder."""
    import lightning as L

    task, meta = load_task(cfg.ckpt)
    checkpoint_file = str(final_checkpoint(cfg.ckpt))  # the file read: every message names it
    if not task.scores_anything:  # it had written a metrics.json of None, without a word
        raise DataError(
            checkpoint_file,
            "ckpt",
            "an ego stream on ORB odometry, whose steps are up to scale: no path in metres to "
            "score",
            "a row whose forecasts have metrics (a Table II row reading ORB scores its boxes)",
        )
    trained_data = stored_data_config(meta, checkpoint_file)
    data_cfg = data_config(cfg, trained_data, checkpoint_file)
    check_given_read(data_cfg, given_data)  # the values are checked where windows are cut
    if data_cfg.split.test_all and cfg.split != "test":
        raise ConfigError(
            "split", f"{cfg.split} with data.split.test_all", "test: every video is the test split"
        )
    if cfg.k is not None:
        task.k = int(cfg.k)
    if cfg.masks is not None:
        mc_dropout = (
            task.epistemic if task.stream == "ego" else (task.box_epistemic or task.ego_epistemic)
        )
        if not mc_dropout:  # it would be recorded in metrics.json and change nothing
            raise ConfigError(
                "masks",
                f"{cfg.masks} for a row without MC dropout",
                "an MC-dropout row (RNN-E, RNN-AE)",
            )
        task.masks = int(cfg.masks)
    if cfg.draws is not None:
        try:
            task.draws = bool(cfg.draws)
        except ValueError as err:
            raise ConfigError("draws", f"{cfg.draws}: {err}", "an MC-dropout row") from None
    if cfg.predictive_first is not None:
        if not task.modes_differ:  # mode 0 is every mode: recorded, and nothing changed
            raise ConfigError(
                "predictive_first",
                f"{cfg.predictive_first} for a row whose K modes are one forecast",
                "a row whose modes differ (sampled, MC dropout, a mixture, sampled ego priors)",
            )
        task.predictive_first = bool(cfg.predictive_first)
    check_prior(task, cfg.prior)
    if not is_ddp_worker():
        atomic_write_text(folder.path / CONFIG_FILE, OmegaConf.to_yaml(plain(cfg)))
    if cfg.threads:
        torch.set_num_threads(cfg.threads)
    kind = task.stream
    odometry = meta["odometry"] if (kind == "ego" or task.ego is not None) else None
    use_flow = kind == "box" and task.reads_flow
    dm = WindowDataModule(
        data_cfg, kind, odometry, use_flow, modes=eval_modes(task.k), test_split=cfg.split
    )
    dm.prepare_data()
    dm.setup()
    check_same_steps(meta, dm, checkpoint_file)
    check_seen_videos(cfg.split, meta, trained_data, data_cfg, dm.data, cfg.data is None)
    if kind == "box":
        if use_flow and not dm.use_flow:
            raise ConfigError("data", "has no flow", "data with flow for this model")
        task.use_image_size(dm.data.image_size)
        task.prior_source = PriorSource(cfg.prior)
    trainer = L.Trainer(
        **OmegaConf.to_container(cfg.trainer),  # no training setting (check_eval_trainer)
        logger=False,
        enable_checkpointing=False,
        enable_model_summary=False,
        use_distributed_sampler=False,  # as in training: our samplers shard by rank
    )
    seed = int(cfg.seed if cfg.seed is not None else meta.get("seed", 0))
    scored = {kind: _score(trainer, task, dm, seed)}
    if kind == "box" and task.ego is not None:  # its ego stream too, as training scored it
        scored.update(_score_ego_stream(cfg, task, trainer, trained_data, data_cfg, odometry, seed))
    payload = {
        "experiment": meta.get("experiment"),
        "seed": meta.get("seed"),
        "evaluated": {
            "ckpt": checkpoint_file,
            "split": cfg.split,
            "prior": cfg.prior if kind == "box" and task.ego is not None else None,
            "k": task.k,
            "masks": task.masks,
            "draws": task.draws,
            "predictive_first": task.predictive_first,
            "trained_config_hash": meta.get("config_hash"),
            "folder": str(folder.path),
        },
        "data": dm.data.description,
        "k": task.k,
        "git_rev": git_revision(),
        "runtime_s": round(time.perf_counter() - started, 2),
        **{stream: results for stream, (results, _) in scored.items()},
        "min_error_vs_k": {s: curve for s, (_, curve) in scored.items() if curve},
    }
    if not is_ddp_worker():  # every process has the synchronised numbers
        atomic_write_json(folder.path / METRICS_FILE, payload)
    return payload


def check_prior(task: Any, prior: str) -> None:
    """Refuse a ``prior`` other than the model's own for a row it cannot condition, before
    any data is read."""
    if prior == PriorSource.model:
        return
    if task.stream != "box":
        raise ConfigError("prior", f"{prior} for a Table I row", "a Table II row's checkpoint")
    if task.ego is None:
        raise ConfigError(
            "prior", f"{prior} for a row without an ego prior", "a row with one (RNN-AE)"
        )
    if task.modes_differ and not task.box_differs:  # one ego future: its K modes are one
        raise ConfigError(
            "prior",
            f"{prior} for a row whose modes differ by its ego futures only (RNN-AP, RNN-EP): "
            "under one fixed ego future they are one forecast",
            "prior=model, which also scores its top-1 under the true and the constant ego "
            "future (ade_px_top1_true_ego, ade_px_top1_constant_ego, ...)",
        )


def _score_ego_stream(
    cfg: DictConfig,
    task: Any,
    trainer: Any,
    trained: DictConfig | None,
    scored: DictConfig,
    odometry: str,
    seed: int,
) -> dict[str, tuple[dict, dict | None]]:
    """A Table II row's ego stream scored as a Table I task on the scored split, its spread
    calibrated where training calibrated it (``ego_calibration_data``); nothing, with a
    warning, where that data cannot be read."""
    calibration = ego_calibration_data(cfg, trained, scored, cfg.data is None)
    if calibration is None:
        log.warning(
            "the row's ego stream is not scored: its spread is calibrated on the model's own "
            "data, as training calibrated it, and its checkpoint records none that can be read"
        )
        return {}
    modes = eval_modes(task.k)
    ego_dm = WindowDataModule(scored, "ego", odometry, modes=modes, test_split=cfg.split)
    ego_dm.prepare_data()
    ego_dm.setup()
    own_dm = ego_dm
    if calibration is not scored:
        own_dm = WindowDataModule(calibration, "ego", odometry, modes=modes)
        own_dm.prepare_data()
        own_dm.setup()
    ego_task = ego_task_of(task, odometry, float(ego_dm.data.dt))
    torch.manual_seed(seed_for(seed, "calibrate", "ego"))
    ego_task.calibrate(own_dm)
    return {"ego": _score(trainer, ego_task, ego_dm, seed)}


def _score(trainer: Any, task: Any, dm: WindowDataModule, seed: int) -> tuple[dict, dict | None]:
    """The task's test results on the data module's test split (seeded as the training run's
    test of that stream) and its min-error-vs-K curve."""
    torch.manual_seed(seed_for(seed, f"test_{task.stream}"))
    with lightning_settings():
        trainer.test(task, datamodule=dm, verbose=False)
    results = task.test_results()
    results["per_video"] = task.per_video()
    if task.stream == "box":
        results["flow"] = task.reads_flow
    return results, task.test_curve_results()


def ego_task_of(task: Any, odometry: str, dt: float) -> EgoTask:
    """A Table II row's ego stream as a Table I task (its weights and normalisation; the
    distribution fitted on validation as training fits it), so eval scores both streams."""
    ego = EgoTask(
        task.hparams.ego_net,
        k=task.k,
        masks=task.masks,
        draws=task.draws or task.ego_fitted,  # a fitted stream's forecast is never drawn
        predictive_first=task.predictive_first,
        dt=dt,
        odometry=odometry,
        meta=task.hparams.meta,
    )
    ego.model.load_state_dict(task.ego.state_dict())
    ego.prepared = True
    return ego
