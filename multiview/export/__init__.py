"""Exports of a reconstruction result: AMASS ``.npz``, BVH, CSV/JSON joints, animated GLB.

:func:`export_result` picks the writer by format name; every writer returns the paths it
wrote. Formats that pose a skeleton or a mesh (``amass``, ``bvh``, ``glb``) need the body
model the result was made with; the joints formats (``csv``, ``json``) do not.
See each module for the frame and units it writes.
"""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

from fusion_model._lazy import lazy_exports

if TYPE_CHECKING:
    from fusion_model.body import BodyModel
    from multiview.result import Result

# The writers import torch and the body model: loaded on first use, so that the format list
# (which `mvfuse --help` needs) costs nothing.
__getattr__ = lazy_exports(__name__, {
    "write_amass": "multiview.export.amass", "write_bvh": "multiview.export.bvh", "write_glb": "multiview.export.gltf",
    "write_csv": "multiview.export.tabular", "write_json": "multiview.export.tabular",
})

FORMATS: dict[str, str] = {"amass": ".npz", "bvh": ".bvh", "csv": ".csv", "json": ".json", "glb": ".glb"}
"""Format name -> file suffix."""

NEEDS_BODY = ("amass", "bvh", "glb")


def export_result(result: Result, fmt: str, out: str | Path, body_model: BodyModel | None = None,
                  *, frame: str | None = None) -> list[Path]:
    """Write ``result`` as ``fmt`` to ``out``; returns the files written.

    Args:
        result: the reconstruction.
        fmt: one of :data:`FORMATS`.
        out: output file (one person, one run) or the stem for several (``_person{id}``).
        body_model: the body model the result was made with (its fingerprint is checked);
            required for ``amass``, ``bvh`` and ``glb``.
        frame: ``"z-up"`` or ``"y-up"`` for ``amass`` (default z-up) and ``bvh`` (default y-up).
    """
    if fmt not in FORMATS:
        raise ValueError(f"export format must be one of {sorted(FORMATS)}, got '{fmt}'")
    if fmt in NEEDS_BODY:
        if body_model is None:
            raise ValueError(f"export to {fmt} needs the body model the result was made with ({result.body_model})")
        if result.body_fingerprint and body_model.fingerprint != result.body_fingerprint:
            raise ValueError(
                f"the result was made with body model {result.body_model} ({result.body_fingerprint}); "
                f"the body model given ({body_model.kind}, {body_model.fingerprint}) differs"
            )
    if fmt == "amass":
        from multiview.export.amass import write_amass

        return write_amass(result, out, body_model, frame=frame or "z-up")
    if fmt == "bvh":
        from multiview.export.bvh import write_bvh

        return write_bvh(result, out, body_model, frame=frame or "y-up")
    if fmt == "glb":
        from multiview.export.gltf import write_glb

        return write_glb(result, out, body_model)
    from multiview.export.tabular import write_csv, write_json

    return write_csv(result, out) if fmt == "csv" else write_json(result, out)
