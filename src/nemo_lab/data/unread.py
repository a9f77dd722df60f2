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


def _node(cfg: DataConfig | DictConfig) -> DictConfig:
    return cfg if isinstance(cfg, DictConfig) else OmegaConf.structured(cfg)


def _refuse_unread_source_setting(source: str, key: str, named: str) -> NoReturn:
    """``named`` (``key`` or a key under it) is set, and ``data={source}`` does not read ``key``."""
    why = f"set, but data={source} does not read it: it would be ignored"
    raise ConfigError(f"data.{named}", why, f"unset, or {_readers(key)}")


def _refuse_unread_split_setting(rule: str, key: str) -> NoReturn:
    other = "" if rule == "data.split.test_all" else f", or {rule}=null to split by data.split"
    why = f"set, but {rule} splits the videos: it would be ignored"
    raise ConfigError(f"data.split.{key}", why, f"unset{other}")


def check_settings_read(cfg: DataConfig | DictConfig) -> None:
    """Refuse a data setting the source or the split rule in force does not read, set to
    other than its default (all but ``GIVEN_ONLY``, which ``check_given_read`` covers)."""
    node = _node(cfg)
    source = str(node.source)
    if source not in SOURCES:
        return  # named where the source is read
    for key in SOURCE_SETTINGS:
        unread = key not in SOURCES[source].reads and key not in GIVEN_ONLY
        if unread and _plain(node, key) != _plain(_defaults(), key):
            _refuse_unread_source_setting(source, key, key)
    rule = _split_rule(node)
    for key in SPLIT_FRACTIONS if rule else ():
        if _plain(node.split, key) != _plain(_defaults().split, key):
            _refuse_unread_split_setting(rule, key)


def check_given_read(cfg: DataConfig | DictConfig, given: Iterable[str]) -> None:
    """Refuse a key under ``data.`` that a command line sets (``given``, dotted) and that the
    source or the split rule in force does not read, whatever its value."""
    node = _node(cfg)
    source = str(node.source)
    if source not in SOURCES:
        return
    rule = _split_rule(node)
    for named in given:
        head, _, rest = named.partition(".")
        if head in SOURCE_SETTINGS and head not in SOURCES[source].reads:
            _refuse_unread_source_setting(source, head, named)
        if rule and head == "split" and rest in SPLIT_FRACTIONS:
            _refuse_unread_split_setting(rule, rest)
