"""What an evaluation scores and calibrates on: the data config (``data=NAME``, or the one
the checkpoint records with the user's changes), the model's own past, horizon and frame
interval, the videos it was trained, validated and calibrated on (a split holding them is no
test), and the data its ego stream's spread is calibrated on."""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from omegaconf.errors import OmegaConfBaseException

from nemo_lab.core.errors import ConfigError, DataError
from nemo_lab.core.instantiate import plain
from nemo_lab.data.config import DataSource
from nemo_lab.data.datamodule import WindowDataModule
from nemo_lab.data.loading import split_recordings
from nemo_lab.data.recording import same_frame_interval
from nemo_lab.data.splits import SPLITS

log = logging.getLogger(__name__)


def _in_users_cache(cfg: DictConfig, trained: DictConfig) -> DictConfig:
    """The checkpoint's recorded data config writing into this user's cache folder (a
    checkpoint never says where we write)."""
    return OmegaConf.merge(trained, {"cache_dir": cfg.paths.cache_dir})


def data_config(cfg: DictConfig, trained: DictConfig | None, source: str) -> DictConfig:
    """The data to score on: ``data=NAME``, else the data the checkpoint records (``trained``,
    typed by the data schema) with this user's cache folder (a checkpoint never says where we
    write), then the user's ``data.KEY=VALUE`` changes (which may name another cache folder)."""
    if cfg.data is not None:
        return cfg.data
    if trained is None:
        raise ConfigError("data", "not given and not recorded in the checkpoint", "data=NAME")
    try:
        data = OmegaConf.merge(_in_users_cache(cfg, trained), cfg.data_changes)
    except OmegaConfBaseException as err:
        problem = str(err).splitlines()[0]
        raise ConfigError("data", problem, "data.KEY=VALUE of the data schema") from None
    if data.root and "root" not in cfg.data_changes and not Path(data.root).exists():
        raise DataError(
            source,
            "data.root",
            f"{data.root}: recorded there, no such folder now",
            "data.root=DIR where that data is now",
        )
    return data


def check_same_steps(meta: dict[str, Any], dm: WindowDataModule, source: str) -> None:
    """The windows scored have the model's own past and horizon, at its own frame interval: a
    net decodes the steps it was built for (another horizon failed deep in the decoder), and a
    step of another length would score a 10 Hz model on 5 Hz data without a word."""
    for key, value in (("t_obs", dm.spec.t_obs), ("t_pred", dm.spec.t_pred)):
        if int(meta[key]) != int(value):
            raise ConfigError(
                f"data.{key}", f"{value}", f"{meta[key]}, the model's (from {source})"
            )
    if not same_frame_interval(dm.data.dt, meta["dt"]):
        raise DataError(
            source,
            "dt",
            f"the data's frames are {dm.data.dt:g} s apart",
            f"{float(meta['dt']):g} s, the interval the model was trained at: resample the data",
        )


def same_videos(trained: DictConfig, scored: DictConfig, moved: bool) -> bool:
    """Whether two data configs read the same videos, whatever their splits: one synthetic
    world; KITTI anywhere (its sequence numbers name the drives); another source read from
    one folder, or from where the checkpoint's own data moved (``moved``: no ``data=NAME``)."""
    if trained.source != scored.source:
        return False
    if trained.source == DataSource.synthetic:
        return plain(trained.synthetic) == plain(scored.synthetic)
    if trained.source == DataSource.kitti or moved:
        return True
    roots = (trained.root, scored.root)
    return None not in roots and Path(roots[0]).resolve() == Path(roots[1]).resolve()


def trained_splits(
    meta: dict[str, Any], trained: DictConfig, scored: DictConfig, data: Any
) -> dict[str, list[str]]:
    """The video ids of the model's own splits: as its checkpoint records them, or (an older
    checkpoint) dealt again from the data with its recorded split settings."""
    if meta.get("splits") is not None:  # checked as the checkpoint was read
        return {split: meta["splits"].get(split, []) for split in SPLITS}
    root = str(scored.root or data.description.get("root"))
    own = split_recordings(data.recordings, trained, root)
    return {k: [data.recordings[i].video_id for i in v] for k, v in own.items()}


def check_seen_videos(
    split: str,
    meta: dict[str, Any],
    trained: DictConfig | None,
    scored: DictConfig,
    data: Any,
    moved: bool,
) -> None:
    """The split scored holds no video the model trained on (nor, scoring test, one it was
    validated and calibrated on) when it is the model's own data under other split settings:
    ``data.split.seed=1`` or another ``data.folds.index`` had scored a model on its own
    training videos without a word. ``split=train`` asks for them, and is told what they are,
    as is ``split=val`` of the videos its checkpoint was chosen and its spreads scaled on."""
    if trained is None or not same_videos(trained, scored, moved):
        return
    own = trained_splits(meta, trained, scored, data)
    scored_ids = [data.recordings[i].video_id for i in data.splits[split]]
    seen = set() if split == "train" else set(own["train"])  # train: asked for
    if split == "test":
        seen |= set(own["val"])
    names = [v for v in scored_ids if v in seen]
    if names:
        how = "trained or validated" if split == "test" else "trained"
        raise ConfigError(
            "data",
            f"the {split} split holds {len(names)} video(s) the model was {how} on "
            f"({', '.join(names[:3])}{', ...' if len(names) > 3 else ''}): its split "
            "settings differ from the checkpoint's",
            "the checkpoint's own data.split, data.folds and data.sequences, other data, or "
            "split=train to score its training videos",
        )
    if split != "test" and set(scored_ids) & set(own[split]):
        log.warning(
            "split=%s: the videos the model was %s on: its scores are optimistic and its "
            "coverage in-sample, not a test",
            split,
            "trained" if split == "train" else "chosen (best checkpoint) and calibrated",
        )


def ego_calibration_data(
    cfg: DictConfig, trained: DictConfig | None, scored: DictConfig, moved: bool
) -> DictConfig | None:
    """Where a Table II row's ego stream is calibrated (its spread's temperature on the
    validation split, a point stream's error Gaussian on the training split), as training
    calibrated it: the scored data when it is the model's own, else the model's own data (its
    checkpoint records it), never other data (it had calibrated the spread it was scored
    with). None when the model's own data cannot be read: a recorded folder that is gone, or
    a checkpoint that records no data."""
    if trained is None:
        return None
    if same_videos(trained, scored, moved):
        return scored
    own = _in_users_cache(cfg, trained)
    if own.root and not Path(own.root).exists():
        return None
    return own
