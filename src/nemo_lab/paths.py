"""Where the project lives: its Hydra configs (``conf/`` at the repository root) and its git
revision (recorded with every result)."""

import subprocess
from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parents[2] / "conf"


def git_revision() -> str | None:
    """The repository's HEAD commit, suffixed ``-dirty`` when tracked files changed."""
    repo = CONFIG_DIR.parent
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no"],
            cwd=repo,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return rev + ("-dirty" if dirty else "")
