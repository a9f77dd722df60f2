"""Numeric arrays from untrusted files: the ``.npz`` reader and the one coercion every adapter
uses, each naming file and field when something is off.

``load_npz`` reads a regular file of bounded size and checks every member's ``.npy`` header
(numeric dtype, shape, the byte count it declares against the zip entry) *before* any data is
inflated, so a small file that would inflate to gigabytes, or claims more elements than the
recording can hold, is refused without allocating them. The bound holds for the file as a
whole too: its members together hold no more numbers than its known fields may, so many
members each within bounds are no way around it, and a member name given twice is refused
(a zip keeps both, and which one a reader takes is not the file's to leave open).
``numeric`` turns a loaded value into an int64 or float64 array: ragged lists, strings, complex
numbers and fractional frame ids are errors, never silently truncated.
"""

from __future__ import annotations

import io
import math
import zipfile
import zlib
from collections.abc import Mapping
from pathlib import Path

import numpy as np

from nemo_lab.core.errors import DataError
from nemo_lab.core.files import read_bytes
from nemo_lab.data.recording import FRAME_ID_MAX


def _npy_header(member) -> tuple[tuple[int, ...], bool, np.dtype]:
    version = np.lib.format.read_magic(member)
    if version == (1, 0):
        return np.lib.format.read_array_header_1_0(member)
    if version == (2, 0):
        return np.lib.format.read_array_header_2_0(member)
    raise ValueError(f".npy format version {version} (this reader takes 1.0 and 2.0)")


def load_npz(path: Path, max_elements: Mapping[str, int], file_limit: int) -> dict[str, np.ndarray]:
    """Arrays of ``path`` (a regular ``.npz`` of at most ``file_limit`` bytes); key ``k`` may hold
    at most ``max_elements[k]`` numbers (unknown keys: the largest bound given), and all keys
    together at most the sum of the bounds."""
    payload = read_bytes(path, file_limit)
    largest = max(max_elements.values())
    budget = sum(max_elements.values())
    total = 0
    arrays: dict[str, np.ndarray] = {}
    try:
        with zipfile.ZipFile(io.BytesIO(payload)) as archive:
            for info in archive.infolist():
                if not info.filename.endswith(".npy"):
                    raise DataError(str(path), info.filename, "not an .npy member", "numpy arrays")
                key = info.filename[: -len(".npy")]
                if key in arrays:
                    raise DataError(str(path), key, "stored twice", "one array per name")
                with archive.open(info) as member:
                    shape, fortran, dtype = _npy_header(member)
                    header = member.tell()
                    count = math.prod(shape)
                    if dtype.hasobject or dtype.kind not in "biufc":
                        raise DataError(str(path), key, f"dtype {dtype}", "a numeric array")
                    bound = max_elements.get(key, largest)
                    if count > bound:
                        raise DataError(
                            str(path), key, f"{count} elements", f"at most {bound} for this data"
                        )
                    total += count
                    if total > budget:
                        raise DataError(
                            str(path),
                            key,
                            f"takes the file past {budget} elements in all",
                            f"at most {budget} for this data, all arrays together",
                        )
                    if info.file_size != header + count * dtype.itemsize:
                        raise DataError(
                            str(path), key, "its size disagrees with its header", "a whole array"
                        )
                    data = member.read(count * dtype.itemsize)
                    if len(data) != count * dtype.itemsize:
                        raise EOFError(f"{key}: {len(data)} of {count * dtype.itemsize} bytes")
                    order = "F" if fortran else "C"
                    arrays[key] = np.frombuffer(data, dtype).reshape(shape, order=order).copy()
    except DataError:
        raise
    except (zipfile.BadZipFile, zipfile.LargeZipFile, EOFError, OSError, ValueError) as err:
        raise DataError(str(path), "file", f"unreadable or truncated ({err})") from err
    except NotImplementedError as err:  # a compression method zipfile does not know
        raise DataError(str(path), "file", f"{err}", "a plain or deflated .npz") from err
    except RuntimeError as err:  # an encrypted member ("password required")
        raise DataError(str(path), "file", f"{err}", "an .npz that is not encrypted") from err
    except zlib.error as err:  # a broken deflate stream
        raise DataError(str(path), "file", f"corrupt compressed data ({err})") from err
    return arrays


def numeric(value: object, source: str, field: str, integer: bool = False) -> np.ndarray:
    """``value`` as a float64 array, or with ``integer`` an int64 array of whole numbers."""
    try:
        array = np.asarray(value)
    except (ValueError, TypeError) as err:
        raise DataError(source, field, f"not an array ({err})", "a numeric array") from err
    if array.dtype.kind not in "biuf":
        what = "complex numbers" if array.dtype.kind == "c" else f"dtype {array.dtype}"
        raise DataError(source, field, what, "a rectangular array of real numbers")
    if not integer:
        return array.astype(np.float64, copy=False)
    if array.dtype.kind == "f":
        if not np.all(np.isfinite(array)) or np.any(array != np.round(array)):
            bad = np.flatnonzero(~np.isfinite(array) | (array != np.round(array)))[0]
            raise DataError(
                source, field, f"non-integer value {array.reshape(-1)[bad]!r}", "whole numbers"
            )
        if array.size and np.max(np.abs(array)) > FRAME_ID_MAX:
            raise DataError(source, field, "values beyond int32", f"at most {FRAME_ID_MAX}")
    elif array.dtype.kind == "b":
        raise DataError(source, field, "booleans", "whole numbers")
    elif array.dtype.kind == "u" and array.size and array.max() > FRAME_ID_MAX:
        raise DataError(source, field, f"value {int(array.max())}", f"at most {FRAME_ID_MAX}")
    return array.astype(np.int64, copy=False)
