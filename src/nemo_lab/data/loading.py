"""From a data config to recordings and a split, through one table of sources: each source
says what must exist before it can be read (``prepare``: the synthetic world is generated
there, the data module's ``prepare_data``) and how it is read (``read``: recordings and what
describes them). A new dataset: an adapter in ``data/sources/`` and one entry here."""

from __future__ import annotations

import hashlib
import json
import logging
from collections.abc import Callable
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.arguments import checked_arguments
from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.core.files import held_lock
from nemo_lab.core.provenance import source_digest
from nemo_lab.data import synthetic
from nemo_lab.data.config import DataConfig, FoldsConfig, SequencesConfig
from nemo_lab.data.recording import Recording, all_have_flow
from nemo_lab.data.sources.store import read_dataset
from nemo_lab.data.splits import (
    SPLITS,
    check_split,
    split_by_numbers,
    split_folds,
    split_held_out,
    split_videos,
)
from nemo_lab.data.synthetic.generate import write_world
from nemo_lab.data.windows import WindowSpec, cut_box_windows

log = logging.getLogger(__name__)
GENERATOR_SOURCE = Path(synthetic.__file__).parent  # the synthetic world's generator


@dataclass(frozen=True)
class LoadedData:
    """Recordings of one source with their split by video and what describes them."""

    recordings: tuple[Recording, ...]
    splits: dict[str, list[int]]
    image_size: tuple[int, int]
    dt: float
    has_flow: bool
    description: dict[str, Any]


def data_config(cfg: DataConfig | DictConfig) -> DataConfig:
    """The typed ``DataConfig`` of a config node (the schema checked every key and type)."""
    if isinstance(cfg, DataConfig):
        return cfg
    raw = OmegaConf.to_container(cfg, resolve=True)  # as a node of its config (interpolations)
    return OmegaConf.to_object(OmegaConf.merge(OmegaConf.structured(DataConfig), raw))


def data_key(cfg: DataConfig) -> str:
    """A digest of every setting the data depends on (what a read is cached by)."""
    return hashlib.sha256(json.dumps(asdict(cfg), sort_keys=True, default=str).encode()).hexdigest()


def synthetic_root(cfg: DataConfig) -> Path:
    """Cache folder of the synthetic world for these settings and this generator's code
    (generated there on first use; an edited generator writes a new world, never reads a stale
    one)."""
    world = {**asdict(cfg.synthetic), "code": source_digest(GENERATOR_SOURCE)}
    key = hashlib.sha256(json.dumps(world, sort_keys=True).encode()).hexdigest()[:12]
    return Path(cfg.cache_dir).expanduser().resolve() / f"synthetic-{key}"


def _prepare_synthetic(cfg: DataConfig) -> None:
    """Generate the world once: the jobs of a sweep that start together take turns under one
    lock, so a world is never written again (renamed over) while another job reads it."""
    root = synthetic_root(cfg)
    if (root / "manifest.json").is_file():
        return
    root.parent.mkdir(parents=True, exist_ok=True)
    with held_lock(root.parent / f"{root.name}.lock", "synthetic world lock"):
        if not (root / "manifest.json").is_file():
            log.info("generating the synthetic world into %s", root)
            write_world(cfg.synthetic, root)


def _read_folder(cfg: DataConfig, root: Path) -> tuple[tuple[Recording, ...], dict]:
    dataset = read_dataset(root, drop_bad_tracks=str(cfg.bad_tracks) == "drop")
    description = {
        "source": str(cfg.source),
        "root": str(root),
        "generator": dataset.manifest.get("generator", {}),
        "counts": dataset.manifest.get("counts", {}),
        "dropped_tracks": len(dataset.dropped),
    }
    return dataset.recordings, description


def _read_kitti(cfg: DataConfig) -> tuple[tuple[Recording, ...], dict]:
    from nemo_lab.data.sources.kitti import read_kitti

    recordings = read_kitti(cfg.root, cfg.kitti, cache_dir=cfg.cache_dir)
    return recordings, {"source": "kitti", "root": str(cfg.root)}


def _read_hevi(cfg: DataConfig) -> tuple[tuple[Recording, ...], dict]:
    from nemo_lab.data.sources.hevi import read_hevi

    recordings = read_hevi(cfg.root, cfg.hevi, drop_bad_tracks=str(cfg.bad_tracks) == "drop")
    return recordings, {"source": "hevi", "root": str(cfg.root)}


def _nothing(cfg: DataConfig) -> None:
    """A source that is read as it is."""


@dataclass(frozen=True)
class Source:
    prepare: Callable[[DataConfig], None]
    read: Callable[[DataConfig], tuple[tuple[Recording, ...], dict]]
    reads: frozenset[str]  # the data settings it reads of those not every source reads


SOURCES: dict[str, Source] = {
    "synthetic": Source(
        _prepare_synthetic,
        lambda c: _read_folder(c, synthetic_root(c)),
        frozenset({"synthetic", "bad_tracks"}),
    ),
    "folder": Source(
        _nothing, lambda c: _read_folder(c, Path(c.root)), frozenset({"root", "bad_tracks"})
    ),
    "kitti": Source(_nothing, _read_kitti, frozenset({"root", "kitti"})),
    "hevi": Source(_nothing, _read_hevi, frozenset({"root", "hevi", "bad_tracks"})),
}
# The data settings some sources read and others do not (every source reads the rest).
SOURCE_SETTINGS = sorted(frozenset().union(*(s.reads for s in SOURCES.values())))


