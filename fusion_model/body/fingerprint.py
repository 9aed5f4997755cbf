"""A short, stable hash of a body model's arrays, to tell checkpoints which body they need."""

from __future__ import annotations

import hashlib

import numpy as np

from fusion_model.body.arrays import BodyArrays

__all__ = ["body_fingerprint"]


def body_fingerprint(arrays: BodyArrays, length: int = 16) -> str:
    """Hex SHA-256 (first ``length`` digits) of the arrays that shape the posed body.

    Hashes the canonical float64 / int64 arrays (name, shape and bytes) and
    the parents, so the value does not depend on the file format, the torch
    dtype or the device, but changes with any vertex, face, weight, blend
    shape or the number of betas kept. ``kind``, ``source`` and
    ``description`` are not hashed.
    """
    h = hashlib.sha256(b"mvfuse-body-v1")
    for name in ("v_template", "faces", "J_regressor", "weights", "shapedirs", "posedirs"):
        a = np.ascontiguousarray(getattr(arrays, name))
        a = a.astype(np.int64 if name == "faces" else np.float64, copy=False)
        h.update(f"{name}:{a.shape}".encode())
        h.update(a.tobytes())
    h.update(repr(arrays.parents).encode())
    return h.hexdigest()[:length]
