"""A data setting that nothing reads is refused, not ignored: ``data.root=DIR`` on the
synthetic world had scored the world while the user meant DIR, ``data.kitti.classes`` on a
folder, ``data.bad_tracks=drop`` on KITTI, ``data.split.held_out`` where folds split the
videos. Checked by value (what differs from the schema's default) wherever windows are cut,
and by the keys a command line gives: a profile may set the synthetic world's size for every
source (``debug=smoke``), so only a given ``data.synthetic.*`` tells that a user meant it."""

from __future__ import annotations

from collections.abc import Iterable
from functools import cache
from typing import Any, NoReturn

from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.errors import ConfigError
from nemo_lab.data.config import DataConfig
from nemo_lab.data.loading import SOURCE_SETTINGS, SOURCES

SPLIT_FRACTIONS = ("val_fraction", "test_fraction", "seed", "held_out")  # data.split's own rule
GIVEN_ONLY = ("synthetic",)  # a profile sets it for every source: refused only when given


@cache
def _defaults() -> DictConfig:
    return OmegaConf.structured(DataConfig)


def _plain(node: DictConfig, key: str) -> Any:
    """``node.key`` as plain values (enums as text); an unset ``???`` as None."""
    if OmegaConf.is_missing(node, key):
        return None
    value = node[key]
    if OmegaConf.is_config(value):
        return OmegaConf.to_container(value, resolve=True, enum_to_str=True)
    return None if value is None else str(value)


def _split_rule(node: DictConfig) -> str | None:
    """What splits the videos in place of ``data.split``'s fractions and seed (None: they)."""
    if node.split.test_all:
        return "data.split.test_all"
    for key in ("sequences", "folds"):
        if node[key] is not None:
            return f"data.{key}"
    return None


def _readers(key: str) -> str:
    names = [f"data={name}" for name, source in SOURCES.items() if key in source.reads]
    return " or ".join(names)


def _refuse(key: str, why: str, expected: str) -> NoReturn:
    raise ConfigError(f"data.{key}", f"set, but {why}: it would be ignored", expected)


def check_settings_read(cfg: DataConfig | DictConfig, given: Iterable[str] = ()) -> None:
    """Refuse a data setting the source or the split rule in force does not read: set to
    other than its default (all but ``GIVEN_ONLY``), or given at all in ``given`` (the dotted
    keys under ``data.`` a command line sets)."""
    node = cfg if isinstance(cfg, DictConfig) else OmegaConf.structured(cfg)
    source = str(node.source)
    if source not in SOURCES:
        return  # named where the source is read
    reads = SOURCES[source].reads
    given = list(given)
    for key in SOURCE_SETTINGS:
        if key in reads:
            continue
        named = [g for g in given if g.split(".")[0] == key]
        if named or (key not in GIVEN_ONLY and _plain(node, key) != _plain(_defaults(), key)):
            why = f"data={source} does not read it"
            _refuse((named or [key])[0], why, f"unset, or {_readers(key)}")
    rule = _split_rule(node)
    if rule is None:
        return
    other = "" if rule == "data.split.test_all" else f", or {rule}=null to split by data.split"
    for key in SPLIT_FRACTIONS:
        differs = _plain(node.split, key) != _plain(_defaults().split, key)
        if differs or f"split.{key}" in given:
            _refuse(f"split.{key}", f"{rule} splits the videos", f"unset{other}")
