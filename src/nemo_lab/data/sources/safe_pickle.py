"""Read legacy ``.pkl`` track files without ever running code from them.

Only numpy arrays, numpy scalars/dtypes and builtin containers may be reconstructed; any other
global a pickle asks for (``os.system``, ``subprocess.Popen``, ``builtins.eval``...) is refused
before it is looked up, so nothing from the file runs.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

from nemo_lab.core.errors import DataError

_ALLOWED_GLOBALS = {
    ("numpy", "ndarray"),
    ("numpy", "dtype"),
    ("numpy.core.multiarray", "_reconstruct"),
    ("numpy.core.multiarray", "scalar"),
    ("numpy._core.multiarray", "_reconstruct"),
    ("numpy._core.multiarray", "scalar"),
    ("numpy", "core.multiarray._reconstruct"),
    ("collections", "OrderedDict"),
    ("builtins", "dict"),
    ("builtins", "list"),
    ("builtins", "tuple"),
    ("builtins", "set"),
    ("builtins", "frozenset"),
    ("builtins", "int"),
    ("builtins", "float"),
    ("builtins", "complex"),
    ("builtins", "str"),
    ("builtins", "bytes"),
    ("builtins", "bool"),
}
_NUMPY_DTYPE_MODULES = ("numpy", "numpy.dtypes")


class _RestrictedUnpickler(pickle.Unpickler):
    def __init__(self, handle: io.BytesIO, source: str):
        super().__init__(handle)
        self._source = source

    def find_class(self, module: str, name: str) -> Any:
        allowed = (module, name) in _ALLOWED_GLOBALS or (
            module in _NUMPY_DTYPE_MODULES and name.endswith("DType")
        )
        if not allowed:
            raise DataError(
                self._source,
                "pickle",
                f"refused to load global '{module}.{name}': the file asks to run code",
                "only numpy arrays and builtin containers",
            )
        return super().find_class(module, name)


def load_restricted_pickle(path: str | Path) -> Any:
    """Unpickle ``path`` admitting only numpy arrays and builtin containers."""
    path = Path(path)
    try:
        payload = path.read_bytes()
    except OSError as err:
        raise DataError(str(path), "file", f"unreadable ({err.strerror})") from err
    try:
        return _RestrictedUnpickler(io.BytesIO(payload), str(path)).load()
    except DataError:
        raise
    except (pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError) as err:
        raise DataError(str(path), "file", f"truncated or corrupt pickle ({err})") from err
