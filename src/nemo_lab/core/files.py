"""Every file nemo_lab reads or writes goes through here.

Reading: regular files only (a FIFO would block, a device such as ``/dev/zero`` never ends),
opened without blocking and checked on the open descriptor, and never more bytes than the caller
says the content can need; text must be UTF-8. Writing: atomic (a crash leaves the old file or
none, never half of one) with the permissions the user's umask gives. Where a command may
write at all (an output that is no input, nor anybody else's file): ``core/outputs.py``.
"""

from __future__ import annotations

import fcntl
import json
import os
import re
import shutil
import stat
import tempfile
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import IO, Any

from nemo_lab.core.errors import DataError

MiB = 1 << 20
# The largest text or binary input file we read whole when the caller cannot bound it better
# (a tracks CSV of a long video, a label file): far above any real one, far below memory.
MAX_INPUT_BYTES = 512 * MiB
_SAFE_NAME = re.compile(r"[A-Za-z0-9_][A-Za-z0-9._-]{0,127}")


def _kind(mode: int) -> str:
    for test, name in (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a FIFO"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    ):
        if test(mode):
            return name
    return "not a regular file"


def require_regular_file(path: str | Path, what: str = "file") -> Path:
    """``path`` if it is (or links to) a regular file, else ``DataError`` saying what it is."""
    path = Path(path)
    try:
        mode = os.stat(path).st_mode
    except FileNotFoundError as err:
        raise DataError(str(path), what, "missing", "an existing file") from err
    except OSError as err:
        raise DataError(str(path), what, f"cannot be read ({err.strerror})") from err
    if not stat.S_ISREG(mode):
        raise DataError(str(path), what, f"is {_kind(mode)}", "a regular file")
    return path


def _open_regular(path: Path, what: str) -> tuple[IO[bytes], os.stat_result]:
    """``path`` opened for reading without blocking and checked on the descriptor to be a
    regular file, so neither a FIFO nor a file swapped after a check can block or feed us
    without end."""
    try:
        fd = os.open(path, os.O_RDONLY | os.O_NONBLOCK)
    except FileNotFoundError as err:
        raise DataError(str(path), what, "missing", "an existing file") from err
    except OSError as err:
        raise DataError(str(path), what, f"cannot be opened ({err.strerror})") from err
    info = os.fstat(fd)
    if not stat.S_ISREG(info.st_mode):
        os.close(fd)
        raise DataError(str(path), what, f"is {_kind(info.st_mode)}", "a regular file")
    return os.fdopen(fd, "rb"), info


def read_bytes(path: str | Path, limit: int, what: str = "file") -> bytes:
    """The whole content of a regular file of at most ``limit`` bytes."""
    path = Path(path)
    handle, info = _open_regular(path, what)
    with handle:
        if info.st_size > limit:
            raise DataError(
                str(path), what, f"{info.st_size} bytes", f"at most {limit} bytes for its content"
            )
        data = handle.read(min(limit, info.st_size) + 1)  # a buffer of the size, not the limit
        if len(data) > info.st_size:  # grew since fstat (or a file that lies about its size)
            data += handle.read(limit + 1 - len(data))
    if len(data) > limit:
        raise DataError(str(path), what, f"more than {limit} bytes", f"at most {limit} bytes")
    return data


def read_bytes_prefix(path: str | Path, count: int, what: str = "file") -> bytes:
    """At most the first ``count`` bytes of a regular file (its header)."""
    handle, _ = _open_regular(Path(path), what)
    with handle:
        return handle.read(count)


def read_text(path: str | Path, limit: int = MAX_INPUT_BYTES, what: str = "file") -> str:
    """A regular UTF-8 text file of at most ``limit`` bytes; bad bytes are named by line. A
    leading byte-order mark (editors on Windows write one) is not part of the text."""
    data = read_bytes(path, limit, what)
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as err:
        line = data.count(b"\n", 0, err.start) + 1
        raise DataError(
            f"{path}:{line}", what, f"byte 0x{data[err.start]:02x} is not UTF-8 text", "UTF-8"
        ) from err


class _DuplicateKeyError(ValueError):
    """A JSON object naming one key twice (``json`` would keep the last without a word)."""


def _object_without_duplicates(pairs: list[tuple[str, Any]]) -> dict[str, Any]:
    found: dict[str, Any] = {}
    for key, value in pairs:
        if key in found:
            raise _DuplicateKeyError(key)
        found[key] = value
    return found


def read_json(path: str | Path, limit: int = MiB, what: str = "file") -> Any:
    """A JSON document from a regular file of at most ``limit`` bytes. A key given twice in one
    object is refused: which of the two values was meant is not ours to guess."""
    try:
        text = read_text(path, limit, what)
        return json.loads(text, object_pairs_hook=_object_without_duplicates)
    except _DuplicateKeyError as err:
        raise DataError(str(path), str(err), "given twice in one object", "each key once") from err
    except json.JSONDecodeError as err:
        raise DataError(f"{path}:{err.lineno}", what, f"not valid JSON ({err.msg})") from err
    except RecursionError:
        raise DataError(str(path), what, "nested too deeply", "a JSON document of ours") from None


def list_folder(
    folder: str | Path, what: str, suffixes: tuple[str, ...] | None = None, dirs: bool = False
) -> list[Path]:
    """The entries of ``folder`` in name order, hidden ones (``.x``) left out: files with one
    of ``suffixes``, or with ``dirs`` its sub-folders. A folder that cannot be listed is an
    error, never an empty list (an unreadable ``tracks/`` must not read as "no tracks")."""
    folder = Path(folder)
    try:
        with os.scandir(folder) as entries:
            found = [Path(e.path) for e in entries if not e.name.startswith(".")]
    except FileNotFoundError as err:
        raise DataError(str(folder), what, "missing", "an existing folder") from err
    except OSError as err:
        raise DataError(str(folder), what, f"cannot be listed ({err.strerror})") from err
    if dirs:
        return sorted(p for p in found if p.is_dir())
    return sorted(p for p in found if suffixes is None or p.suffix.lower() in suffixes)


def safe_name(name: str, source: str, field: str) -> str:
    """``name`` if it can be one path component of our layout (no '/', '..', spaces, ...)."""
    if not isinstance(name, str) or not _SAFE_NAME.fullmatch(name) or name in (".", ".."):
        raise DataError(
            source,
            field,
            f"{name!r} cannot name a file",
            "letters, digits, '.', '_' or '-', not starting with '.' or '-', at most 128",
        )
    return name


def name_from_path(path: str | Path, fallback: str) -> str:
    """A safe id from a path's resolved last component (``--video .`` names the folder)."""
    stem = Path(path).resolve().stem
    cleaned = re.sub(r"[^A-Za-z0-9._-]", "_", stem).lstrip(".-")[:128]
    return cleaned or fallback


def open_lock_file(path: str | Path, what: str) -> IO[str]:
    """A lock file opened for reading and writing, created if missing, never through a
    symlink (one planted there cannot make us write or truncate its target)."""
    path = Path(path)
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_NOFOLLOW | os.O_CLOEXEC, 0o666)
    except OSError as err:
        problem = "is a symlink" if path.is_symlink() else f"cannot be opened ({err.strerror})"
        raise DataError(str(path), what, problem, "a plain lock file") from None
    if not stat.S_ISREG(os.fstat(fd).st_mode):
        os.close(fd)
        raise DataError(str(path), what, "is not a regular file", "a plain lock file")
    return os.fdopen(fd, "r+")


