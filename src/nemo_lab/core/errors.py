"""Errors a user can act on. Each names where the problem is, what it is and what was expected;
the command line prints them as one line instead of a traceback."""

from __future__ import annotations

import signal

# What a command says when it ran out of memory (one line, not a traceback). It does not guess
# why: the readers bound what a file may make us build, so it is the work the settings ask for.
OUT_OF_MEMORY = "out of memory: this machine could not allocate what the command asked for"


class UserError(ValueError):
    """``where: field: problem (expected ...)``: bad input, not a bug of nemo_lab."""

    def __init__(self, source: str, field: str, problem: str, expected: str | None = None):
        self.source = source
        self.field = field
        self.problem = problem
        self.expected = expected
        message = f"{source}: {field}: {problem}"
        if expected:
            message += f" (expected {expected})"
        super().__init__(message)


class DataError(UserError):
    """A data file, checkpoint or folder is unusable: ``file: field: problem (expected ...)``."""


class ConfigError(UserError):
    """A config value is unusable: ``config: key: problem (expected ...)``."""

    def __init__(self, key: str, problem: str, expected: str | None = None):
        super().__init__("config", key, problem, expected)


class TrainingDivergedError(RuntimeError):
    """A loss became NaN or infinite; raised at the step it happened instead of wasting the run."""


class Interrupted(BaseException):
    """A signal (SIGINT, SIGTERM, SIGHUP) asked the process to stop. A ``BaseException`` so that
    no ``except Exception`` on the way swallows it; the command exits with 128 + signal."""

    def __init__(self, signum: int):
        self.signum = signum
        self.name = signal.Signals(signum).name
        super().__init__(f"interrupted by {self.name}")

    @property
    def exit_code(self) -> int:
        return 128 + self.signum


def is_out_of_memory(error: BaseException) -> bool:
    """Python's MemoryError, or torch's allocator failing (a RuntimeError that says so)."""
    text = str(error)
    return isinstance(error, MemoryError) or (
        isinstance(error, RuntimeError)
        and ("can't allocate memory" in text or "DefaultCPUAllocator" in text)
    )


def describe_error(error: BaseException) -> str:
    """One line for an error a user can act on: ours as they are, a file the system refused
    with its path and reason, memory as ``OUT_OF_MEMORY``."""
    if isinstance(error, UserError):
        return str(error)
    if isinstance(error, OSError):
        where = error.filename or "a file"
        return f"{where}: {error.strerror or error}"
    if is_out_of_memory(error):
        detail = str(error).strip().splitlines()[0][:200] if str(error).strip() else ""
        return f"{OUT_OF_MEMORY} ({detail})" if detail else OUT_OF_MEMORY
    return f"{type(error).__name__}: {error}"
