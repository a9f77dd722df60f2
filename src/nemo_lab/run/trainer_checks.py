"""Start-up checks of what a stage hands to Lightning: the Trainer's settings, the callbacks and
loggers (each stage builds them, ``run/build.py trainer``), before any data is read."""

from __future__ import annotations

import os

from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.cpus import available_cpus
from nemo_lab.core.errors import ConfigError
from nemo_lab.run.build import STAGE_TRAINER_ARGUMENTS, stage_needs
from nemo_lab.run.schema import TrainerConfig

# What the stage's checkpoint callback (``_stage_`` takes ``dirpath``) must do for the stage to
# restore its best validated weights and a killed run to resume: each key's value must be one of
# these (a missing key is None: Lightning's default, allowed where it does the duty).
CHECKPOINT_DUTIES = {
    "save_top_k": ((None, 1, -1), "1 or -1: the best kept (0 kept none: the last weights)"),
    "save_last": ((True,), "true: last.ckpt, what a killed run resumes from"),
    "every_n_epochs": ((None, 1), "1: a candidate at every validation"),
    "every_n_train_steps": ((None, 0), "null: candidates at validations only"),
    "train_time_interval": ((None,), "null: candidates at validations only"),
    "save_on_train_epoch_end": ((None, False), "null: saved after the epoch's validation"),
}


def check_callbacks(cfg: DictConfig) -> None:
    """A callback that watches the stage's score (``_stage_`` takes ``monitor``) minimises it,
    a validation ADE (``mode: max`` would keep the worst checkpoint, or stop on improvement);
    one that takes the stage's ``patience`` waits a whole number of epochs >= 1; the checkpoint
    callback keeps what the stage restores and resumes from (``CHECKPOINT_DUTIES``); and no
    callback or logger is given what the stage supplies (its folder, score, run name: the
    stage's value had replaced the given one without a word)."""
    for group in ("callbacks", "logger"):
        for key, node in (cfg.get(group) or {}).items():
            node, needs = stage_needs(node, f"{group}.{key}")
            given = sorted(set(needs) & set(node) - {"patience"})  # its patience: read, in epochs
            if given:
                raise ConfigError(
                    f"{group}.{key}.{given[0]}",
                    "given, but each stage supplies it",
                    f"no {given[0]} (its _stage_ list names what the stage supplies)",
                )
            if group == "callbacks":
                _callback_duties(key, node, needs)


def _callback_duties(key: str, node: dict, needs: list[str]) -> None:
    for duty, (allowed, expected) in CHECKPOINT_DUTIES.items() if "dirpath" in needs else ():
        value = node.get(duty)
        if not any(value is a or (type(value) is type(a) and value == a) for a in allowed):
            raise ConfigError(f"callbacks.{key}.{duty}", f"{value!r}", expected)
    mode = node.get("mode")
    if "monitor" in needs and mode is not None and mode != "min":
        raise ConfigError(
            f"callbacks.{key}.mode", f"{mode!r}", "'min' (the score watched is an ADE)"
        )
    patience = node.get("patience") if "patience" in needs else None
    whole = isinstance(patience, int) and not isinstance(patience, bool)
    if patience is not None and not (whole and patience >= 1):
        raise ConfigError(f"callbacks.{key}.patience", f"{patience!r}", "whole epochs >= 1")


