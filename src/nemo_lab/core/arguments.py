"""Typed, bounded arguments: what a stored description (a checkpoint's hyper-parameters) may
hand to a constructor. A parameter's annotation is its schema: ``int``, ``float``, ``bool``,
``Literal[...]`` choices, ``tuple``/``list`` of those, ``X | None``, and ``Annotated[int,
Bounds(low, high)]`` for sizes, so a description asking for a 30000-unit GRU or a 10**9-step
horizon is refused before anything is built.

Example:
    >>> from typing import Annotated
    >>> def f(n: Annotated[int, Bounds(1, 8)], name: Literal["a", "b"] = "a"): ...
    >>> checked_arguments(f, {"n": 3}, "file.ckpt", "net")
    {'n': 3}
    >>> checked_arguments(f, {"n": 30000}, "file.ckpt", "net")
    Traceback (most recent call last):
    ...
    nemo_lab.core.errors.DataError: file.ckpt: net.n: 30000 (expected an integer in [1, 8])
"""

from __future__ import annotations

import inspect
import math
import types
import typing
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Annotated, Any, Literal

from nemo_lab.core.errors import DataError


@dataclass(frozen=True)
class Bounds:
    """The closed range a number may take."""

    low: float
    high: float


def is_text_type(hint: Any) -> bool:
    """Whether a setting of type ``hint`` holds text: ``str``, a string enum, either or None
    (not a union that also takes a number). Such a setting takes a value as written: a YAML or
    Hydra parser would read ``true`` as a bool, ``1e3`` as 1000.0, ``0014`` as 12."""
    if isinstance(hint, types.UnionType) or typing.get_origin(hint) is typing.Union:
        kinds = [h for h in typing.get_args(hint) if h is not type(None)]
        return len(kinds) == 1 and is_text_type(kinds[0])
    return isinstance(hint, type) and issubclass(hint, str)


def _describe(hint: Any) -> str:
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is Annotated:
        bounds = next((a for a in args[1:] if isinstance(a, Bounds)), None)
        kind = "an integer" if args[0] is int else "a number"
        if bounds is None:
            return kind
        return f"{kind} in [{_number(bounds.low)}, {_number(bounds.high)}]"
    if origin is Literal:
        return " | ".join(repr(a) for a in args)
    if origin in (typing.Union, types.UnionType):
        return " or ".join("null" if a is type(None) else _describe(a) for a in args)
    if origin is tuple and args and args[-1] is not Ellipsis:
        return f"{len(args)} values, each {_describe(args[0])}"
    if origin in (tuple, list):
        return f"a list, each {_describe(args[0] if args else Any)}"
    if hint is dict or origin is dict:
        return f"a mapping of plain values (at most {MAX_ITEMS} items, {MAX_DEPTH} deep)"
    return {int: "an integer", float: "a number", bool: "true or false", str: "a string"}.get(
        hint, getattr(hint, "__name__", str(hint))
    )


MAX_ITEMS = 10_000  # plain values a stored mapping may hold, all levels together
MAX_DEPTH = 8


def _plain(value: Any, depth: int = 0, seen: list[int] | None = None) -> Any:
    """A copy of ``value`` if it is plain data (None, bool, numbers, short strings, lists and
    string-keyed mappings of those, bounded in size and depth), else ``ValueError``."""
    seen = [0] if seen is None else seen
    seen[0] += 1
    if seen[0] > MAX_ITEMS or depth > MAX_DEPTH:
        raise ValueError
    if value is None or isinstance(value, bool | int):
        return value
    if isinstance(value, float):
        if not math.isfinite(value):
            raise ValueError
        return value
    if isinstance(value, str):
        if len(value) > 4096:
            raise ValueError
        return value
    if isinstance(value, list | tuple):
        return [_plain(v, depth + 1, seen) for v in value]
    if isinstance(value, Mapping):
        if not all(isinstance(k, str) for k in value):
            raise ValueError
        return {k: _plain(v, depth + 1, seen) for k, v in value.items()}
    raise ValueError


