"""Read legacy ``.pkl`` track files without running code or trusting numpy with their bytes.

A pickle names the callables that rebuild its objects. We answer every name ourselves:
containers (``dict``, ``list``, ``OrderedDict``, ``set``) come from opcodes or from harmless
builders, and numpy's array and scalar rebuilders are replaced by stand-ins that only record
what the file asks for. Once the file is read, each recorded array is checked (numeric dtype:
bool, int, uint, float, complex; no fields, no objects; a shape whose size matches the bytes
given; within the byte budget) and only then built with ``np.frombuffer``. numpy's own
``__setstate__`` never sees the file, so an object array over attacker-chosen bytes cannot be
made, and any other name a pickle asks for (``os.system``, ``builtins.eval``, ``bytes`` with
a huge count...) is refused before it is looked up.
"""

from __future__ import annotations

import io
import math
import pickle
from collections import OrderedDict
from pathlib import Path
from typing import Any

import numpy as np

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import read_bytes

NUMERIC_KINDS = "biufc"
# A pickle stores each value in at least one byte (an array's elements in their own bytes), so
# a file that describes more values than this per byte of it does so only by sharing references.
VALUES_PER_BYTE = 4
_NUMPY_CORE = ("numpy.core.multiarray", "numpy._core.multiarray")
_NUMPY_NUMERIC = ("numpy.core.numeric", "numpy._core.numeric")


class _RefusedError(Exception):
    """What the stand-ins raise; turned into a ``DataError`` naming the file."""


class _NDArrayType:
    """Stands for ``numpy.ndarray`` as the first argument of ``_reconstruct``."""


class _DType:
    """A numeric dtype the file asks for; ``__setstate__`` may only set its byte order."""

    def __init__(self, spec: object, align: bool = False, copy: bool = False):
        if not isinstance(spec, str):
            raise _RefusedError(f"dtype from {type(spec).__name__}, not a type code")
        try:
            dtype = np.dtype(spec)
        except TypeError as err:
            raise _RefusedError(f"unknown dtype {spec!r}") from err
        if dtype.kind not in NUMERIC_KINDS or dtype.fields is not None or dtype.hasobject:
            raise _RefusedError(f"dtype {spec!r} (kind {dtype.kind!r}) is not a plain number type")
        self.dtype = dtype

    def __setstate__(self, state: object) -> None:
        if not isinstance(state, tuple) or len(state) < 2:
            raise _RefusedError("malformed dtype state")
        order, rest = state[1], state[2:5]
        if order not in ("<", ">", "|", "=") or any(part is not None for part in rest):
            raise _RefusedError("dtype state with sub-arrays or fields")
        if order in ("<", ">"):
            self.dtype = self.dtype.newbyteorder(order)


def _dtype_of(value: object) -> np.dtype:
    if not isinstance(value, _DType):
        raise _RefusedError(f"array dtype given as {type(value).__name__}")
    return value.dtype


def _from_bytes(data: object, dtype: np.dtype, shape: object, fortran: bool) -> np.ndarray:
    if isinstance(data, str):  # protocol-0/1 pickles carry raw bytes as latin-1 text
        data = data.encode("latin-1")
    if isinstance(data, pickle.PickleBuffer):
        data = bytes(data.raw())
    if not isinstance(data, bytes | bytearray):
        raise _RefusedError(f"array data given as {type(data).__name__}, not bytes")
    if not isinstance(shape, tuple) or not all(isinstance(s, int) and s >= 0 for s in shape):
        raise _RefusedError(f"array shape {shape!r}")
    if math.prod(shape) * dtype.itemsize != len(data):
        raise _RefusedError(f"array of shape {shape} {dtype} does not match its {len(data)} bytes")
    flat = np.frombuffer(bytes(data), dtype=dtype)
    return flat.reshape(shape, order="F" if fortran else "C").copy()


class _ArrayStandIn:
    """What ``_reconstruct`` returns: filled by ``__setstate__``, built after loading."""

    def __init__(self, kind: object, shape: object = (0,), typecode: object = b"b"):
        if kind is not _NDArrayType:
            raise _RefusedError("_reconstruct of something other than numpy.ndarray")
        self.array: np.ndarray | None = None

    def __setstate__(self, state: object) -> None:
        if not isinstance(state, tuple) or len(state) not in (4, 5):
            raise _RefusedError("malformed array state")
        shape, dtype, fortran, data = state[-4:]
        self.array = _from_bytes(data, _dtype_of(dtype), shape, bool(fortran))


def _frombuffer(data: object, dtype: object, shape: object, order: object) -> np.ndarray:
    """Protocol-5 arrays: ``numpy._core.numeric._frombuffer(buffer, dtype, shape, order)``."""
    return _from_bytes(data, _dtype_of(dtype), tuple(shape), order == "F")


def _scalar(dtype: object, data: object = None) -> Any:
    value = _from_bytes(data, _dtype_of(dtype), (1,), False)
    return value[0]


def _encode(text: object, encoding: object = "utf-8") -> bytes:
    """``_codecs.encode`` as protocol-2 pickles use it for bytes: latin-1 text only."""
    if not isinstance(text, str) or encoding not in ("latin1", "latin-1"):
        raise _RefusedError("_codecs.encode with anything but latin-1 text")
    return text.encode("latin-1")


