"""Build the stand-in once and keep it in a user cache directory, keyed by generator version."""

from __future__ import annotations

import functools
import hashlib
import os
import tempfile
from pathlib import Path

import numpy as np

from fusion_model.standin._build import GENERATOR_VERSION, build_standin


def cache_dir() -> Path:
    """``$MVFUSE_CACHE`` if set, else ``$XDG_CACHE_HOME/mvfuse`` or ``~/.cache/mvfuse``."""
    if os.environ.get("MVFUSE_CACHE"):
        return Path(os.environ["MVFUSE_CACHE"])
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "mvfuse"


@functools.cache
def _source_digest() -> str:
    # The generator's own source goes into the key too, so an edited generator never
    # serves arrays built by an older one.
    h = hashlib.sha256()
    for path in sorted(Path(__file__).parent.glob("*.py")):
        h.update(path.name.encode() + b"\0" + path.read_bytes())
    return h.hexdigest()[:12]


def cache_path() -> Path:
    """Where the current generator's stand-in lives (it may not exist yet)."""
    return cache_dir() / f"standin-v{GENERATOR_VERSION}-{_source_digest()}.npz"


def write_npz(path: Path, arrays: dict[str, np.ndarray]) -> None:
    """Write ``arrays`` to ``path`` atomically (a temporary file in the same folder, then rename)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=path.name + ".", suffix=".tmp", dir=path.parent)
    os.close(fd)
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(tmp, 0o666 & ~umask)  # mkstemp makes it private; give it the user's usual mode
    try:
        with open(tmp, "wb") as fh:
            np.savez_compressed(fh, **arrays)
        os.replace(tmp, path)
    finally:
        if os.path.exists(tmp):
            os.remove(tmp)


def _load(path: Path) -> dict[str, np.ndarray]:
    with np.load(path, allow_pickle=False) as data:
        return {k: data[k] for k in data.files}


@functools.cache
def _cached_arrays() -> dict[str, np.ndarray]:
    path = cache_path()
    if path.is_file():
        try:
            return _load(path)
        except (OSError, ValueError, KeyError):
            pass  # a truncated or foreign file: rebuild and replace it
    arrays = build_standin()
    try:
        write_npz(path, arrays)
        for old in path.parent.glob("standin-v*.npz"):  # earlier generators' builds
            if old != path:
                old.unlink(missing_ok=True)
    except OSError:
        pass  # a read-only cache location only costs a rebuild next time
    return arrays


def standin_arrays() -> dict[str, np.ndarray]:
    """The stand-in body model as SMPL-format arrays (a fresh copy each call).

    Keys and shapes (``V`` vertices, ``F`` faces), metres, SMPL canonical frame (T-pose, y up,
    facing +z, left along +x):

    - ``v_template`` float64 ``(V, 3)``; ``f`` int64 ``(F, 3)``, counter-clockwise from outside
    - ``J_regressor`` float64 ``(24, V)``, rows non-negative summing to 1
    - ``weights`` float64 ``(V, 24)`` skinning weights, rows non-negative summing to 1
    - ``shapedirs`` float64 ``(V, 3, 10)``, metres per unit beta (meanings in ``description``)
    - ``posedirs`` float64 ``(V, 3, 207)``, pose correctives (SMPL's layout: column
      ``9 * (j - 1) + m`` multiplies entry ``m`` of ``R_j - I``), fitted to dual-quaternion skinning
    - ``kintree_table`` int64 ``(2, 24)``: parents (root 4294967295, as in SMPL files), ids
    - ``model_kind`` str ``"mvfuse-standin"``; ``description`` str

    Built once (a few seconds) and then read from :func:`cache_path`.
    """
    return {k: v.copy() for k, v in _cached_arrays().items()}
