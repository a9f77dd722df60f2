"""How many torch threads a process may ask for: more threads than the cores it may run on only
wait for each other (``threads=1000`` on 2 cores: a smoke row's 1 s became 248 s)."""

from __future__ import annotations

import os

from nemo_lab.core.errors import ConfigError


def available_cpus() -> int:
    """The CPUs this process may run on (its affinity, where the OS reports one)."""
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def check_threads(threads: object) -> None:
    """Refuse a ``threads`` setting that is not 0 (torch's default) to the CPUs available."""
    cpus = available_cpus()
    if isinstance(threads, bool) or not isinstance(threads, int) or not 0 <= threads <= cpus:
        problem = f"{threads!r} with {cpus} CPUs available"
        raise ConfigError("threads", problem, f"0 (torch's default) to {cpus}")
