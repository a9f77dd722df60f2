"""The one way the tests run the command line as a user does: ``python -m nemo_lab ARGS`` in a
subprocess (its own interpreter, environment and working directory)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path


def run_nemo_lab(
    *args: str,
    timeout: int = 900,
    cwd: Path | None = None,
    env: dict[str, str] | None = None,
    python: str = sys.executable,
) -> subprocess.CompletedProcess:
    """``env``: variables added to this process's environment."""
    return subprocess.run(
        [python, "-m", "nemo_lab", *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=None if env is None else {**os.environ, **env},
    )