def _empty_bytes(*args: object) -> bytes:
    """``bytes()`` as protocol-2 pickles write an empty buffer (an empty array's data); any
    argument (``bytes(10**12)`` would allocate a terabyte) is refused."""
    if args:
        raise _RefusedError("bytes built from arguments (only the empty bytes are read)")
    return b""


def _container(kind: type):
    def build(items: object = ()) -> Any:
        if not isinstance(items, list | tuple):
            raise _RefusedError(f"{kind.__name__} from {type(items).__name__}")
        return kind(items)

    return build


_STAND_INS: dict[tuple[str, str], Any] = {
    ("numpy", "ndarray"): _NDArrayType,
    ("numpy", "dtype"): _DType,
    ("_codecs", "encode"): _encode,
    ("__builtin__", "bytes"): _empty_bytes,
    ("builtins", "bytes"): _empty_bytes,
    ("collections", "OrderedDict"): OrderedDict,
    ("builtins", "set"): _container(set),
    ("builtins", "frozenset"): _container(frozenset),
    ("__builtin__", "set"): _container(set),
    **{(module, "_reconstruct"): _ArrayStandIn for module in _NUMPY_CORE},
    **{(module, "scalar"): _scalar for module in _NUMPY_CORE},
    **{(module, "_frombuffer"): _frombuffer for module in _NUMPY_NUMERIC},
}


class _RestrictedUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        try:
            return _STAND_INS[(module, name)]
        except KeyError:
            raise _RefusedError(
                f"refused to load global '{module}.{name}': the file asks to run code"
            ) from None

    def persistent_load(self, pid: object) -> Any:
        raise _RefusedError("refused a persistent id: the file refers to objects outside it")


def _finish(value: Any, budget: int) -> Any:
    """Replace every array stand-in by its checked array (shared references stay shared),
    refusing a graph that expands to more than ``budget`` values."""
    done: dict[int, Any] = {}
    stack = [value]
    order = []
    while stack:  # iterative: a deeply nested file cannot exhaust the interpreter's stack
        item = stack.pop()
        if id(item) in done:
            continue
        done[id(item)] = item
        order.append(item)
        if isinstance(item, dict):
            stack.extend(item.keys())
            stack.extend(item.values())
        elif isinstance(item, list | tuple | set | frozenset):
            stack.extend(item)
    for item in order:
        if isinstance(item, _ArrayStandIn) and item.array is None:
            raise _RefusedError("an array without its data")
        if isinstance(item, _DType | _NDArrayType) or item is _NDArrayType:
            raise _RefusedError("a bare dtype or array type where data was expected")
    expanded = _expanded_values(order)
    if expanded > budget:
        raise _RefusedError(
            f"its shared references describe {expanded} values, more than {budget} for a file "
            "of this size (what a reader would build from it)"
        )
    return _rebuild(value, {})


def _expanded_values(order: list[Any]) -> int:
    """How many values the object graph holds once every shared reference is counted at each
    place it is used (what ``np.asarray`` or a copy builds from it): computed children first
    over the distinct objects of ``order`` (parents before children), so it costs the size of
    the file, not of the result."""
    sizes: dict[int, int] = {}
    for item in reversed(order):
        if isinstance(item, _ArrayStandIn):
            size = max(1, item.array.size)
        elif isinstance(item, dict):
            size = 1 + sum(sizes.get(id(k), 1) + sizes.get(id(v), 1) for k, v in item.items())
        elif isinstance(item, list | tuple | set | frozenset):
            size = 1 + sum(sizes.get(id(v), 1) for v in item)
        else:
            size = 1
        sizes[id(item)] = size
    return sizes[id(order[0])] if order else 0


def _rebuild(item: Any, memo: dict[int, Any]) -> Any:
    if id(item) in memo:
        return memo[id(item)]
    if isinstance(item, _ArrayStandIn):
        result: Any = item.array
    elif isinstance(item, dict):
        result = type(item)()
        memo[id(item)] = result
        for key, value in item.items():
            result[_rebuild(key, memo)] = _rebuild(value, memo)
        return result
    elif isinstance(item, list):
        result = []
        memo[id(item)] = result
        result.extend(_rebuild(value, memo) for value in item)
        return result
    elif isinstance(item, tuple | set | frozenset):
        result = type(item)(_rebuild(value, memo) for value in item)
    else:
        result = item
    memo[id(item)] = result
    return result


def load_restricted_pickle(path: str | Path, max_bytes: int) -> Any:
    """Unpickle a regular file of at most ``max_bytes``, admitting only numbers, strings,
    builtin containers and numeric numpy arrays (see the module docstring)."""
    path = Path(path)
    payload = read_bytes(path, max_bytes)
    try:
        value = _RestrictedUnpickler(io.BytesIO(payload), encoding="latin1").load()
        return _finish(value, VALUES_PER_BYTE * len(payload) + 4096)
    except _RefusedError as err:
        raise DataError(
            str(path), "pickle", str(err), "numeric numpy arrays and builtin containers"
        ) from err
    except RecursionError as err:
        raise DataError(str(path), "pickle", "nested too deeply") from err
    except (
        pickle.UnpicklingError,
        EOFError,
        ValueError,
        TypeError,
        IndexError,
        KeyError,
        AttributeError,
        OverflowError,
        MemoryError,
    ) as err:
        raise DataError(str(path), "file", f"truncated or corrupt pickle ({err})") from err
