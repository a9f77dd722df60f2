"""The one way seeds are derived: from the run's seed and where the randomness is used."""

from __future__ import annotations

import hashlib


def seed_for(seed: int, *tags: object) -> int:
    """A 32-bit seed that depends only on the run's seed and ``tags`` (stage, epoch, ...), so
    every random draw of a run can be replayed on its own (a resumed run replays exactly)."""
    digest = hashlib.sha256(repr((seed, *tags)).encode()).digest()
    return int.from_bytes(digest[:4], "little")
