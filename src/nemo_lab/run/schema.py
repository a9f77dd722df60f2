"""Structured config schemas: Hydra validates every run's config against these at compose time,
so a misspelled key or a wrong type fails before any data is loaded or any training starts."""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from hydra.core.config_store import ConfigStore
from omegaconf import MISSING

from nemo_lab.data.sources.hevi import HeviConfig
from nemo_lab.data.sources.kitti import KittiConfig
from nemo_lab.data.synthetic.config import WorldConfig


class DataSource(StrEnum):
    synthetic = "synthetic"
    folder = "folder"
    kitti = "kitti"
    hevi = "hevi"


class Stream(StrEnum):
    none = "none"
    const_vel = "const_vel"
    rnn = "rnn"


class Uncertainty(StrEnum):
    none = "none"
    aleatoric = "aleatoric"
    epistemic = "epistemic"
    both = "both"

    @property
    def has_aleatoric(self) -> bool:
        return self in (Uncertainty.aleatoric, Uncertainty.both)

    @property
    def has_epistemic(self) -> bool:
        return self in (Uncertainty.epistemic, Uncertainty.both)


class Odometry(StrEnum):
    imu = "imu"
    orb = "orb"


class Prior(StrEnum):
    none = "none"
    ego = "ego"


class BadTrackPolicy(StrEnum):
    error = "error"
    drop = "drop"


@dataclass
class SplitConfig:
    """Split by video (never by window), seeded: fractions of videos for validation and test."""

    val_fraction: float = 0.15
    test_fraction: float = 0.15
    seed: int = 0


@dataclass
class SequencesConfig:
    """Explicit splits by sequence number (real data); ``test: null`` means test = val."""

    train: list[int] = field(default_factory=list)
    val: list[int] = field(default_factory=list)
    test: list[int] | None = None


@dataclass
class DataConfig:
    source: DataSource = DataSource.synthetic
    root: str | None = None
    cache_dir: str = MISSING
    t_obs: int = 10
    t_pred: int = 20
    ego_stride: int = 1
    box_stride: int = 1
    batch_size: int = 32
    eval_batch_size: int = 512
    bad_tracks: BadTrackPolicy = BadTrackPolicy.error
    split: SplitConfig = field(default_factory=SplitConfig)
    sequences: SequencesConfig | None = None
    synthetic: WorldConfig = field(default_factory=WorldConfig)
    kitti: KittiConfig = field(default_factory=KittiConfig)
    hevi: HeviConfig = field(default_factory=HeviConfig)


@dataclass
class EgoConfig:
    """The ego-motion stream: Table I rows, and the prior of Table II rows."""

    stream: Stream = Stream.none
    uncertainty: Uncertainty = Uncertainty.none
    source: Odometry = Odometry.imu
    embed_dim: int = 32
    hidden_dim: int = 64
    dropout: float = 0.2
    lr: float = 1e-3
    lr_step_epochs: int = 20
    lr_gamma: float = 0.5
    epochs: int = 10  # the ego stream's own training: Table I rows, stage 1 of Table II rows
    teacher_forcing: bool = False  # Gaussian head: feed the true previous step while training


@dataclass
class BoxConfig:
    """The future-object-localisation stream (Table II rows)."""

    stream: Stream = Stream.none
    uncertainty: Uncertainty = Uncertainty.none
    prior: Prior = Prior.none
    flow: bool = True
    scaling: bool = False
    embed_dim: int = 32
    hidden_dim: int = 64
    dropout: float = 0.2
    lr: float = 1e-3
    lr_step_epochs: int = 20
    lr_gamma: float = 0.2
    ego_loss_weight: float = 0.2
    box_loss_weight: float = 1.0
    teacher_forcing: bool = False  # Gaussian head: feed the true previous offset while training


@dataclass
class TrainerConfig:
    """Passed to ``lightning.Trainer``; ``max_epochs`` is the main stage (ego task or joint)."""

    accelerator: str = "cpu"
    devices: Any = 1
    strategy: str = "auto"
    num_nodes: int = 1
    precision: str = "32-true"
    max_epochs: int = 10  # the box stage (joint with the ego stream when it has a prior)
    deterministic: bool = True
    gradient_clip_val: float | None = 1.0
    log_every_n_steps: int = 25
    enable_progress_bar: bool = True
    limit_train_batches: float = 1.0
    limit_val_batches: float = 1.0
    limit_test_batches: float = 1.0
    num_sanity_val_steps: int = 0


@dataclass
class LoggerConfig:
    csv: bool = True
    tensorboard: bool = True


@dataclass
class PathsConfig:
    cache_dir: str = MISSING
    output_dir: str | None = None


@dataclass
class TrainConfig:
    task_name: str = "train"
    seed: int = 0
    k: int = 10
    ckpt_path: str | None = None
    threads: int = 0
    figures: bool = True
    data: DataConfig = field(default_factory=DataConfig)
    ego: EgoConfig = field(default_factory=EgoConfig)
    box: BoxConfig = field(default_factory=BoxConfig)
    trainer: TrainerConfig = field(default_factory=TrainerConfig)
    logger: LoggerConfig = field(default_factory=LoggerConfig)
    paths: PathsConfig = field(default_factory=PathsConfig)


def register_configs() -> None:
    ConfigStore.instance().store(name="train_schema", node=TrainConfig)
