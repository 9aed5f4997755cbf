"""The arrays that define an SMPL-format body model, validated and in one canonical layout."""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse

from fusion_model.body.errors import BodyModelFormatError
from fusion_model.skeleton import NUM_JOINTS, PARENTS

__all__ = ["BodyArrays", "body_arrays_from_dict", "NUM_POSE_BASIS", "REQUIRED_KEYS"]

NUM_POSE_BASIS = (NUM_JOINTS - 1) * 9
"""207: the pose-corrective features, ``R - I`` of joints 1..23 flattened (SMPL's ``lrotmin``)."""

REQUIRED_KEYS = ("v_template", "f", "J_regressor", "weights", "shapedirs", "posedirs", "kintree_table")


@dataclass(frozen=True)
class BodyArrays:
    """An SMPL-format body model as numpy arrays (SMPL's canonical frame: y up, metres).

    Attributes:
        v_template: ``[V, 3]`` float64, rest (T-pose) vertices, metres.
        faces: ``[F, 3]`` int64 triangle vertex indices.
        J_regressor: ``[24, V]`` float64, dense; joints = ``J_regressor @ vertices``.
        weights: ``[V, 24]`` float64 skinning weights.
        shapedirs: ``[V, 3, S]`` float64 shape directions (metres per unit beta).
        posedirs: ``[V, 3, 207]`` float64 pose correctives per feature of ``R - I``.
        parents: the 24 parent ids (-1 for the root), SMPL's tree.
        kind: ``"smpl"`` (a ``.pkl``), ``"mvfuse-standin"`` or ``"npz"``.
        source: where the arrays came from (a path, or ``"stand-in"``), for messages.
        description: free text stored with the model (may be empty).
    """

    v_template: np.ndarray
    faces: np.ndarray
    J_regressor: np.ndarray
    weights: np.ndarray
    shapedirs: np.ndarray
    posedirs: np.ndarray
    parents: tuple[int, ...]
    kind: str
    source: str
    description: str = ""

    @property
    def num_vertices(self) -> int:
        return int(self.v_template.shape[0])

    @property
    def num_betas(self) -> int:
        return int(self.shapedirs.shape[2])


def _shape(a: Any) -> str:
    return "[" + ", ".join(str(n) for n in np.shape(a)) + "]"


def _fail(source: str, key: str, expected: str, got: Any) -> BodyModelFormatError:
    return BodyModelFormatError(f"{source}: key '{key}': expected {expected}, got {got}")


def _float_array(value: Any, source: str, key: str, ndim: int) -> np.ndarray:
    if scipy.sparse.issparse(value):
        value = value.toarray()
    try:
        arr = np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise _fail(source, key, "a numeric array", f"{type(value).__name__} ({exc})") from exc
    if arr.ndim != ndim:
        raise _fail(source, key, f"a {ndim}-d array", f"shape {_shape(arr)}")
    bad = ~np.isfinite(arr)
    if bad.any():
        first = tuple(int(i) for i in np.argwhere(bad)[0])
        raise _fail(source, key, "finite values", f"{int(bad.sum())} non-finite, first at {first}")
    return arr


def _posedirs(value: Any, V: int, source: str) -> np.ndarray:
    """Accept ``[V, 3, 207]`` (SMPL), ``[V*3, 207]`` or ``[207, V*3]`` (smplx), rows ordered vertex-major."""
    P = NUM_POSE_BASIS
    arr = _float_array(value, source, "posedirs", np.ndim(value))
    if arr.shape == (V, 3, P):
        return arr
    if arr.ndim == 2 and V * 3 != P:
        if arr.shape == (V * 3, P):
            return arr.reshape(V, 3, P)
        if arr.shape == (P, V * 3):
            return arr.T.reshape(V, 3, P)
    raise _fail(source, "posedirs", f"shape [{V}, 3, {P}] (or [{V * 3}, {P}] / [{P}, {V * 3}])", f"shape {_shape(arr)}")


def _parents(value: Any, source: str) -> tuple[int, ...]:
    table = np.asarray(value)
    if table.shape != (2, NUM_JOINTS) or not np.issubdtype(table.dtype, np.number):
        raise _fail(source, "kintree_table", f"an integer array of shape [2, {NUM_JOINTS}]", f"shape {_shape(table)}")
    table = table.astype(np.int64)
    if not np.array_equal(table[1], np.arange(NUM_JOINTS)):
        raise _fail(source, "kintree_table", "row 1 = joint ids 0..23", table[1].tolist())
    # The root's parent is stored as -1 or as uint32's 4294967295.
    parents = tuple(-1 if (p < 0 or p >= NUM_JOINTS) else int(p) for p in table[0])
    if parents != PARENTS:
        raise _fail(source, "kintree_table", f"SMPL's kinematic tree, parents {list(PARENTS)}", list(parents))
    return parents


