"""The one way seeds are derived: from the run's seed and where the randomness is used."""

from __future__ import annotations

import hashlib
import random

import numpy as np
import torch

from nemo_lab.core.errors import ConfigError


def seed_for(seed: int, *tags: object) -> int:
    """A 32-bit seed that depends only on the run's seed and ``tags`` (stage, epoch, ...), so
    every random draw of a run can be replayed on its own (a resumed run replays exactly)."""
    digest = hashlib.sha256(repr((seed, *tags)).encode()).digest()
    return int.from_bytes(digest[:4], "little")


def check_seed(seed: object, key: str = "seed") -> None:
    """Refuse a seed (the config's ``key``) that numpy and torch cannot both take."""
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**32:
        raise ConfigError(key, f"{seed!r}", "an integer from 0 to 2**32 - 1")


def reseed(seed: int) -> None:
    """Set torch's, numpy's and Python's global random streams from one derived seed."""
    torch.manual_seed(seed)
    np.random.seed(seed)
    random.seed(seed)
