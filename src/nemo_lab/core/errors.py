"""Errors a user can act on: every data problem names the file, the field and what was expected."""

from __future__ import annotations


class DataError(ValueError):
    """A dataset file or field is unusable: ``file: field: problem (expected ...)``."""

    def __init__(self, source: str, field: str, problem: str, expected: str | None = None):
        self.source = source
        self.field = field
        self.problem = problem
        self.expected = expected
        message = f"{source}: {field}: {problem}"
        if expected:
            message += f" (expected {expected})"
        super().__init__(message)


class TrainingDivergedError(RuntimeError):
    """A loss became NaN or infinite; raised at the step it happened instead of wasting the run."""