@contextmanager
def held_lock(path: str | Path, what: str) -> Iterator[None]:
    """Hold an exclusive lock on the lock file ``path`` (``open_lock_file``; blocking): the
    processes that fill one shared entry take turns, the first fills it, the others find it."""
    with open_lock_file(path, what) as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(handle, fcntl.LOCK_UN)


def _umask() -> int:
    current = os.umask(0)
    os.umask(current)
    return current


def _fix_mode(path: Path, directory: bool) -> None:
    """Give what mkstemp / mkdtemp created (0600 / 0700) the permissions of a normal file."""
    os.chmod(path, (0o777 if directory else 0o666) & ~_umask())


def _temporary_beside(path: Path) -> tuple[int, Path]:
    """A new file (O_EXCL) in ``path``'s folder, with its suffix (writers choose a format by
    it): what every write goes to before it is renamed into place."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        fd, tmp = tempfile.mkstemp(
            prefix=f".{path.name}.", suffix=f".tmp{path.suffix}", dir=path.parent
        )
    except OSError as err:  # named by the file asked for, not by a temporary name
        raise DataError(str(path), "file", f"cannot be written ({err.strerror})") from err
    return fd, Path(tmp)


def _publish(tmp: Path, path: Path) -> None:
    """fsync ``tmp``, give it normal permissions and rename it onto ``path`` (a symlink there
    is replaced, never followed)."""
    with open(tmp, "rb") as handle:
        os.fsync(handle.fileno())
    _fix_mode(tmp, directory=False)
    os.replace(tmp, path)


def atomic_write(path: str | Path, write: Callable[[IO[bytes]], None]) -> Path:
    """Call ``write`` on a temporary file beside ``path``, fsync it, then rename it into place."""
    path = Path(path)
    fd, tmp = _temporary_beside(path)
    try:
        with os.fdopen(fd, "wb") as handle:
            write(handle)
        _publish(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


@contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """For writers that want a file name (OpenCV's video writer, ``imwrite``): they write to
    the yielded temporary name beside ``path``, which is renamed onto ``path`` when the block
    ends without an error (and removed otherwise)."""
    path = Path(path)
    fd, tmp = _temporary_beside(path)
    os.close(fd)
    try:
        yield tmp
        if tmp.stat().st_size == 0:
            raise OSError(f"{path}: the writer wrote nothing")
        _publish(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def atomic_write_text(path: str | Path, text: str) -> Path:
    return atomic_write(path, lambda handle: handle.write(text.encode("utf-8")))


def atomic_write_json(path: str | Path, payload: Any) -> Path:
    return atomic_write_text(path, json.dumps(payload, indent=2, sort_keys=False) + "\n")


@contextmanager
def atomic_directory(path: str | Path) -> Iterator[Path]:
    """Build a folder under a temporary name and rename it to ``path`` only when the block succeeds.

    An existing folder at ``path`` is replaced only after the new one is complete; callers check
    with ``guard_output`` that it may be replaced.
    """
    path = Path(path).expanduser().resolve()  # "." has no name and is its own parent
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    try:
        yield tmp
        for folder, dirs, _ in os.walk(tmp):
            for name in dirs:
                _fix_mode(Path(folder) / name, directory=True)
        _fix_mode(tmp, directory=True)
        if path.exists():
            # The old folder moves to a name of its own (never one that may already exist: a
            # sibling of the user's must not be deleted), then goes once the new one is there.
            old = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".old", dir=path.parent))
            try:
                os.replace(path, old)
            except OSError:  # a mount point, say: the empty stand-in goes, and the new folder
                old.rmdir()
                raise
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
