"""The ``data`` node of every config: which source, how windows are cut, how it is split.

Structured (dataclasses), so Hydra checks types and keys at compose time; the data layer reads
these fields and nothing else.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

from omegaconf import MISSING

from nemo_lab.data.sources.hevi import HeviConfig
from nemo_lab.data.sources.kitti import KittiConfig
from nemo_lab.data.synthetic.config import WorldConfig


class DataSource(StrEnum):
    synthetic = "synthetic"
    folder = "folder"
    kitti = "kitti"
    hevi = "hevi"


class BadTrackPolicy(StrEnum):
    error = "error"
    drop = "drop"


class TrainBatches(StrEnum):
    """What a training batch is made of: windows drawn independently, or whole scenes (the
    agents of one frame, which share one ego past: the joint stage decodes it once)."""

    windows = "windows"
    scenes = "scenes"


@dataclass
class SplitConfig:
    """Split by video (never by window), seeded: fractions of videos for validation and test,
    each in (0, 1) (every split holds at least one video; ``data/splits.check_split``).
    ``held_out``: a text of video ids (the synthetic world's manoeuvre, ``left``); the videos
    whose id holds it are the whole test split, out of distribution (nothing like them trains
    or validates), the others are split into train and validation by ``val_fraction``.
    ``test_all``: every video is the test split, whatever the other split settings: to score a
    model (``nemo-lab eval``) on data it never saw, one video or many; training refuses it."""

    val_fraction: float = 0.15
    test_fraction: float = 0.15
    seed: int = 0
    held_out: str | None = None
    test_all: bool = False


@dataclass
class SequencesConfig:
    """Explicit splits by sequence (real data): each a number or its file's name, ``3`` or
    ``'0003'``; the three must be disjoint."""

    train: list[int | str] = field(default_factory=list)
    val: list[int | str] = field(default_factory=list)
    test: list[int | str] = field(default_factory=list)


@dataclass
class FoldsConfig:
    """Sequence-level cross-validation: ``count`` folds balanced by box windows, dealt over the
    sequences that are not ``dev``; fold ``index`` tests on its own sequences, validates on the
    next fold's, trains on the rest and on ``dev``. ``dev``: the development sequences, where
    every default is chosen, never a test or validation sequence of a fold; ``index: dev`` is
    the development split (validate and test on ``dev``, train on the others)."""

    count: int = 4
    index: int | str = 0
    dev: list[int | str] = field(default_factory=list)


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
    train_batches: TrainBatches = TrainBatches.windows
    # The probability that a training window (each scene's alike) is seen left-right mirrored
    # in an epoch (``data.mirror``: augmentation; 0: never).
    mirror: float = 0.0
    eval_batch_size: int = 512
    # The most agent-modes one evaluation batch decodes at once: a larger K takes fewer agents
    # per batch (memory grows with agents x modes), a K beyond it is refused.
    eval_rollouts: int = 16384
    bad_tracks: BadTrackPolicy = BadTrackPolicy.error
    split: SplitConfig = field(default_factory=SplitConfig)
    # Optional splits (checked when used; typed Any so a whole node can be given on the command
    # line, e.g. data.sequences={train:[0,1],val:[2],test:[3]} or data.folds={count:5,index:0}):
    sequences: Any = None  # SequencesConfig fields
    folds: Any = None  # FoldsConfig fields
    synthetic: WorldConfig = field(default_factory=WorldConfig)
    kitti: KittiConfig = field(default_factory=KittiConfig)
    hevi: HeviConfig = field(default_factory=HeviConfig)
