"""Latency histograms, counters and fault counts of the live runtime.

Histograms have fixed log-spaced bins (1 us to 100 s, 2% wide), so memory stays flat
however long the runtime runs; percentiles interpolate inside a bin (error < 2%).
Thread-safe: every stage thread records into the same :class:`RuntimeStats`.
"""

from __future__ import annotations

import json
import logging
import threading
from collections.abc import Iterable
from pathlib import Path

import numpy as np

log = logging.getLogger("mvfuse.teleop")

_EDGES_MS = np.geomspace(1e-3, 1e5, 931)  # ratio 1.02 between edges


class Histogram:
    """Counts of millisecond durations in fixed log-spaced bins, plus exact min/max/mean."""

    def __init__(self) -> None:
        self.counts = np.zeros(len(_EDGES_MS) + 1, dtype=np.int64)
        self.n = 0
        self.total = 0.0
        self.min = float("inf")
        self.max = float("-inf")
        self.last = float("nan")

    def add(self, ms: float) -> None:
        ms = float(ms)
        self.counts[int(np.searchsorted(_EDGES_MS, ms, side="right"))] += 1
        self.n += 1
        self.total += ms
        self.min = min(self.min, ms)
        self.max = max(self.max, ms)
        self.last = ms

    def percentile(self, q: float) -> float:
        """``q`` in [0, 100]; NaN when empty."""
        if self.n == 0:
            return float("nan")
        target = q / 100.0 * self.n
        cum = np.cumsum(self.counts)
        i = int(np.searchsorted(cum, max(target, 1e-12)))
        lo = _EDGES_MS[i - 1] if i > 0 else self.min
        hi = _EDGES_MS[i] if i < len(_EDGES_MS) else self.max
        below = cum[i - 1] if i > 0 else 0
        frac = (target - below) / max(self.counts[i], 1)
        # Geometric interpolation inside the bin, clipped to the exact extremes.
        v = lo * (hi / lo) ** frac if lo > 0 else lo + (hi - lo) * frac
        return float(np.clip(v, self.min, self.max))

    def summary(self) -> dict[str, float | int | None]:
        if self.n == 0:
            return {"count": 0, "mean": None, "p50": None, "p90": None, "p99": None, "max": None}
        return {"count": self.n, "mean": self.total / self.n, "p50": self.percentile(50),
                "p90": self.percentile(90), "p99": self.percentile(99), "max": self.max}


class FaultLog:
    """Counts faults by kind and logs each kind once, when it first happens (then only counts).

    ``label`` names what is counted in that one log line (``fault``, ``bad message``);
    ``log_first=False`` only counts (for a caller that reports the first of each kind itself).
    """

    def __init__(self, label: str = "fault", log_first: bool = True) -> None:
        self.label = label
        self.log_first = log_first
        self._lock = threading.Lock()
        self.counts: dict[str, int] = {}
        self.first_detail: dict[str, str] = {}

    def report(self, kind: str, detail: str = "") -> bool:
        """Count one ``kind``; True the first time (when it is logged)."""
        with self._lock:
            n = self.counts.get(kind, 0) + 1
            self.counts[kind] = n
            if n == 1:
                self.first_detail[kind] = detail
        if n == 1 and self.log_first:
            log.warning("%s %s%s (logged once; counted from now on)", self.label, kind, f": {detail}" if detail else "")
        return n == 1

    def summary_lines(self) -> list[str]:
        with self._lock:
            return [f"{k}: {n}x (first: {self.first_detail[k] or '-'})" for k, n in sorted(self.counts.items())]


class RuntimeStats:
    """Per-stage latency histograms (ms), event counters and the fault log of one run."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.histograms: dict[str, Histogram] = {}
        self.counters: dict[str, int] = {}
        self.faults = FaultLog()

    def record(self, stage: str, ms: float) -> None:
        with self._lock:
            self.histograms.setdefault(stage, Histogram()).add(ms)

    def incr(self, name: str, n: int = 1) -> None:
        with self._lock:
            self.counters[name] = self.counters.get(name, 0) + n

    def summary(self) -> dict[str, object]:
        with self._lock:
            hist = {k: h.summary() for k, h in sorted(self.histograms.items())}
            counters = dict(sorted(self.counters.items()))
        return {"latency_ms": hist, "counters": counters, "faults": dict(sorted(self.faults.counts.items()))}

    def live_line(self, stages: Iterable[str] = ("estimate", "fuse", "added", "age_at_publish")) -> str:
        """One line for ``--stats``: p50/p99 per stage and the main counters."""
        with self._lock:
            parts = []
            for s in stages:
                h = self.histograms.get(s)
                if h is not None and h.n:
                    parts.append(f"{s} {h.percentile(50):.1f}/{h.percentile(99):.1f}ms")
            c = self.counters
            parts.append(f"fused {c.get('fused_frames', 0)} pub {c.get('published', 0)} "
                         f"drop {c.get('dropped_frames', 0)} late {c.get('late_frames', 0)} "
                         f"single {c.get('single_view_sets', 0)} faults {sum(self.faults.counts.values())}")
        return " | ".join(parts)

    def save(self, json_path: str | Path, png_path: str | Path | None = None) -> None:
        """Write the summary as JSON and, if asked, a PNG of the latency histograms."""
        json_path = Path(json_path)
        json_path.parent.mkdir(parents=True, exist_ok=True)
        json_path.write_text(json.dumps(self.summary(), indent=2) + "\n")
        if png_path is not None:
            self._plot(Path(png_path))

    def _plot(self, path: Path) -> None:
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        with self._lock:
            items = [(k, h.counts.copy(), h.n, h.min, h.max) for k, h in sorted(self.histograms.items()) if h.n]
        fig, ax = plt.subplots(figsize=(8, 4.5))
        group = 6  # 6 bins of 2% -> about 20 bins per decade: readable with a few hundred samples
        edges = _EDGES_MS[::group]
        lo, hi = np.inf, 0.0
        for name, counts, n, mn, mx in items:
            inner = counts[1:-1]
            inner = np.add.reduceat(inner, np.arange(0, len(inner), group))[: len(edges) - 1]
            ax.stairs(inner / n, edges, label=f"{name} (n={n})")
            lo, hi = min(lo, mn), max(hi, mx)
        if items:
            ax.set_xlim(max(lo / 2, _EDGES_MS[0]), hi * 2)
        ax.set_xscale("log")
        ax.set_xlabel("latency [ms]")
        ax.set_ylabel("fraction of samples per bin")
        ax.set_title("mvfuse teleop: per-stage latency")
        ax.legend(fontsize=8)
        ax.grid(True, which="both", alpha=0.3)
        path.parent.mkdir(parents=True, exist_ok=True)
        fig.tight_layout()
        fig.savefig(path, dpi=110)
        plt.close(fig)
