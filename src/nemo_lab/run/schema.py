"""The structured schema of a run's config: Hydra checks keys and types against it at compose
time. Nodes that build objects (``net``, ``optimizer``, ``lr_schedule``, loggers, callbacks)
carry a ``_target_`` and are checked against their target's signature at start-up
(``run.checks``), before any data is read; values (positive epochs, ...) are checked there too.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from hydra.core.config_store import ConfigStore
from hydra.core.hydra_config import HydraConfig
from omegaconf import MISSING, OmegaConf

from nemo_lab.core.runfolder import PACKAGE_DIR
from nemo_lab.data.config import DataConfig
from nemo_lab.models.fol import BoxInputs


class Stream(StrEnum):
    none = "none"
    const_vel = "const_vel"
    kalman = "kalman"  # fitted baselines (models/fitted.py): no gradient training
    ridge = "ridge"
    rnn = "rnn"


class Odometry(StrEnum):
    imu = "imu"
    orb = "orb"


class Prior(StrEnum):
    none = "none"
    ego = "ego"


@dataclass
class OdometryConfig:
    """``ego/odometry``: which odometry the ego stream reads and how many numbers a step has."""

    source: Odometry = Odometry.imu
    dim: int = 2


@dataclass
class EgoConfig:
    """The ego-motion stream: Table I rows, and the prior of Table II rows."""

    stream: Stream = Stream.none
    odometry: OdometryConfig = field(default_factory=OdometryConfig)
    net: Any = None  # a _target_ config (models/); None when the row has no ego stream
    optimizer: Any = None  # a _partial_ torch.optim config
    lr_schedule: Any = None  # a per-epoch learning-rate factor (lit/schedules.py)
    epochs: int = 1  # the ego stage's epochs (Table I rows; stage 1 of Table II rows)
    batch_size: int | None = None  # the stage's training batch (None: data.batch_size)
    validate_every: int | None = None  # epochs (None: trainer.check_val_every_n_epoch)
    patience: int | None = None  # early stopping's, in epochs (None: the callback's patience)
    size: Any = None  # embed_dim, hidden_dim of a learned stream: the one key of each size
    spread_gradient: float = 1.0  # a Gaussian head's spreads: the share of their gradient into
    spread_hidden: int = 0  # the decoder state, and their own MLP's width (models/decoder.py;
    # the Decoder's defaults, the shared head; conf/{ego,box}/rnn.yaml set the chosen ones)
    task: Any = None  # the LightningModule's _target_ config and its own options


@dataclass
class BoxConfig:
    """The future-object-localisation stream (Table II rows)."""

    stream: Stream = Stream.none
    prior: Prior = Prior.none
    flow: bool = True  # use ROI-pooled flow when the data has it
    inputs: BoxInputs = BoxInputs.absolute  # a learned stream's input encoding (BoxInputs)
    mean_loss: str = "nll"  # what fits a learned Gaussian stream's means (nll | mse)
    net: Any = None
    optimizer: Any = None
    lr_schedule: Any = None
    epochs: int = 1  # the box stage's epochs (joint with the ego stream when it has a prior)
    batch_size: int | None = None  # the stage's training batch (None: data.batch_size)
    validate_every: int | None = None  # epochs (None: trainer.check_val_every_n_epoch)
    patience: int | None = None  # as EgoConfig's
    size: Any = None
    spread_gradient: float = 1.0  # as EgoConfig's
    spread_hidden: int = 0
    prior_spread: bool = False  # row rnn_ae: the ego forecast's spread beside its prior
    task: Any = None


@dataclass
class SamplerConfig:
    """``sampler``: how Gaussian heads draw their K modes (models/decoder.py, conf/sampler/)."""

    kind: str = "per_mode"  # per_mode | per_step | scheduled
    teacher: list[float] | None = None  # scheduled sampling: truth probability, start and end
    mean_first: bool = False  # per_mode: in evaluation mode 0 is the mean path (eps = 0)
    masks: int | None = None  # MC dropout: masks an agent's K modes share (null: one each)
    draws: bool = True  # false: each mode its mean path (MC dropout rows: masks only)
    predictive_first: bool = False  # mode 0's guess: Eq. 4's mean of the K modes


@dataclass
class TrainerConfig:
    """Passed to ``lightning.Trainer`` for every stage (each stage sets its own max_epochs)."""

    accelerator: str = "cpu"
    devices: Any = 1
    strategy: str = "auto"
    num_nodes: int = 1
    precision: str = "32-true"
    deterministic: bool = True
    gradient_clip_val: float | None = 1.0
    log_every_n_steps: int = 25
    enable_progress_bar: bool = True
    num_sanity_val_steps: int = 0
    max_epochs: int | None = None  # when set, every stage trains this many epochs instead
    max_steps: int = -1
    max_time: str | None = None
    fast_dev_run: Any = False
    overfit_batches: float = 0.0
    limit_train_batches: Any = 1.0
    limit_val_batches: Any = 1.0
    limit_test_batches: Any = 1.0
    check_val_every_n_epoch: int = 1
    accumulate_grad_batches: int = 1
    profiler: str | None = None
    detect_anomaly: bool = False
    benchmark: bool | None = None


@dataclass
class PathsConfig:
    root_dir: str = MISSING  # the project's folder: a source checkout's root, else the cwd
    log_dir: str = MISSING  # where run folders go
    cache_dir: str = MISSING  # generated datasets and flow caches
    output_dir: str | None = None  # this run's folder (set by the entry point)
    stage_dir: str | None = None  # a multirun's shared stages (None: SWEEP_DIR/stages/)


@dataclass
class TrainConfig:
    task_name: str = "train"  # train.yaml: the experiment's name
    tags: list[str] = field(default_factory=list)
    seed: int = 0
    k: int = 10
    ckpt_path: str | None = None
    threads: int = 1
    compile: bool = False  # torch.compile the decoders (float rounding may differ from eager)
    figures: bool = True
    reuse_stages: bool = True  # a multirun trains an ego stage that rows share once
    debug: str | None = None  # set by conf/debug/*: the report refuses such runs
    data: DataConfig = field(default_factory=DataConfig)
    ego: EgoConfig = field(default_factory=EgoConfig)
    box: BoxConfig = field(default_factory=BoxConfig)
    sampler: SamplerConfig = field(default_factory=SamplerConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    logger: Any = None  # name -> _partial_ Lightning logger config
    callbacks: Any = None  # name -> _partial_ Lightning callback config
    paths: PathsConfig = field(default_factory=PathsConfig)


@dataclass
class EvalConfig:
    """``nemo-lab eval``: which checkpoint, with which K, on which split and data."""

    task_name: str = "eval"
    ckpt: str = MISSING
    k: int | None = None
    masks: int | None = None  # null: the checkpoint's
    draws: bool | None = None  # null: the checkpoint's
    predictive_first: bool | None = None  # null: the checkpoint's
    split: str = "test"
    prior: str = "model"  # what conditions a prior row's box stream: model | true | constant
    seed: int | None = None  # the seed of the test draws; null: the training run's seed
    threads: int = 0
    data: DataConfig | None = None
    # ``data.KEY=VALUE`` without ``data=NAME``: changes to the checkpoint's own data config
    # (``nemo-lab eval`` moves them here; Hydra has no data node to change in that case)
    data_changes: dict[str, Any] = field(default_factory=dict)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    paths: PathsConfig = field(default_factory=PathsConfig)


def project_root() -> str:
    """A source checkout's root (the folder with pyproject.toml above ``src/``), else the cwd:
    outputs and the default data paths do not depend on where a command is started."""
    checkout = PACKAGE_DIR.parent.parent
    if PACKAGE_DIR.parent.name == "src" and (checkout / "pyproject.toml").is_file():
        return str(checkout)
    return os.getcwd()


def experiment_name(*, _root_: Any) -> str:
    """The chosen experiment's name as a run folder's (``ego/rnn`` -> ``ego_rnn``), "train"
    without one or outside a Hydra run (a config composed by a test). Read from the config's
    own ``hydra`` node where it has one: the folder checks resolve ``hydra.run.dir`` before
    Hydra sets its global config, and had read "train" there (an empty ``outputs/train/<time>``
    made, and the wrong folder checked)."""
    choices = OmegaConf.select(_root_, "hydra.runtime.choices", default=None)
    if choices is None and HydraConfig.initialized():
        choices = HydraConfig.get().runtime.choices
    choice = (choices or {}).get("experiment")
    return str(choice).replace("/", "_") if choice else "train"


def environment(name: str, default: Any) -> Any:
    """``${nemo_lab.env:NAME,DEFAULT}``: the variable, or ``default`` when it is unset or set to
    nothing (as XDG's variables are read: ``NEMO_LAB_CACHE=`` had put caches in the cwd)."""
    return os.environ.get(name) or default


def register_configs() -> None:
    """The schema and the ``${nemo_lab.root:}``, ``${nemo_lab.experiment:}`` and
    ``${nemo_lab.env:NAME,DEFAULT}`` resolvers, before Hydra composes anything."""
    ConfigStore.instance().store(name="train_schema", node=TrainConfig)
    ConfigStore.instance().store(name="eval_schema", node=EvalConfig)
    if not OmegaConf.has_resolver("nemo_lab.root"):
        OmegaConf.register_new_resolver("nemo_lab.root", project_root)
    if not OmegaConf.has_resolver("nemo_lab.experiment"):
        OmegaConf.register_new_resolver("nemo_lab.experiment", experiment_name)
    if not OmegaConf.has_resolver("nemo_lab.env"):
        OmegaConf.register_new_resolver("nemo_lab.env", environment)
