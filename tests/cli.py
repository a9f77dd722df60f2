"""The one way the tests run the command line as a user does: ``python -m nemo_lab ARGS`` (or the
``nemo-lab`` script) in a subprocess (its own interpreter, environment and working directory)."""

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
    console: bool = False,
) -> subprocess.CompletedProcess:
    """``env``: variables added to this process's environment; ``console``: through the
    installed ``nemo-lab`` script (``args`` then start with the command)."""
    command = [str(Path(python).parent / "nemo-lab")] if console else [python, "-m", "nemo_lab"]
    return subprocess.run(
        [*command, *args],
        capture_output=True,
        text=True,
        timeout=timeout,
        cwd=cwd,
        env=None if env is None else {**os.environ, **env},
    )
