"""Timing helpers: warm-up then median of repeats; the same-run matmul peak and a figure's share
of it; peak memory."""

from __future__ import annotations

import resource
import statistics
import sys
import time
from collections.abc import Callable
from typing import Any

import torch


def median_ms(fn: Callable[[], Any], repeats: int, warmup: int = 2) -> float:
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeats):
        start = time.perf_counter()
        fn()
        times.append((time.perf_counter() - start) * 1000)
    return statistics.median(times)


def matmul_peak_gflops(
    n: int = 1024, repeats: int = 5, dtype: torch.dtype = torch.float32
) -> float:
    """What this machine's GEMM in ``dtype`` reaches now (the arithmetic limit to compare with)."""
    a, b = torch.randn(n, n, dtype=dtype), torch.randn(n, n, dtype=dtype)
    ms = median_ms(lambda: a @ b, repeats)
    return 2 * n**3 / (ms / 1000) / 1e9


def against_peak(mflop: float, ms: float, peak_gflops: float) -> dict[str, float]:
    """The share of this run's matmul peak that ``mflop`` in ``ms`` reach, and ``floor_ms``:
    the time of that arithmetic at the peak, below which no kernel can go on this machine."""
    return {
        "share_of_matmul_peak": round(mflop / ms / peak_gflops, 4),
        "floor_ms": round(mflop / peak_gflops, 2),
    }


def peak_rss_mb() -> float:
    """Peak resident memory of this process so far (MB)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return round(peak / (1024 * 1024 if sys.platform == "darwin" else 1024), 1)
