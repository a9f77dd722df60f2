"""The nets a description may name: an allow-list of classes, each with a typed, bounded
constructor (``core.arguments``). A run's config (the user's own command) may name any
``_target_``: its module is imported, and the class must be registered here. A checkpoint's
description is data: its ``_target_`` is only looked up in the list, never imported, its
arguments are checked against the constructor's annotations, and the shapes the net would have
are compared with the stored weights on the ``meta`` device before anything is allocated.

A new kind of net: decorate the class with ``@register_net`` and annotate its arguments.
"""

from __future__ import annotations

import importlib
from collections.abc import Mapping
from typing import Annotated, Any

import torch
from torch import nn

from nemo_lab.core.arguments import Bounds, checked_arguments
from nemo_lab.core.errors import ConfigError, DataError

# The bounded argument types of our nets (far above any real setting, far below memory).
Steps = Annotated[int, Bounds(1, 1000)]  # frames observed or forecast
Units = Annotated[int, Bounds(1, 4096)]  # embedding and hidden sizes
Features = Annotated[int, Bounds(0, 4096)]  # input widths (0: the input is absent)
Pixels = Annotated[int, Bounds(1, 100_000)]  # an image side
Fraction = Annotated[float, Bounds(0.0, 1.0)]
Modes = Annotated[int, Bounds(1, 1 << 16)]  # K (an evaluation refuses more than it can hold)
LossWeight = Annotated[float, Bounds(0.0, 1000.0)]
OwnLossWeight = Annotated[float, Bounds(1e-6, 1000.0)]  # a stage's own stream: 0 trains nothing

_NETS: dict[str, type[nn.Module]] = {}
# The modules that hold our own nets: imported when a checkpoint is read, so the list is full.
_OWN_MODULES = (
    "nemo_lab.models.baselines",
    "nemo_lab.models.fitted",
    "nemo_lab.models.ego",
    "nemo_lab.models.fol",
)


NET_KINDS = ("network", "fitted", "fixed")  # trained by gradient, fitted in closed form, neither


def register_net(cls: type[nn.Module]) -> type[nn.Module]:
    """Admit ``cls`` (a ``_target_`` may then name it by its module path). It says what it is
    with a ``kind`` (``NET_KINDS``); a ``fitted`` one has ``fit(train, val)``, a ``network``
    ``fit_normalisation`` and ``eval_mean()``."""
    if getattr(cls, "kind", None) not in NET_KINDS:
        raise TypeError(f"{cls.__name__} needs a class attribute kind in {NET_KINDS}")
    _NETS[f"{cls.__module__}.{cls.__qualname__}"] = cls
    return cls


def registered() -> dict[str, type[nn.Module]]:
    for module in _OWN_MODULES:
        importlib.import_module(module)
    return dict(_NETS)


def _description(
    node: Mapping[str, Any], source: str, key: str, complete: bool = False
) -> tuple[type, dict[str, Any]]:
    if not isinstance(node, Mapping) or not isinstance(node.get("_target_"), str):
        raise DataError(source, key, "no _target_ naming a net", "a net description")
    target = node["_target_"]
    nets = registered()
    if target not in nets:
        raise DataError(
            source,
            f"{key}._target_",
            f"{target[:80]!r} is not a registered net",
            "one of " + ", ".join(sorted(nets)),
        )
    cls = nets[target]
    given = {k: v for k, v in node.items() if not str(k).startswith("_")}
    return cls, checked_arguments(cls, given, source, key, complete=complete)


def net_from_config(node: Mapping[str, Any], key: str) -> nn.Module:
    """A net from a run's config (trusted: its ``_target_``'s module is imported first)."""
    target = node.get("_target_") if isinstance(node, Mapping) else None
    if not isinstance(target, str) or "." not in target:
        raise ConfigError(key, "has no _target_", "a config with _target_: module.Class")
    try:
        importlib.import_module(target.rsplit(".", 1)[0])
    except ImportError as err:
        raise ConfigError(f"{key}._target_", f"cannot import {target} ({err})") from err
    try:
        cls, args = _description(node, "config", key)
    except DataError as err:
        raise ConfigError(err.field, err.problem, err.expected) from None
    try:
        return cls(**args)
    except (TypeError, ValueError) as err:
        raise ConfigError(key, f"cannot build {target}: {err}") from err


def check_description(
    node: Mapping[str, Any], weights: Mapping[str, Any], source: str, key: str
) -> None:
    """Refuse a stored net description that names no registered net, gives arguments its
    constructor does not take (or out of their bounds), or whose net would not have exactly
    the shapes of ``weights`` (its own state dict, names without the task's prefix). The
    probe is built on the ``meta`` device: nothing is allocated. Every argument must be stated
    (a default is today's, not necessarily that of the code that wrote it)."""
    cls, args = _description(node, source, key, complete=True)
    try:
        with torch.device("meta"):
            probe = cls(**args)
    except (TypeError, ValueError, RuntimeError) as err:
        raise DataError(source, key, f"cannot describe a {cls.__name__} ({err})") from err
    expected = {name: tuple(t.shape) for name, t in probe.state_dict().items()}
    stored = {name: tuple(t.shape) for name, t in weights.items() if isinstance(t, torch.Tensor)}
    if expected != stored or len(stored) != len(weights):
        missing = sorted(set(expected) - set(stored))
        extra = sorted(set(weights) - set(expected))
        wrong = sorted(n for n in set(expected) & set(stored) if expected[n] != stored[n])
        if wrong:
            what = f"{wrong[0]} is {stored[wrong[0]]}, the description needs {expected[wrong[0]]}"
        else:
            what = f"missing {missing[:3]}" if missing else f"unexpected {extra[:3]}"
        raise DataError(source, f"{key} weights", what, "weights that fit their description")
