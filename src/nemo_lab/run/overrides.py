"""A command line's overrides as our Hydra apps read them, rewritten before Hydra sees them.

Hydra's grammar types a bare value: ``true`` is a bool, ``1e3`` a float. A setting the schema
types as a string then holds that value's Python spelling (``prior=true`` -> ``"True"``,
``paths.log_dir=1e3`` -> ``"1000.0"``), not what the user wrote, and is refused or, worse, used.
``keep_string_text`` quotes such a value, so a string setting holds the user's own text.
"""

from __future__ import annotations

import dataclasses
import types
import typing
from typing import Any

from hydra.conf import HydraConf
from hydra.core.override_parser.overrides_parser import OverridesParser
from hydra.core.override_parser.types import ChoiceSweep, Override, ValueType
from hydra.errors import HydraException

from nemo_lab.core.arguments import is_text_type

LITERALS = (bool, int, float)  # what Hydra's grammar makes of a bare word other than a string


def normalise_overrides(argv: list[str], schema: type | None = None) -> list[str]:
    """``+experiment=X`` (the README's long-standing form) means ``experiment=X``: the group
    has a ``null`` default, so Hydra itself would refuse to append it. With a ``schema``
    dataclass, a string setting's bare value is kept as written (``keep_string_text``)."""
    argv = [a[1:] if a.startswith("+experiment=") else a for a in argv]
    return argv if schema is None else keep_string_text(argv, schema)


def checkpoint_data_changes(argv: list[str]) -> list[str]:
    """Eval's ``data.KEY=VALUE`` without a ``data=NAME`` means "the checkpoint's own data, so
    changed": moved to ``+data_changes.KEY=VALUE``, which ``run/eval.py`` applies to it."""
    bare = [a.lstrip("+") for a in argv]
    if any(a.startswith("data=") for a in bare):
        return argv
    return [
        f"+data_changes.{b[5:]}" if b.startswith("data.") else a
        for a, b in zip(argv, bare, strict=True)
    ]


def setting_type(schema: type, key: str) -> Any:
    """The type the ``schema`` dataclass (with ``hydra.*``: Hydra's own) gives the dotted
    ``key``; None where it gives none (an untyped node, an unknown key, a config group)."""
    node: Any = schema
    if key.startswith("hydra."):
        node, key = HydraConf, key[len("hydra.") :]
    hint: Any = None
    for part in key.split("."):
        node = _dataclass_of(node)
        if node is None:
            return None
        hint = typing.get_type_hints(node).get(part)
        if hint is None or part not in {f.name for f in dataclasses.fields(node)}:
            return None
        node = hint
    return hint


def _dataclass_of(hint: Any) -> type | None:
    """The dataclass a field's type names (``X | None`` -> ``X``), else None."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        classes = [h for h in typing.get_args(hint) if dataclasses.is_dataclass(h)]
        return classes[0] if len(classes) == 1 else None
    return hint if isinstance(hint, type) and dataclasses.is_dataclass(hint) else None


def _quoted(text: str) -> str:
    return f"'{text}'"


def _rewritten(arg: str, override: Override) -> str:
    """``arg`` with its bare literal values quoted (one value, or a plain ``a,b`` sweep)."""
    head, _, text = arg.partition("=")
    value = override.value()
    if override.value_type == ValueType.ELEMENT and isinstance(value, LITERALS):
        return f"{head}={_quoted(text)}"
    if override.value_type == ValueType.SIMPLE_CHOICE_SWEEP and isinstance(value, ChoiceSweep):
        words = text.split(",")
        if len(words) == len(value.list):
            quoted = [
                _quoted(w.strip()) if isinstance(v, LITERALS) else w
                for w, v in zip(words, value.list, strict=True)
            ]
            return f"{head}={','.join(quoted)}"
    return arg


def keep_string_text(argv: list[str], schema: type) -> list[str]:
    """Each ``key=VALUE`` whose key the schema types as a string and whose bare VALUE Hydra
    would read as a bool or a number, with VALUE quoted; anything else as given (Hydra itself
    reports what it cannot parse)."""
    parser = OverridesParser.create()
    out = []
    for arg in argv:
        if arg.startswith("-") or "=" not in arg:
            out.append(arg)
            continue
        try:
            override = parser.parse_override(arg)
        except HydraException:
            out.append(arg)
            continue
        if override.is_delete() or not is_text_type(setting_type(schema, override.key_or_group)):
            out.append(arg)
            continue
        out.append(_rewritten(arg, override))
    return out


def given_data_keys(overrides: list[str]) -> list[str]:
    """The keys under ``data`` that ``overrides`` (Hydra's, as a job records them) set:
    ``data.KEY=VALUE`` and eval's ``+data_changes.KEY=VALUE``, each as ``KEY``."""
    parser = OverridesParser.create()
    keys = []
    for arg in overrides:
        try:
            override = parser.parse_override(arg)
        except HydraException:
            continue  # Hydra composed the config from it, so it read it; nothing of data
        head, _, rest = override.key_or_group.partition(".")
        if head in ("data", "data_changes") and rest and not override.is_delete():
            keys.append(rest)
    return keys