def _text(value: Any) -> str:
    if isinstance(value, bytes):
        return value.decode("utf-8", "replace")
    return str(np.asarray(value).item()) if np.ndim(value) == 0 else str(value)


def body_arrays_from_dict(
    data: Mapping[str, Any], *, source: str, kind: str, num_betas: int | None = None
) -> BodyArrays:
    """Validate a dict with SMPL's keys and return :class:`BodyArrays` (canonical layouts).

    Keys: ``v_template [V, 3]``, ``f [F, 3]``, ``J_regressor [24, V]`` (dense or
    scipy sparse), ``weights [V, 24]``, ``shapedirs [V, 3, S]``, ``posedirs``
    (see :func:`_posedirs`), ``kintree_table [2, 24]``; optional
    ``description``. ``num_betas`` keeps only the first shape directions.
    Raises :class:`BodyModelFormatError` naming ``source``, the key, what was
    expected and what was found.
    """
    missing = [k for k in REQUIRED_KEYS if k not in data]
    if missing:
        raise BodyModelFormatError(
            f"{source}: missing key(s) {missing}; an SMPL-format model needs {list(REQUIRED_KEYS)}, "
            f"found {sorted(str(k) for k in data)}"
        )
    if "bs_type" in data and _text(data["bs_type"]) != "lrotmin":
        raise _fail(source, "bs_type", "'lrotmin' (pose correctives on R - I)", repr(_text(data["bs_type"])))

    table_shape = np.shape(data["kintree_table"])
    if len(table_shape) == 2 and table_shape[0] == 2 and table_shape[1] != NUM_JOINTS:
        raise _fail(source, "kintree_table", f"SMPL's {NUM_JOINTS} joints",
                    f"{table_shape[1]} joints (SMPL-H, SMPL-X and MANO files are not SMPL-format bodies)")
    v_template = _float_array(data["v_template"], source, "v_template", 2)
    V = v_template.shape[0]
    if v_template.shape != (V, 3) or V == 0:
        raise _fail(source, "v_template", "shape [V, 3]", f"shape {_shape(v_template)}")

    faces = np.asarray(data["f"])
    if faces.ndim != 2 or faces.shape[1] != 3 or not np.issubdtype(faces.dtype, np.integer):
        raise _fail(source, "f", "an integer array of shape [F, 3]", f"{faces.dtype} shape {_shape(faces)}")
    faces = faces.astype(np.int64)
    if faces.size and (faces.min() < 0 or faces.max() >= V):
        raise _fail(source, "f", f"vertex indices in [0, {V})", f"range [{faces.min()}, {faces.max()}]")

    J_regressor = _float_array(data["J_regressor"], source, "J_regressor", 2)
    if J_regressor.shape != (NUM_JOINTS, V):
        raise _fail(source, "J_regressor", f"shape [{NUM_JOINTS}, {V}]", f"shape {_shape(J_regressor)}")

    weights = _float_array(data["weights"], source, "weights", 2)
    if weights.shape != (V, NUM_JOINTS):
        raise _fail(source, "weights", f"shape [{V}, {NUM_JOINTS}]", f"shape {_shape(weights)}")

    shapedirs = _float_array(data["shapedirs"], source, "shapedirs", 3)
    if shapedirs.shape[:2] != (V, 3):
        raise _fail(source, "shapedirs", f"shape [{V}, 3, S]", f"shape {_shape(shapedirs)}")
    if num_betas is not None:
        if not 0 <= num_betas <= shapedirs.shape[2]:
            raise BodyModelFormatError(
                f"{source}: num_betas={num_betas} asked, but 'shapedirs' holds {shapedirs.shape[2]} shape directions"
            )
        shapedirs = shapedirs[:, :, :num_betas]

    return BodyArrays(
        v_template=v_template,
        faces=faces,
        J_regressor=J_regressor,
        weights=weights,
        shapedirs=np.ascontiguousarray(shapedirs),
        posedirs=_posedirs(data["posedirs"], V, source),
        parents=_parents(data["kintree_table"], source),
        kind=kind,
        source=source,
        description=_text(data["description"]) if "description" in data else "",
    )