def check_trainer(trainer: DictConfig) -> None:
    """The trainer settings, before any data is read or folder made. A GPU trainer on a machine
    without one, or more GPUs than there are, are named; then Lightning checks every setting
    itself (its errors had come as tracebacks after the data was read), a Trainer argument every
    stage sets itself is refused with the way to ask for it (``STAGE_TRAINER_ARGUMENTS``), and
    two settings Lightning accepts are refused: more CPU processes than the cores this process
    may use (each holds a model and the data: ``devices=99`` on 2 cores started 99 processes),
    and nodes no cluster environment starts (Lightning's rendezvous waits for them until
    killed)."""
    import lightning as L
    import torch
    from lightning.fabric.plugins.environments import LightningEnvironment
    from lightning.fabric.utilities.exceptions import MisconfigurationException
    from lightning.pytorch.accelerators import CPUAccelerator

    for key in trainer:
        if key in STAGE_TRAINER_ARGUMENTS:
            raise ConfigError(
                f"trainer.{key}",
                "given, but every stage sets it itself (run/build.py trainer)",
                STAGE_TRAINER_ARGUMENTS[key],
            )
    accelerator = str(trainer.get("accelerator", "cpu"))
    if accelerator in ("gpu", "cuda"):
        count = torch.cuda.device_count() if torch.cuda.is_available() else 0
        if count == 0:
            raise ConfigError(
                "trainer.accelerator",
                f"{accelerator}, but this machine has no CUDA device",
                "trainer=cpu (or a machine with a GPU and a CUDA build of torch)",
            )
        devices = trainer.get("devices", 1)
        if isinstance(devices, int) and devices > count:
            raise ConfigError("trainer.devices", f"{devices}, this machine has {count} GPU(s)")
    elif accelerator == "mps" and not torch.backends.mps.is_available():
        raise ConfigError("trainer.accelerator", "mps, but this machine has no MPS device")
    options = OmegaConf.to_container(trainer, resolve=True)
    try:
        probe = L.Trainer(**options, logger=False, enable_checkpointing=False)
    except (MisconfigurationException, ImportError, TypeError, ValueError) as err:
        reason = (str(err).strip().splitlines() or [type(err).__name__])[0][:300]
        raise ConfigError("trainer", f"Lightning refuses it: {reason}") from None
    cpus = available_cpus()
    if isinstance(probe.accelerator, CPUAccelerator) and probe.num_devices > cpus:
        raise ConfigError(
            "trainer.devices",
            f"{probe.num_devices} CPU processes, but this process may use {cpus} CPUs",
            f"at most {cpus}",
        )
    told = "MASTER_ADDR" in os.environ and bool({"NODE_RANK", "GROUP_RANK"} & os.environ.keys())
    environment = getattr(probe.strategy, "cluster_environment", None)
    if probe.num_nodes > 1 and isinstance(environment, LightningEnvironment) and not told:
        raise ConfigError(
            "trainer.num_nodes",
            f"{probe.num_nodes}, but nothing says where the other nodes are (Lightning would "
            "wait for them until killed)",
            "1, or every node started with MASTER_ADDR, MASTER_PORT and NODE_RANK set (or "
            "under SLURM or torchrun)",
        )


# What an evaluation's Trainer never does (it trains and validates nothing) and what would
# score part of the split (one batch, or a limit) as if it were all of it.
NOT_IN_AN_EVALUATION = (
    "max_epochs",
    "max_steps",
    "max_time",
    "gradient_clip_val",
    "accumulate_grad_batches",
    "overfit_batches",
    "limit_train_batches",
    "limit_val_batches",
    "check_val_every_n_epoch",
    "num_sanity_val_steps",
    "fast_dev_run",
    "limit_test_batches",
)


def check_eval_trainer(trainer: DictConfig) -> None:
    """``check_trainer``, and none of ``NOT_IN_AN_EVALUATION`` off its default: a training
    setting had been taken and done nothing, and ``limit_test_batches=1`` scored one batch."""
    defaults = TrainerConfig()
    for key in NOT_IN_AN_EVALUATION:
        value = trainer.get(key)
        batches = key.startswith("limit_") and isinstance(value, int)  # 1 is a batch, 1.0 all
        if value != getattr(defaults, key) or batches:
            raise ConfigError(
                f"trainer.{key}",
                f"{value!r}, but an evaluation trains nothing and scores the whole split",
                f"no trainer.{key}",
            )
    check_trainer(trainer)
