"""Benchmarks behind ``mvfuse bench``; ``benchmarks/`` holds scripts that call them."""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence

import numpy as np
import torch


def time_call(fn: Callable[[], object], repeats: int, warmup: int = 10) -> np.ndarray:
    """Wall time of ``fn()`` in milliseconds, ``repeats`` samples after ``warmup`` untimed calls."""
    for _ in range(warmup):
        fn()
    out = np.empty(repeats)
    for i in range(repeats):
        t0 = time.perf_counter()
        fn()
        out[i] = (time.perf_counter() - t0) * 1e3
    return out


def percentiles(values: Sequence[float] | np.ndarray) -> dict[str, float | None]:
    """``{"p50", "p99", "max"}`` of ``values`` (any unit, kept), rounded to 4 decimals (0.1 us
    in milliseconds); all ``None`` when there are none."""
    a = np.asarray(values, dtype=np.float64)
    if a.size == 0:
        return {"p50": None, "p99": None, "max": None}
    return {"p50": round(float(np.percentile(a, 50)), 4), "p99": round(float(np.percentile(a, 99)), 4),
            "max": round(float(a.max()), 4)}


class threads:
    """Context manager: run torch on ``n`` threads (``None``: all cores), restoring the old count."""

    def __init__(self, n: int | None) -> None:
        self.n = n or os.cpu_count() or 1

    def __enter__(self) -> int:
        self.old = torch.get_num_threads()
        torch.set_num_threads(self.n)
        return self.n

    def __exit__(self, *exc: object) -> None:
        torch.set_num_threads(self.old)
