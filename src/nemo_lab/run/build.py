"""Config -> objects, in one place: data modules, tasks (whose nets, optimisers and schedules
are ``_target_`` configs, completed here with what only the data knows), and each stage's
Trainer with its loggers and callbacks. Training, evaluation, the benchmark and the tests all
build through these functions, so every path makes the same objects from the same config."""

from __future__ import annotations

import inspect
import math
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Any

import lightning as L
from hydra.utils import get_object
from lightning.fabric.utilities.exceptions import MisconfigurationException
from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.errors import ConfigError
from nemo_lab.core.instantiate import build, plain
from nemo_lab.data.batch import Batch
from nemo_lab.data.datamodule import WindowDataModule
from nemo_lab.data.loading import LoadedData
from nemo_lab.lit.common import StepSeed, compile_decoders, progress_bar
from nemo_lab.lit.task import CURVE_MAX_K, ForecastTask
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


def stage_patience(cfg: DictConfig, stream: str, callback: Any) -> int:
    """Early stopping's patience in epochs for ``stream``'s stage: the stream's own
    ``patience``, else the ``callback`` config's."""
    own = cfg[stream].get("patience")
    return int(callback.get("patience", 1) if own is None else own)


def earliest_epochs(cfg: DictConfig, stream: str) -> int:
    """The fewest epochs ``stream``'s stage can train (its score never NaN): all of them, or,
    where a callback stops on patience, a first validation never bettered and ``patience``
    more validations (at least ``trainer.min_epochs``). ``stage_epochs`` is the most."""
    epochs = stage_epochs(cfg, stream)
    every = validation_interval(cfg, stream)
    fewest = epochs
    for node in (cfg.callbacks or {}).values():
        if "patience" in (node.get("_stage_") or []):
            waits = patience_validations(stage_patience(cfg, stream, node), every)
            fewest = min(fewest, every * (1 + waits))
    return max(fewest, min(epochs, int(cfg.trainer.get("min_epochs") or 0)))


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
    dm.prepare_data()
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
        "splits": data.description.get("splits"),  # the video ids it trained, validated, tested on
    }


def task(cfg: DictConfig, stream: str, dm: WindowDataModule, meta_info: dict) -> ForecastTask:
    """The row's task of ``stream``: its nets completed with what only the data knows (the
    image size, the flow width), optimisers and schedules from the config."""
    if stream == "ego":
        built = build(
            cfg.ego.task,
            "ego.task",
            nested=False,
            net=net_config(cfg, "ego"),
            k=int(cfg.k),
            dt=float(dm.data.dt),
            odometry=str(cfg.ego.odometry.source),
            optimizer=plain(cfg.ego.optimizer),
            lr_schedule=plain(cfg.ego.lr_schedule),
            meta=meta_info,
        )
    else:
        built = _box_task(cfg, dm, meta_info)
    if cfg.compile:
        compile_decoders(*built.nets().values())
    return built


def net_config(cfg: DictConfig, stream: str) -> dict[str, Any]:
    """A stream's net config with the sizes of ``<stream>.size`` (the one key of each size) for
    a net that takes them."""
    net = plain(cfg[stream].net)
    accepts = inspect.signature(get_object(net["_target_"])).parameters
    for key, value in (plain(cfg[stream].size) or {}).items():
        if key in accepts:
            net[key] = value
    return net


def _box_task(cfg: DictConfig, dm: WindowDataModule, meta_info: dict) -> ForecastTask:
    net = net_config(cfg, "box")
    accepts = inspect.signature(get_object(net["_target_"])).parameters
    if "image_size" in accepts:
        net["image_size"] = list(dm.data.image_size)
    if "flow_dim" in accepts:
        train = dm.sets["train"].windows
        net["flow_dim"] = train.flow_past.shape[-1] if dm.use_flow else 0
    prior = has_prior(cfg)
    return build(
        cfg.box.task,
        "box.task",
        nested=False,
        box_net=net,
        ego_net=net_config(cfg, "ego") if prior else None,
        k=int(cfg.k),
        box_optimizer=plain(cfg.box.optimizer),
        box_lr_schedule=plain(cfg.box.lr_schedule),
        ego_optimizer=plain(cfg.ego.optimizer) if prior else None,
        ego_lr_schedule=plain(cfg.ego.lr_schedule) if prior else None,
        meta=meta_info,
    )


