"""The one place a config becomes an object: ``build`` is Hydra's ``instantiate`` with errors
that name the config key and the target instead of a deep traceback."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

from hydra.errors import InstantiationException
from hydra.utils import instantiate
from omegaconf import DictConfig, OmegaConf

from nemo_lab.core.errors import ConfigError


def plain(node: Any) -> Any:
    """A config node as plain Python (resolved, enums as strings): what checkpoints store."""
    if isinstance(node, DictConfig) or OmegaConf.is_config(node):
        return OmegaConf.to_container(node, resolve=True, enum_to_str=True)
    return node


# Hydra's own keys of a node and the values it takes (another was its TypeError traceback, or
# for ``_convert_`` taken as "none" without a word).
_FLAGS = {
    "_partial_": (True, False),
    "_recursive_": (True, False),
    "_convert_": ("none", "partial", "object", "all"),
}


def build(
    node: Mapping[str, Any] | DictConfig, key: str, nested: bool = True, **kwargs: Any
) -> Any:
    """``instantiate(node, **kwargs)``; ``key`` (e.g. ``ego.net``) names the node in errors.

    With ``nested=False`` configs among the arguments are passed on as plain dicts, not built
    (a task builds its own nets from them, and stores them in its checkpoint). An argument
    ``kwargs`` supplies may not be in ``node`` too: instantiate had taken the supplied one and
    dropped the given one without a word (``+ego.task.k=7`` beside the run's ``k``).
    """
    if node is None or "_target_" not in node:
        raise ConfigError(key, "has no _target_", "a config with _target_: module.Class")
    given = sorted(set(kwargs) & set(node))
    if given:
        raise ConfigError(
            f"{key}.{given[0]}",
            "given, but the run supplies it (from its other settings and its data)",
            f"no {key}.{given[0]}",
        )
    for flag, values in _FLAGS.items():
        value = node.get(flag, values[0])
        value = getattr(value, "value", value)  # Hydra's ConvertMode enum: its text
        value = value.lower() if isinstance(value, str) else value  # Hydra reads ALL as all
        if type(value) is not type(values[0]) or value not in values:  # 1 is no flag
            raise ConfigError(f"{key}.{flag}", f"{value!r}", " or ".join(map(str, values)))
    options = {} if nested else {"_recursive_": False, "_convert_": "all"}
    try:
        return instantiate(plain(node), **options, **kwargs)
    except InstantiationException as err:
        cause = err.__cause__ or err
        raise ConfigError(key, f"cannot build {node['_target_']}: {cause}") from err