def _source(cfg: DataConfig) -> Source:
    source = str(cfg.source)
    if source not in SOURCES:
        raise DataError("config", "data.source", f"{source!r}", " | ".join(SOURCES))
    return SOURCES[source]


def prepare_source(cfg: DataConfig) -> None:
    """Make what the source needs before it can be read (idempotent)."""
    _source(cfg).prepare(cfg)


def _settings(cls: type, node: Any, key: str) -> Any:
    """A split node as its settings dataclass, each field of its type (the node is typed Any in
    the schema, so that a whole node can be given on the command line): an unknown key or a
    value of another type (a fold count of ``'4'`` or 3.5 had ended in a traceback) is named."""
    raw = OmegaConf.to_container(node, resolve=True) if OmegaConf.is_config(node) else node
    try:
        return cls(**checked_arguments(cls, raw, "config", key))
    except DataError as err:
        raise ConfigError(err.field, err.problem, err.expected) from None


def _number(video_id: str) -> int | None:
    return int(video_id) if video_id.isdigit() else None


def _sequence_numbers(values: Any, key: str) -> list[int]:
    """A split's sequences as numbers: ``3`` or, as KITTI names its files, ``'0003'``; any other
    value (``true``, ``1.5``, ``'drive_3'``) is refused, never compared as is (a string never
    equals a number, so ``'0003'`` had been "not found" among present sequences)."""
    numbers = []
    for value in values:
        if isinstance(value, str) and value.isdigit():
            value = int(value)
        if isinstance(value, bool) or not isinstance(value, int) or value < 0:
            raise ConfigError(key, f"{value!r}", "sequence numbers: [0, 1] or ['0000', '0001']")
        numbers.append(value)
    return numbers


def _numbers_of(recordings: tuple[Recording, ...], root: str) -> list[int | None]:
    """Each recording's sequence number (None for an id that is not one); two ids that are
    one number (``1`` and ``0001``) are refused: a split by number could not tell them apart."""
    numbers = [_number(r.video_id) for r in recordings]
    seen: dict[int, str] = {}
    for rec, number in zip(recordings, numbers, strict=True):
        if number is not None and number in seen:
            raise DataError(
                root,
                "videos",
                f"{seen[number]!r} and {rec.video_id!r} are both sequence {number}",
                "one video a sequence number",
            )
        if number is not None:
            seen[number] = rec.video_id
    return numbers


def split_recordings(
    recordings: tuple[Recording, ...], cfg: DataConfig | DictConfig, root: str
) -> dict[str, list[int]]:
    """The train / val / test indices of ``recordings`` under ``cfg``'s split settings
    (``split.test_all``, else ``sequences``, else ``folds``, else ``split``); ``root`` names the
    data in errors."""
    if cfg.split.test_all:  # data to score, not to train on: no video trains or validates
        return {"train": [], "val": [], "test": list(range(len(recordings)))}
    if cfg.sequences is not None:
        numbers = _numbers_of(recordings, root)
        seq = _settings(SequencesConfig, cfg.sequences, "data.sequences")
        listed = {
            name: _sequence_numbers(getattr(seq, name), f"data.sequences.{name}") for name in SPLITS
        }
        return split_by_numbers(numbers, listed["train"], listed["val"], listed["test"], root)
    if cfg.folds is not None:
        folds = _settings(FoldsConfig, cfg.folds, "data.folds")
        spec = WindowSpec(cfg.t_obs, cfg.t_pred, 1)
        weights = [
            len(cut_box_windows(recordings, [i], spec, False)) for i in range(len(recordings))
        ]
        numbers = _numbers_of(recordings, root)
        wanted = _sequence_numbers(folds.dev, "data.folds.dev")
        unknown = [n for n in wanted if n not in numbers]
        if unknown:
            raise DataError(
                root, "data.folds.dev", f"sequences {unknown} not found", "present ones"
            )
        dev = [numbers.index(n) for n in wanted]
        return split_folds(weights, folds.count, folds.index, root, dev)
    check_split(cfg.split.val_fraction, cfg.split.test_fraction, cfg.split.seed)
    if cfg.split.held_out is not None:
        ids = [r.video_id for r in recordings]
        return split_held_out(ids, cfg.split.held_out, cfg.split.val_fraction, cfg.split.seed)
    split = cfg.split
    return split_videos(len(recordings), split.val_fraction, split.test_fraction, split.seed, root)


def load_data(cfg: DataConfig | DictConfig) -> LoadedData:
    """Read the data of ``cfg`` (the ``data`` node; prepared first) and split it by video."""
    cfg = data_config(cfg)
    source = _source(cfg)
    source.prepare(cfg)
    recordings, description = source.read(cfg)
    if not recordings:
        raise DataError(str(cfg.root), "videos", "no recordings found")
    splits = split_recordings(recordings, cfg, str(cfg.root or description.get("root")))
    description["splits"] = {k: [recordings[i].video_id for i in v] for k, v in splits.items()}
    description.setdefault("videos", len(recordings))
    description.setdefault("tracks", sum(len(r.tracks) for r in recordings))
    description["has_flow"] = all_have_flow(recordings)
    return LoadedData(
        recordings,
        splits,
        tuple(recordings[0].image_size),
        float(recordings[0].dt),
        description["has_flow"],
        description,
    )