@contextmanager
def lightning_settings() -> Iterator[None]:
    """Lightning's refusal of a trainer setting, which it can only judge once it sees the data
    (a fraction of the test batches that is under one batch), as one line naming ``trainer``
    instead of a traceback."""
    try:
        yield
    except MisconfigurationException as err:
        raise ConfigError("trainer", str(err).splitlines()[0]) from None


def train_windows(dm: WindowDataModule) -> Batch:
    return dm.sets["train"].windows


# What a stage supplies to the loggers and callbacks that ask for it in their config
# (``_stage_: [...]``): their own arguments, or "logger" (kept only with a logger to write to).
STAGE_ARGUMENTS = ("version", "run_name", "name", "dirpath", "monitor", "patience", "logger")


def stage_needs(node: Any, key: str) -> tuple[Any, list[str]]:
    """A logger's or callback's config without its ``_stage_`` list, and that list."""
    node = dict(plain(node))
    needs = list(node.pop("_stage_", None) or [])
    unknown = [n for n in needs if n not in STAGE_ARGUMENTS]
    if unknown:
        raise ConfigError(f"{key}._stage_", f"{unknown}", "some of " + ", ".join(STAGE_ARGUMENTS))
    return node, needs


# Trainer arguments every stage sets itself (``trainer`` below), each with the way to ask for
# what it does; given as ``+trainer.KEY`` one had been a TypeError (two values for one argument)
# after the data was read, and ``val_check_interval`` validated inside an epoch, where the
# stage's checkpoints, ``validate_every``, early stopping's patience and ``replay`` count epochs.
STAGE_TRAINER_ARGUMENTS = {
    "logger": "logger=NAME (conf/logger/)",
    "callbacks": "callbacks=NAME (conf/callbacks/)",
    "enable_checkpointing": "callbacks=NAME (conf/callbacks/: the model_checkpoint part)",
    "default_root_dir": "hydra.run.dir=DIR (the run folder)",
    "plugins": "nothing: a stage writes its checkpoints whole (AtomicCheckpointIO)",
    "use_distributed_sampler": "nothing: the data modules shard by rank",
    "enable_model_summary": "nothing",
    "val_check_interval": "ego.validate_every / box.validate_every (whole epochs)",
}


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
    (the stream's own, else the callback's) counts epochs, so it becomes patience / n
    validations."""
    options = OmegaConf.to_container(cfg.trainer, resolve=True)
    options["max_epochs"] = options.pop("max_epochs") or epochs
    stream = stage_stream(stage)
    every = validation_interval(cfg, stream, options["max_epochs"])
    options["check_val_every_n_epoch"] = every
    name = f"{stage}/attempt_{attempt}"  # each logger writes per stage and attempt
    loggers = []
    for key, node in (cfg.logger or {}).items():
        node, needs = stage_needs(node, f"logger.{key}")
        loggers.append(build(node, f"logger.{key}")(**{arg: name for arg in needs}))
    callbacks: list[L.Callback] = [StepSeed(int(cfg.seed), stage)]
    if options.get("enable_progress_bar", True):
        callbacks.append(progress_bar())
    checkpoint = None
    for key, node in (cfg.callbacks or {}).items():
        node, needs = stage_needs(node, f"callbacks.{key}")
        if ("logger" in needs and not loggers) or (monitor is None and "monitor" in needs):
            continue  # no logger to write to; nothing trains in this stage (no score to watch)
        partial = build(node, f"callbacks.{key}")
        supplied = {
            "dirpath": str(output_dir / "checkpoints" / stage),
            "monitor": monitor,
            "patience": patience_validations(stage_patience(cfg, stream, node), every),
        }
        callback = partial(**{arg: supplied[arg] for arg in needs if arg in supplied})
        if "dirpath" in needs:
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
        val_check_interval=1.0,  # at the end of each validated epoch: whole epochs
        plugins=[AtomicCheckpointIO()],
    )
    return trainer_, checkpoint