def _number(value: float) -> str:
    return str(int(value)) if float(value).is_integer() else str(value)


def _fits(hint: Any, value: Any) -> Any:
    """``value`` as ``hint`` wants it (tuples from lists), or raise ``ValueError``."""
    origin, args = typing.get_origin(hint), typing.get_args(hint)
    if origin is Annotated:
        value = _fits(args[0], value)
        for bound in (a for a in args[1:] if isinstance(a, Bounds)):
            if not bound.low <= value <= bound.high:
                raise ValueError
        return value
    if origin is Literal:
        if isinstance(value, bool) or value not in args:
            raise ValueError
        return value
    if origin in (typing.Union, types.UnionType):
        for option in args:
            if option is type(None):
                if value is None:
                    return None
                continue
            try:
                return _fits(option, value)
            except ValueError:
                pass
        raise ValueError
    if origin in (tuple, list):
        if not isinstance(value, list | tuple):
            raise ValueError
        if origin is tuple and args and args[-1] is not Ellipsis:
            if len(value) != len(args):
                raise ValueError
            return tuple(_fits(h, v) for h, v in zip(args, value, strict=True))
        inner = args[0] if args else Any
        return origin(_fits(inner, v) for v in value)
    if hint is dict or origin is dict:
        if not isinstance(value, Mapping):
            raise ValueError
        return _plain(value)
    if hint is bool:
        if not isinstance(value, bool):
            raise ValueError
        return value
    if hint is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError
        return value
    if hint is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise ValueError
        if not math.isfinite(value):
            raise ValueError
        return float(value)
    if hint is str:
        if not isinstance(value, str) or len(value) > 256:
            raise ValueError
        return value
    raise ValueError  # a parameter type a stored description cannot give


def checked_arguments(
    target: Callable[..., Any],
    given: Mapping[str, Any],
    source: str,
    field: str,
    skip: tuple[str, ...] = (),
    complete: bool = False,
) -> dict[str, Any]:
    """``given`` as keyword arguments of ``target``, each checked against its annotation;
    an unknown, missing or ill-typed argument is a ``DataError`` naming ``source`` and
    ``field.argument``. Nothing of ``target`` runs. Parameters in ``skip`` are the caller's
    to check: they are neither required nor returned. ``complete``: an argument with a default
    is required too (a stored description: one written without it, by code whose net had no
    such argument, would be rebuilt with today's default without a word)."""
    if not isinstance(given, Mapping):
        raise DataError(source, field, f"a {type(given).__name__}", "a mapping of arguments")
    params = {name: p for name, p in inspect.signature(target).parameters.items() if name != "self"}
    unknown = sorted(str(k) for k in given if k not in params)
    params = {name: p for name, p in params.items() if name not in skip}
    function = target.__init__ if isinstance(target, type) else target
    hints = typing.get_type_hints(function, include_extras=True)
    if unknown:
        raise DataError(
            source, f"{field}.{unknown[0]}", "not an argument", "one of " + ", ".join(params)
        )
    out: dict[str, Any] = {}
    for name, param in params.items():
        if name not in given:
            if param.default is inspect.Parameter.empty:
                raise DataError(source, f"{field}.{name}", "missing", _describe(hints[name]))
            if complete:
                raise DataError(
                    source,
                    f"{field}.{name}",
                    "missing",
                    f"{_describe(hints.get(name, Any))}: a stored description states every "
                    f"argument (it would be rebuilt with today's default, {param.default!r}; "
                    "written by code that had no such argument, train it again)",
                )
            continue
        hint = hints.get(name, Any)
        try:
            out[name] = _fits(hint, given[name])
        except (ValueError, TypeError):
            shown = repr(given[name])
            shown = shown if len(shown) <= 60 else shown[:57] + "..."
            raise DataError(source, f"{field}.{name}", shown, _describe(hint)) from None
    return out
