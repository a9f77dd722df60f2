"""Config -> objects, in one place: data modules, tasks (whose nets, optimisers and schedules
are ``_target_`` configs, completed here with what only the data knows), and each stage's
Trainer with its loggers and callbacks. Training, evaluation, the benchmark and the tests all
build through these functions, so every path makes the same objects from the same config."""

from __future__ import annotations

import inspect
import math
from pathlib import Path
from typing import Any

import lightning as L
from hydra.utils import get_object
from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.instantiate import build, plain
from nemo_lab.data.batch import Batch
from nemo_lab.data.datamodule import WindowDataModule
from nemo_lab.data.loading import LoadedData
from nemo_lab.lit.box_task import BoxTask
from nemo_lab.lit.common import StepSeed, compile_decoders
from nemo_lab.lit.ego_task import CURVE_MAX_K, EgoTask
from nemo_lab.run.checkpoint import AtomicCheckpointIO
from nemo_lab.run.schema import Prior, Stream


def has_prior(cfg: DictConfig) -> bool:
    return cfg.box.stream == Stream.rnn and cfg.box.prior == Prior.ego


def stage_stream(stage: str) -> str:
    """The stream whose settings (epochs, batch, validation interval) a stage trains with: the
    ego stage the ego stream's, the box and the joint stage the box stream's."""
    return "ego" if stage == "ego" else "box"


def train_batch_size(cfg: DictConfig, stream: str) -> int:
    """The training batch of ``stream``'s stage: its own ``batch_size`` or ``data.batch_size``."""
    own = cfg[stream].batch_size
    return int(cfg.data.batch_size if own is None else own)


def stage_epochs(cfg: DictConfig, stream: str) -> int:
    """The epochs ``stream``'s stage trains: ``trainer.max_epochs`` when set, else its own."""
    return int(cfg.trainer.max_epochs or cfg[stream].epochs)


def validation_interval(cfg: DictConfig, stream: str, epochs: int | None = None) -> int:
    """Epochs between validations of ``stream``'s stage: its own ``validate_every`` or the
    trainer's ``check_val_every_n_epoch``, at most the stage's ``epochs`` (default: its
    configured ones), so a stage shorter than the interval still validates, at its end."""
    own = cfg[stream].validate_every
    every = int(cfg.trainer.check_val_every_n_epoch if own is None else own)
    return clipped_interval(every, stage_epochs(cfg, stream) if epochs is None else epochs)


def clipped_interval(every: int, epochs: int) -> int:
    """A validation interval as a stage of ``epochs`` runs it: at most its epochs."""
    return min(every, epochs)


def interval_divides(every: int, epochs: int) -> bool:
    """Whether validating every ``every`` epochs validates a stage's last epoch, so its final
    weights are a candidate for the kept checkpoint (``run.checks`` refuses it otherwise)."""
    return epochs % clipped_interval(every, epochs) == 0


def patience_validations(patience_epochs: int, every: int) -> int:
    """Early stopping's patience, given in epochs, as validations at one every ``every``."""
    return math.ceil(patience_epochs / every)


def eval_modes(k: int) -> int:
    """The most modes an evaluation decodes per agent: K, or the min-error curve's."""
    return max(int(k), CURVE_MAX_K)


def data_module(cfg: DictConfig, task: str) -> WindowDataModule:
    """The ego or box windows of the configured data, set up (read and cut once per process)."""
    source = str(cfg.ego.odometry.source)
    if task == "box":
        dm = WindowDataModule(
            cfg.data,
            "box",
            source if has_prior(cfg) else None,
            cfg.box.flow,
            cfg.seed,
            train_batch_size(cfg, "box"),
            eval_modes(cfg.k),
        )
    else:
        dm = WindowDataModule(
            cfg.data,
            "ego",
            source,
            seed=cfg.seed,
            batch_size=train_batch_size(cfg, "ego"),
            modes=eval_modes(cfg.k),
        )
    dm.setup()
    return dm


def meta(cfg: DictConfig, data: LoadedData, experiment: str | None, digest: str) -> dict:
    """What a checkpoint records about where it came from (eval and predict read it)."""
    return {
        "experiment": experiment or str(cfg.task_name),
        "seed": int(cfg.seed),
        "config_hash": digest,
        "t_obs": int(cfg.data.t_obs),
        "t_pred": int(cfg.data.t_pred),
        "dt": float(data.dt),
        "image_size": list(data.image_size),
        "odometry": str(cfg.ego.odometry.source),
        "data": plain(cfg.data),
    }


