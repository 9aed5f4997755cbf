"""Shape and value checks that raise ``ValueError`` naming what was expected.

Use these instead of ``assert`` (which ``python -O`` removes). Shapes are given
as a list of dimension specs: an int (exact size), a str (any size; the same
name must match the same size within one call) or ``"*"`` (any number of
leading dimensions, only first).

Example:
    >>> import torch
    >>> check_shape(torch.zeros(2, 24, 3), ["*", 24, 3], "joints")
    >>> check_shape(torch.zeros(2, 23, 3), ["*", 24, 3], "joints")
    Traceback (most recent call last):
    ...
    ValueError: joints: expected shape [*, 24, 3], got [2, 23, 3]
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

Array = Any  # torch.Tensor | np.ndarray


def check_shape(x: Array, spec: Sequence[int | str], name: str = "array") -> None:
    """Raise ``ValueError`` unless ``x.shape`` matches ``spec`` (see module doc)."""
    shape = tuple(x.shape)
    tail = spec[1:] if spec and spec[0] == "*" else spec
    if len(shape) < len(tail) or (tail is spec and len(shape) != len(spec)):
        _shape_error(shape, spec, name)
    named: dict[str, int] = {}
    for s, n in zip(tail, shape[len(shape) - len(tail):]):
        # The message is built only on failure: this runs on every live frame.
        # Sizes may be symbolic (torch.SymInt) while a graph is exported: only names are hashed.
        if (named.setdefault(s, n) != n) if isinstance(s, str) else (s != n):
            _shape_error(shape, spec, name, s if isinstance(s, str) else None)


def _shape_error(shape: tuple[int, ...], spec: Sequence[int | str], name: str, differs: str | None = None) -> None:
    want = "[" + ", ".join(str(s) for s in spec) + "]"
    got = "[" + ", ".join(str(s) for s in shape) + "]"
    raise ValueError(f"{name}: expected shape {want}, got {got}" + (f" ('{differs}' differs)" if differs else ""))


def check_finite(x: Array, name: str = "array") -> None:
    """Raise ``ValueError`` if ``x`` holds NaN or inf, saying how many and where the first is."""
    if isinstance(x, torch.Tensor):
        # The common case in one cheap reduction: a sum is finite only if every term is (NaN and
        # inf propagate; a finite overflow to inf just takes the exact path below). 25x faster
        # than isfinite().all() on a 4096-frame batch.
        if x.numel() == 0 or bool(torch.isfinite(x.sum())):
            return
        bad = ~torch.isfinite(x)
        count = int(bad.sum())
        if count:
            first = tuple(int(i) for i in torch.nonzero(bad)[0])
            raise ValueError(f"{name}: {count} non-finite value(s), first at index {first}")
    else:
        arr = np.asarray(x)
        bad = ~np.isfinite(arr)
        count = int(bad.sum())
        if count:
            first = tuple(int(i) for i in np.argwhere(bad)[0])
            raise ValueError(f"{name}: {count} non-finite value(s), first at index {first}")
