"""From a data config to recordings and a split: the one place that knows every source."""

from __future__ import annotations

import hashlib
import json
import logging
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.data.config import FoldsConfig, SequencesConfig
from nemo_lab.data.recording import Recording, all_have_flow
from nemo_lab.data.sources.store import read_dataset
from nemo_lab.data.splits import split_by_numbers, split_folds, split_videos
from nemo_lab.data.synthetic.config import CameraConfig, WorldConfig
from nemo_lab.data.synthetic.generate import write_world
from nemo_lab.data.windows import WindowSpec, cut_box_windows

log = logging.getLogger(__name__)


@dataclass(frozen=True)
class LoadedData:
    """Recordings of one source with their split by video and what describes them."""

    recordings: tuple[Recording, ...]
    splits: dict[str, list[int]]
    image_size: tuple[int, int]
    dt: float
    has_flow: bool
    description: dict[str, Any]


def world_config(cfg: DictConfig) -> WorldConfig:
    """The synthetic world's settings as the generator's own dataclass."""
    raw = OmegaConf.to_container(cfg.synthetic, resolve=True)
    camera = CameraConfig(**raw.pop("camera"))
    return WorldConfig(**raw, camera=camera)


def synthetic_root(cfg: DictConfig) -> Path:
    """Cache folder of the synthetic world for these settings (generated there on first use)."""
    world = OmegaConf.to_container(cfg.synthetic, resolve=True)
    key = hashlib.sha256(json.dumps(world, sort_keys=True).encode()).hexdigest()[:12]
    return Path(cfg.cache_dir).expanduser().resolve() / f"synthetic-{key}"


def _ensure_synthetic(cfg: DictConfig) -> Path:
    root = synthetic_root(cfg)
    if not (root / "manifest.json").is_file():
        log.info("generating the synthetic world into %s", root)
        write_world(world_config(cfg), root)
    return root


def _settings(cls: type, node: Any, key: str) -> Any:
    """A split node as its settings dataclass: an unknown or missing key is named."""
    try:
        return cls(**OmegaConf.to_container(node, resolve=True))
    except (TypeError, ValueError) as err:
        raise ConfigError(key, f"{OmegaConf.to_container(node)} ({err})", str(cls.__doc__)) from err


def _number(video_id: str) -> int | None:
    return int(video_id) if video_id.isdigit() else None


def _splits(recordings: tuple[Recording, ...], cfg: DictConfig, root: str) -> dict[str, list[int]]:
    if cfg.sequences is not None:
        numbers = [_number(r.video_id) for r in recordings]
        seq = _settings(SequencesConfig, cfg.sequences, "data.sequences")
        return split_by_numbers(numbers, seq.train, seq.val, seq.test, root)
    if cfg.folds is not None:
        folds = _settings(FoldsConfig, cfg.folds, "data.folds")
        spec = WindowSpec(cfg.t_obs, cfg.t_pred, 1)
        weights = [
            len(cut_box_windows(recordings, [i], spec, False)) for i in range(len(recordings))
        ]
        return split_folds(weights, folds.count, folds.index, root)
    return split_videos(
        len(recordings), cfg.split.val_fraction, cfg.split.test_fraction, cfg.split.seed
    )


def load_data(cfg: DictConfig) -> LoadedData:
    """Read (or generate) the data of ``cfg`` (the ``data`` node) and split it by video."""
    source = str(cfg.source)
    drop = str(cfg.bad_tracks) == "drop"
    if source in ("synthetic", "folder"):
        root = _ensure_synthetic(cfg) if source == "synthetic" else Path(cfg.root)
        dataset = read_dataset(root, drop_bad_tracks=drop)
        recordings = dataset.recordings
        description = {
            "source": source,
            "root": str(root),
            "generator": dataset.manifest.get("generator", {}),
            "counts": dataset.manifest.get("counts", {}),
            "dropped_tracks": len(dataset.dropped),
        }
    elif source == "kitti":
        from nemo_lab.data.sources.kitti import read_kitti

        recordings = read_kitti(cfg.root, cfg.kitti, cache_dir=cfg.cache_dir)
        description = {"source": "kitti", "root": str(cfg.root)}
    elif source == "hevi":
        from nemo_lab.data.sources.hevi import read_hevi

        recordings = read_hevi(cfg.root, cfg.hevi, drop_bad_tracks=drop)
        description = {"source": "hevi", "root": str(cfg.root)}
    else:
        raise DataError("config", "data.source", f"{source!r}", "synthetic, folder, kitti or hevi")
    if not recordings:
        raise DataError(str(cfg.root), "videos", "no recordings found")
    splits = _splits(recordings, cfg, str(cfg.get("root") or description.get("root")))
    description["splits"] = {k: [recordings[i].video_id for i in v] for k, v in splits.items()}
    description.setdefault("videos", len(recordings))
    description.setdefault("tracks", sum(len(r.tracks) for r in recordings))
    return LoadedData(
        recordings,
        splits,
        tuple(recordings[0].image_size),
        float(recordings[0].dt),
        all_have_flow(recordings),
        description,
    )
