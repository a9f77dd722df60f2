"""The LightningDataModule over the canonical windows: ego windows (Table I) or box windows
(Table II), each split turned into one ``Batch`` of tensors once, so a training batch is one
``index_select`` per field and no per-sample Python work runs in the training loop."""

from __future__ import annotations

import logging
from pathlib import Path

import lightning as L
import torch
from omegaconf import MISSING, DictConfig, OmegaConf
from torch.utils.data import DataLoader, Dataset

from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.data.batch import Batch
from nemo_lab.data.config import DataConfig, TrainBatches
from nemo_lab.data.loading import LoadedData, data_config, data_key, load_data, prepare_source
from nemo_lab.data.mirror import MirrorDraw, MirroredWindows
from nemo_lab.data.samplers import (
    EpochShuffle,
    SceneBatches,
    ShuffledSceneBatches,
    rank_and_world,
    scene_spans,
)
from nemo_lab.data.splits import SPLITS
from nemo_lab.data.unread import check_settings_read
from nemo_lab.data.windows import (
    BoxWindows,
    EgoWindows,
    WindowSpec,
    check_horizons,
    cut_box_windows,
    cut_ego_windows,
    is_whole_at_least,
)

log = logging.getLogger(__name__)


def agents_per_batch(agents: int, modes: int, rollouts: int) -> int:
    """At most ``agents`` per batch, fewer where their ``modes`` each would decode more than
    ``rollouts`` agent-modes at once (memory grows with both); 0 where not one agent fits."""
    return min(agents, rollouts // modes)


def check_data_values(cfg: DataConfig | DictConfig) -> None:
    """Refuse data settings no window cutter or batch can take, wherever windows are cut
    (training checks them before any data is read; ``eval``'s ``data.KEY=VALUE`` reach here)."""
    for key in ("batch_size", "eval_batch_size", "eval_rollouts", "ego_stride", "box_stride"):
        value = getattr(cfg, key)
        if not is_whole_at_least(value, 1):
            raise ConfigError(f"data.{key}", f"{value!r}", "a whole number >= 1")
    check_horizons(cfg.t_obs, cfg.t_pred, "data.")
    if not 0.0 <= cfg.mirror <= 1.0:
        raise ConfigError("data.mirror", f"{cfg.mirror!r}", "a probability in [0, 1]")
    for key in ("root", "cache_dir"):  # "" is the current folder, which nobody means
        value = _folder_setting(cfg, key)
        if value is not None and not value.strip():
            raise ConfigError(f"data.{key}", "empty", "a folder (or leave it to the default)")
    if str(cfg.source) != "synthetic" and _folder_setting(cfg, "root") is None:
        raise ConfigError("data.root", "not given", f"data.root=DIR: the {cfg.source} data")
    check_settings_read(cfg)
    cache = _folder_setting(cfg, "cache_dir")
    if cache is not None and Path(cache).expanduser().is_file():  # read-only caches serve
        raise DataError(cache, "data.cache_dir (paths.cache_dir)", "is a file", "a folder")


def _folder_setting(cfg: DataConfig | DictConfig, key: str) -> str | None:
    """``data.KEY`` as given; None where it is unset (null, or ``???`` still to be given)."""
    if isinstance(cfg, DictConfig) and OmegaConf.is_missing(cfg, key):
        return None
    value = cfg[key] if isinstance(cfg, DictConfig) else getattr(cfg, key)
    return None if value is None or value == MISSING else str(value)


def eval_batch_size(cfg: DataConfig | DictConfig, modes: int) -> int:
    """Agents per evaluation batch: ``eval_batch_size``, fewer where ``modes`` per agent would
    decode more than ``eval_rollouts`` agent-modes at once; more modes than that are refused."""
    agents = agents_per_batch(cfg.eval_batch_size, modes, cfg.eval_rollouts)
    if agents < 1:
        raise ConfigError(
            "data.eval_rollouts",
            f"{cfg.eval_rollouts} < the {modes} modes an evaluation decodes per agent",
            f">= {modes} (memory grows with it), or a smaller k",
        )
    return agents


class WindowSet(Dataset):
    """All windows of one split as one ``Batch``, fetched a whole batch of indices at a time."""

    def __init__(self, windows: Batch):
        windows.check()
        self.windows = windows

    def __len__(self) -> int:
        return len(self.windows)

    def __getitem__(self, index: int) -> Batch:
        return self.windows.select(torch.as_tensor([index]))

    def __getitems__(self, indices: list[int]) -> Batch:
        return self.windows.select(torch.as_tensor(indices, dtype=torch.long))


def _whole_batch(batch: Batch) -> Batch:
    return batch


def _odometry(windows: EgoWindows | BoxWindows, source: str) -> torch.Tensor:
    """The windows' ego odometry of ``source`` (``DataModule`` checked every video has it)."""
    return torch.as_tensor(windows.imu if source == "imu" else windows.orb, dtype=torch.float32)


def ego_batch(windows: EgoWindows, spec: WindowSpec, source: str) -> Batch:
    seq = _odometry(windows, source)
    return Batch(
        ego_past=seq[:, : spec.t_obs],
        ego_future=seq[:, spec.t_obs :],
        video=torch.as_tensor(windows.video),
    )


def box_batch(windows: BoxWindows, spec: WindowSpec, source: str | None, use_flow: bool) -> Batch:
    boxes = torch.as_tensor(windows.boxes, dtype=torch.float32)
    frames = int(windows.start_frame.max()) + 1 if len(windows) else 1
    batch = Batch(
        box_past=boxes[:, : spec.t_obs],
        box_future=boxes[:, spec.t_obs :],
        video=torch.as_tensor(windows.video),
        scene=torch.as_tensor(windows.video * frames + windows.start_frame),
    )
    if use_flow:
        flow = torch.as_tensor(windows.flow, dtype=torch.float32)
        batch.flow_past = flow[:, : spec.t_obs].flatten(2)  # (N, t_obs, 2 x grid x grid)
    if source is not None:
        seq = _odometry(windows, source)
        batch.ego_past, batch.ego_future = seq[:, : spec.t_obs], seq[:, spec.t_obs :]
    return batch


_LOADED: dict[str, LoadedData] = {}  # one read per process and data config (both stages')
_KEEP = 4


def load_data_cached(cfg: DataConfig) -> LoadedData:
    """``load_data`` once per process and config, keyed by the digest of every data setting."""
    key = data_key(cfg)
    if key not in _LOADED:
        if len(_LOADED) >= _KEEP:
            _LOADED.pop(next(iter(_LOADED)))
        _LOADED[key] = load_data(cfg)
    return _LOADED[key]


class WindowDataModule(L.LightningDataModule):
    """Ego windows (``task='ego'``) or box windows (``task='box'``) of the configured data."""

    def __init__(
        self,
        cfg: DataConfig | DictConfig,
        task: str,
        ego_source: str | None = "imu",
        use_flow: bool = True,
        seed: int = 0,
        batch_size: int | None = None,
        modes: int = 1,
        test_split: str = "test",
    ):
        """``batch_size``: the training batch (None: ``cfg.batch_size``; a stage may set its
        own, ``ego.batch_size`` / ``box.batch_size``); ``modes``: the most modes an evaluation
        pass decodes per agent (``eval_batch_size``); ``test_split``: what a test scores
        (``nemo-lab eval split=val``)."""
        super().__init__()
        if task not in ("ego", "box"):
            raise ValueError(f"task must be 'ego' or 'box', got {task!r}")
        cfg = data_config(cfg)
        check_data_values(cfg)
        self.cfg = cfg
        self.task = task
        self.ego_source = ego_source
        self.want_flow = use_flow
        self.seed = seed
        self.batch_size = cfg.batch_size if batch_size is None else batch_size
        self.eval_batch_size = eval_batch_size(cfg, modes)
        self.spec = WindowSpec(
            cfg.t_obs, cfg.t_pred, cfg.ego_stride if task == "ego" else cfg.box_stride
        )
        self.test_split = test_split
        self.data: LoadedData | None = None
        self.sets: dict[str, WindowSet] = {}

    @property
    def use_flow(self) -> bool:
        return self.want_flow and self.data is not None and self.data.has_flow

    def prepare_data(self) -> None:
        """Make what the source needs before it is read (the synthetic world, once)."""
        prepare_source(self.cfg)

    def setup(self, stage: str | None = None) -> None:
        """Cut every split's windows (once); under DDP (Lightning calls this in each process
        once the processes are joined) check that each process has work in the stage."""
        if not self.sets:
            self._cut_windows()
        reads = {"fit": ("train", "val"), "validate": ("val",), "test": (self.test_split,)}
        self._check_processes(reads.get(stage or "", ()))

    def _cut_windows(self) -> None:
        self.data = load_data_cached(self.cfg)
        recordings = self.data.recordings
        lacking = [r.video_id for r in recordings if r.ego_orb is None]
        if self.ego_source == "orb" and lacking:  # one such video had been "the data has none"
            raise DataError(
                self.data.description.get("root", "data"),
                "ego.odometry",
                f"orb, but {len(lacking)} of {len(recordings)} videos have no visual (ORB) "
                f"odometry ({', '.join(lacking[:5])}{', ...' if len(lacking) > 5 else ''})",
                "ego/odometry=imu, or ORB poses for every video",
            )
        for split in SPLITS:
            videos = self.data.splits[split]
            if not videos and self.cfg.split.test_all:  # an evaluation's data: test only
                continue
            if self.task == "ego":
                windows = ego_batch(
                    cut_ego_windows(self.data.recordings, videos, self.spec),
                    self.spec,
                    self.ego_source or "imu",
                )
            else:
                cut = cut_box_windows(self.data.recordings, videos, self.spec, self.use_flow)
                windows = box_batch(cut, self.spec, self.ego_source, self.use_flow)
            if len(windows) == 0:
                raise DataError(
                    self.data.description.get("root", "data"),
                    f"{split} split",
                    f"no {self.task} window of {self.spec.length} consecutive frames",
                    "tracks/videos at least t_obs + t_pred frames long",
                )
            self.sets[split] = WindowSet(windows)
        log.info("%s windows: %s", self.task, {k: len(v) for k, v in self.sets.items()})

    def _check_processes(self, splits: tuple[str, ...]) -> None:
        """Each DDP process needs at least one batch of every split its stage reads (they
        share the windows out without padding): Lightning refuses an empty loader in that
        process alone, and the other processes then fail on a closed connection."""
        world = rank_and_world()[1]
        if world < 2:
            return
        for split in splits:
            data = self.sets[split]
            if split == "train":
                shares, what = len(data), "windows"
                if self.cfg.train_batches == TrainBatches.scenes:
                    shares, what = -(-len(data) // self.batch_size), "batches of whole scenes"
            else:
                shares, what = len(scene_spans(len(data), data.windows.scene)), "scenes"
            if shares < world:
                raise ConfigError(
                    "trainer.devices",
                    f"{world} processes, but the {split} split has {shares} {self.task} "
                    f"{what}: a process would have none",
                    f"at most {shares} processes (trainer.devices x trainer.num_nodes)",
                )

    def loader(self, split: str, train: bool = False, sharded: bool = False) -> DataLoader:
        """The windows of ``split``: shuffled batches to train (of windows, or of whole scenes:
        ``data.train_batches``; under DDP this process's share), or every window once in order,
        by scene: all of them, or with ``sharded`` (Lightning's validation and test loops,
        whose metrics sync over the processes) this process's share."""
        data = self.sets[split]
        if train:
            return self._train_loader(data)
        batches = SceneBatches(len(data), self.eval_batch_size, data.windows.scene, sharded)
        return DataLoader(data, batch_sampler=batches, collate_fn=_whole_batch)

    def _train_loader(self, data: WindowSet) -> DataLoader:
        """Shuffled training batches, some windows seen in a mirror (``data.mirror``)."""
        scene, mirror = data.windows.scene, None
        if self.cfg.mirror > 0:
            source = (self.ego_source or "imu") if self.task == "ego" else self.ego_source
            spans = scene_spans(len(data), scene)
            mirror = MirrorDraw(spans, self.cfg.mirror, self.seed)
            data = MirroredWindows(data.windows, float(self.data.image_size[0]), source)
        if self.cfg.train_batches == TrainBatches.scenes:
            size = len(data.windows)
            batches = ShuffledSceneBatches(size, self.batch_size, scene, self.seed, mirror)
            return DataLoader(data, batch_sampler=batches, collate_fn=_whole_batch)
        return DataLoader(
            data,
            batch_size=self.batch_size,
            sampler=EpochShuffle(len(data.windows), self.seed, mirror),
            drop_last=False,
            collate_fn=_whole_batch,
        )

    def train_dataloader(self) -> DataLoader:
        return self.loader("train", True)

    def val_dataloader(self) -> DataLoader:
        return self.loader("val", sharded=True)

    def test_dataloader(self) -> DataLoader:
        return self.loader(self.test_split, sharded=True)
