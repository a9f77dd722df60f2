"""Where a command may write: checked before any work, so a mistaken ``out=`` or ``json=``
fails at once and never destroys an input, a checkpoint or anybody else's files. An output
folder is never one that is, holds or lies inside an input, nor a non-empty folder we did not
write; an output file replaces only an earlier output of its own kind.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Callable, Iterable
from pathlib import Path

from nemo_lab.core.errors import DataError


def _refuse_empty(out: str | Path, key: str) -> None:
    """``out=`` with nothing after it (an unset shell variable) is no path: it had written into
    the current folder (``report``), or tried to rename it (``data synthetic``)."""
    if not str(out).strip():
        raise DataError("arguments", key, "empty", "a path")


def writable_output(out: str | Path, key: str, folder: bool) -> Path:
    """Refuse, before any work, an output that cannot be written: a ``folder`` to write into
    that is a file, a file that is a folder, or a path whose nearest existing ancestor is a file
    or a folder this user may not write in, and a file path written as a folder's
    (``out=exports/`` would otherwise make a file named ``exports``). Returns the resolved path."""
    _refuse_empty(out, key)
    if not folder and str(out).endswith(("/", os.sep)):
        raise DataError(str(out), key, "ends in a slash, as a folder does", "a file path")
    target = Path(out).expanduser().resolve()
    if target.exists() and target.is_dir() != folder:
        found, wanted = ("a folder", "a file path") if target.is_dir() else ("a file", "a folder")
        raise DataError(str(out), key, f"is {found}", wanted)
    if target.is_file() and not os.access(target, os.W_OK):
        raise DataError(str(out), key, "an existing file you may not write", "a writable path")
    ancestor = target if target.is_dir() else target.parent
    while not ancestor.exists():
        ancestor = ancestor.parent
    if not ancestor.is_dir():
        raise DataError(
            str(out), key, f"{ancestor} is a file, not a folder", "a path whose folders can be made"
        )
    if not os.access(ancestor, os.W_OK | os.X_OK):
        raise DataError(str(out), key, f"{ancestor} is not writable", "a folder you may write in")
    try:  # the permission bits do not tell all (root under /proc, some network mounts)
        probe, name = tempfile.mkstemp(prefix=".nemo_lab-probe.", dir=ancestor)
        os.close(probe)
        os.unlink(name)
    except OSError as err:
        raise DataError(
            str(out),
            key,
            f"{ancestor} takes no new file ({err.strerror})",
            "a folder you may write in",
        ) from err
    return target


def replaceable_file(out: str | Path, key: str, ours: Callable[[Path], bool], what: str) -> Path:
    """``writable_output`` for one file that may replace only an earlier ``what`` of ours
    (``ours`` tells one): never a checkpoint, an input or anybody else's file, which a
    command's ``out=`` or ``json=`` pointed at by mistake would otherwise overwrite."""
    target = writable_output(out, key, folder=False)
    if target.exists() and not ours(target):
        raise DataError(
            str(out),
            key,
            f"an existing file that is no {what}",
            f"a new file, or an earlier {what}",
        )
    return target


def guard_output(
    out: str | Path,
    inputs: Iterable[str | Path] = (),
    replaceable: Callable[[Path], bool] | None = None,
) -> Path:
    """Refuse an output that would destroy an input or somebody else's files.

    ``out`` may not be, contain or lie inside any of ``inputs``; when it exists it must be a
    folder that is empty or, with ``replaceable``, one that function accepts (our own earlier
    output). Returns the resolved path.
    """
    _refuse_empty(out, "out")
    target = Path(out).expanduser().resolve()
    if Path.cwd().is_relative_to(target):  # replaced whole: the shell would stand in nothing
        raise DataError(str(out), "out", "is or holds the current folder", "another folder")
    for given in inputs:
        source = Path(given).expanduser().resolve()
        relation = None
        if target == source:
            relation = "is"
        elif source.is_relative_to(target):
            relation = "contains"
        elif target.is_relative_to(source):
            relation = "lies inside"
        if relation:
            raise DataError(
                str(out), "out", f"{relation} the input {given}", "a folder apart from every input"
            )
    if target.exists() or target.is_symlink():
        if not target.is_dir():
            raise DataError(str(out), "out", "exists and is not a folder", "a new or empty folder")
        empty = not any(target.iterdir())
        if not empty and not (replaceable is not None and replaceable(target)):
            raise DataError(
                str(out),
                "out",
                "is a non-empty folder nemo_lab did not write",
                "a new or empty folder, or an earlier output of the same command",
            )
    return writable_output(out, "out", folder=True)
