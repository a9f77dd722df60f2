"""Where the project lives: its Hydra configs (``conf/`` inside the package) and its git
revision (recorded with every result)."""

import subprocess
from pathlib import Path

CONFIG_DIR = Path(__file__).resolve().parents[1] / "conf"
PACKAGE_DIR = CONFIG_DIR.parent


def git_revision() -> str | None:
    """The repository's HEAD commit, suffixed ``-dirty`` when tracked files changed."""
    repo = PACKAGE_DIR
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
