"""Problems of a reconstruction: one line per kind, with its count and where it happened.

A kind is a fixed text (``"camera 'cam0': unusable prediction (file: not an npz)"``); a place
names the file and frame (``"cameras/cam0/predictions/000005.npz frame 5"``). A line keeps the
first :data:`MAX_PLACES` places, so a recording with thousands of bad frames still reports in a
few lines, and a user can open the first file at fault.
"""

from __future__ import annotations

from collections import Counter
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

MAX_PLACES = 3
"""Places kept per kind of problem."""

_SEP = "\x1f"  # joins the places of one kind in a chunk file (a character no path holds)


@dataclass
class ProblemLog:
    """Counts and first places of each kind of problem (see module doc)."""

    counts: Counter = field(default_factory=Counter)
    places: dict[str, list[str]] = field(default_factory=dict)

    def add(self, what: str, n: int = 1, places: Iterable[str] = ()) -> None:
        """Count ``n`` occurrences of ``what``; keep the first places given."""
        if n <= 0:
            return
        self.counts[what] += int(n)
        kept = self.places.setdefault(what, [])
        for p in places:
            if len(kept) >= MAX_PLACES:
                break
            if p not in kept:
                kept.append(p)

    def merge(self, other: "ProblemLog") -> None:
        for what, n in other.counts.items():
            self.add(what, n, other.places.get(what, ()))

    def lines(self) -> list[str]:
        """``"<kind>: <count> (<place>, <place>, ...)"``, sorted by kind."""
        out = []
        for what, n in sorted(self.counts.items()):
            where = self.places.get(what, [])
            more = ", ..." if n > len(where) and where else ""
            out.append(f"{what}: {n}" + (f" ({', '.join(where)}{more})" if where else ""))
        return out

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The log as string/int arrays for an ``.npz`` (chunk files); :meth:`from_arrays` reads them."""
        kinds = list(self.counts)
        return {"problem_keys": np.array(kinds, dtype=str),
                "problem_counts": np.array([self.counts[k] for k in kinds], dtype=np.int64),
                "problem_places": np.array([_SEP.join(self.places.get(k, [])) for k in kinds], dtype=str)}

    @classmethod
    def from_arrays(cls, z: "np.lib.npyio.NpzFile | dict[str, np.ndarray]") -> "ProblemLog":
        log = cls()
        for k, n, p in zip(z["problem_keys"], z["problem_counts"], z["problem_places"]):
            log.add(str(k), int(n), [s for s in str(p).split(_SEP) if s])
        return log


def frame_ranges(frames: Iterable[int]) -> list[str]:
    """Sorted frame numbers as runs: ``[3, 4, 5, 9] -> ["3-5", "9"]``."""
    f = np.unique(np.fromiter(frames, dtype=np.int64))
    if f.size == 0:
        return []
    cut = np.flatnonzero(np.diff(f) != 1) + 1
    return [f"{r[0]}" if len(r) == 1 else f"{r[0]}-{r[-1]}" for r in np.split(f, cut)]


__all__ = ["ProblemLog", "MAX_PLACES", "frame_ranges"]