def ego_task(cfg: DictConfig, data: LoadedData, meta_info: dict) -> EgoTask:
    task = build(
        cfg.ego.task,
        "ego.task",
        nested=False,
        net=plain(cfg.ego.net),
        k=int(cfg.k),
        dt=float(data.dt),
        odometry=str(cfg.ego.odometry.source),
        optimizer=plain(cfg.ego.optimizer),
        lr_schedule=plain(cfg.ego.lr_schedule),
        meta=meta_info,
    )
    if cfg.compile:
        compile_decoders(task.model)
    return task


def box_task(cfg: DictConfig, dm: WindowDataModule, meta_info: dict) -> BoxTask:
    """The row's Table II task; a learned box net gets the image size and flow size of the data."""
    net = plain(cfg.box.net)
    accepts = inspect.signature(get_object(net["_target_"])).parameters
    if "image_size" in accepts:
        net["image_size"] = list(dm.data.image_size)
    if "flow_dim" in accepts:
        train = dm.sets["train"].windows
        net["flow_dim"] = train.flow_past.shape[-1] if dm.use_flow else 0
    prior = has_prior(cfg)
    task = build(
        cfg.box.task,
        "box.task",
        nested=False,
        box_net=net,
        ego_net=plain(cfg.ego.net) if prior else None,
        k=int(cfg.k),
        box_optimizer=plain(cfg.box.optimizer),
        box_lr_schedule=plain(cfg.box.lr_schedule),
        ego_optimizer=plain(cfg.ego.optimizer) if prior else None,
        ego_lr_schedule=plain(cfg.ego.lr_schedule) if prior else None,
        meta=meta_info,
    )
    if cfg.compile:
        compile_decoders(task.box, task.ego)
    return task


def train_windows(dm: WindowDataModule) -> Batch:
    return dm.sets["train"].windows


def _stage_kwargs(partial: Any, stage: str, attempt: int) -> dict[str, Any]:
    """Each logger writes to its own place per stage and attempt (nothing overwritten)."""
    params = inspect.signature(partial.func).parameters
    name = f"{stage}/attempt_{attempt}"
    if "run_name" in params:  # MLflow: a run per stage and attempt
        return {"run_name": name}
    if "id" in params and "name" in params:  # W&B: ids may not hold '/', it makes its own
        return {"name": name}
    if "version" in params:  # CSV, TensorBoard: a sub-folder per stage and attempt
        return {"version": name}
    return {}


def trainer(
    cfg: DictConfig,
    output_dir: Path,
    stage: str,
    epochs: int,
    monitor: str | None,
    attempt: int = 1,
) -> tuple[L.Trainer, Any]:
    """The Trainer of one stage; returns it and its checkpoint callback (or None). The stage's
    stream may validate every n-th epoch (``validate_every``); early stopping's ``patience``
    counts epochs, so it becomes patience / n validations."""
    options = OmegaConf.to_container(cfg.trainer, resolve=True)
    options["max_epochs"] = options.pop("max_epochs") or epochs
    every = validation_interval(cfg, stage_stream(stage), options["max_epochs"])
    options["check_val_every_n_epoch"] = every
    loggers = []
    for key, node in (cfg.logger or {}).items():
        partial = build(node, f"logger.{key}")
        loggers.append(partial(**_stage_kwargs(partial, stage, attempt)))
    callbacks: list[L.Callback] = [StepSeed(int(cfg.seed), stage)]
    checkpoint = None
    for key, node in (cfg.callbacks or {}).items():
        partial = build(node, f"callbacks.{key}")
        params = inspect.signature(partial.func).parameters
        if "logging_interval" in params and not loggers:
            continue  # the learning-rate monitor needs a logger
        kwargs: dict[str, Any] = {}
        if "dirpath" in params:
            if monitor is None:
                continue  # nothing trains in this stage: no checkpoint to keep
            kwargs["dirpath"] = str(output_dir / "checkpoints" / stage)
        if "monitor" in params:
            if monitor is None:
                continue
            kwargs["monitor"] = monitor
        if "patience" in params and "patience" in partial.keywords:
            kwargs["patience"] = patience_validations(partial.keywords["patience"], every)
        callback = partial(**kwargs)
        if "dirpath" in params:
            checkpoint = callback
        callbacks.append(callback)
    trainer_ = L.Trainer(
        **options,
        logger=loggers or False,
        callbacks=callbacks,
        use_distributed_sampler=False,  # our samplers shard by rank without padding
        default_root_dir=str(output_dir),
        enable_model_summary=False,
        enable_checkpointing=checkpoint is not None,
        plugins=[AtomicCheckpointIO()],
    )
    return trainer_, checkpoint
