"""Which code ran: the source checkout's git revision (for people) and a digest of the
package's code and configs (for caches, which must tell two uncommitted edits apart)."""

from __future__ import annotations

import hashlib
import subprocess
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parents[1]


def git_revision(package_dir: Path = PACKAGE_DIR) -> str | None:
    """The source checkout's HEAD commit (``-dirty`` when tracked files of the package changed:
    results a sweep writes into the checkout are not code), or None for an installed package."""
    repo = package_dir.parent.parent
    if package_dir.parent.name != "src" or not (repo / "pyproject.toml").is_file():
        return None
    try:
        rev = subprocess.run(
            ["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, check=True
        ).stdout.strip()
        dirty = subprocess.run(
            ["git", "status", "--porcelain", "--untracked-files=no", "--", str(package_dir)],
            cwd=repo,
            capture_output=True,
            text=True,
            check=True,
        ).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return None
    return rev + ("-dirty" if dirty else "")


SOURCE_SUFFIXES = (".py", ".yaml")


def source_digest(*roots: Path) -> str:
    """A digest of code and configs (every ``.py`` and ``.yaml`` file given, or under a folder
    given; the whole package by default), by path and content: what a cached result computed by
    that code must match. Unlike the git revision it tells two uncommitted edits apart, ignores
    files outside the code (a sweep's results written into the checkout) and works for an
    installed package."""
    sha = hashlib.sha256()
    for root in roots or (PACKAGE_DIR,):
        files = [root] if root.is_file() else sorted(root.rglob("*"))
        for path in files:
            code = path.suffix in SOURCE_SUFFIXES and "__pycache__" not in path.parts
            if code and path.is_file():
                sha.update(path.relative_to(root.parent).as_posix().encode() + b"\0")
                sha.update(path.read_bytes() + b"\0")
    return sha.hexdigest()[:16]
