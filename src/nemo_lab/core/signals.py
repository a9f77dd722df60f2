"""Signals become an exception: SIGINT (Ctrl-C), SIGTERM and SIGHUP raise ``Interrupted`` in the
main thread, so a run stops where it is, records why (``run.json``), exits with 128 + signal and
can be resumed; nothing ends silently with exit 0. Lightning's own SIGTERM handler calls the one
it finds installed, so this one also runs inside a ``Trainer``."""

from __future__ import annotations

import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from types import FrameType

from nemo_lab.core.errors import Interrupted

STOPPING_SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)


def _raise(signum: int, frame: FrameType | None) -> None:
    raise Interrupted(signum)


@contextmanager
def interruptible() -> Iterator[None]:
    """Within the block, a stopping signal raises ``Interrupted``; the previous handlers come
    back after it. Outside the main thread (where Python delivers no signal) it does nothing."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = {s: signal.signal(s, _raise) for s in STOPPING_SIGNALS}
    try:
        yield
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
