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

    Float arrays are hashed rounded to ``1e-7`` (0.1 micrometre for vertices): the
    stand-in is generated on the user's machine, and CPUs whose math libraries
    differ in the last bit (e.g. AVX-512 vs AVX2 ``exp``) must still get the same
    fingerprint, so shipped weights keep loading.
    """
    h = hashlib.sha256(b"mvfuse-body-v2")
    for name in ("v_template", "faces", "J_regressor", "weights", "shapedirs", "posedirs"):
        a = np.ascontiguousarray(getattr(arrays, name))
        if name == "faces":
            a = a.astype(np.int64, copy=False)
        else:
            a = np.round(a.astype(np.float64, copy=False), 7) + 0.0  # + 0.0 folds -0.0 into 0.0
        h.update(f"{name}:{a.shape}".encode())
        h.update(a.tobytes())
    h.update(repr(arrays.parents).encode())
    return h.hexdigest()[:length]
