"""Errors a user can act on. Each names where the problem is, what it is and what was expected;
the command line prints them as one line instead of a traceback."""

from __future__ import annotations

# What a command says when its settings need more memory than the machine has (not a traceback).
OUT_OF_MEMORY = "out of memory: settings larger than this machine holds (fewer videos or modes?)"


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
