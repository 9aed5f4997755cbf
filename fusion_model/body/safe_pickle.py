"""Read SMPL-format ``.pkl`` files without chumpy and without trusting the pickle.

Official SMPL files were pickled under Python 2 with chumpy: a dict of numpy
arrays, chumpy ``Ch`` arrays (``v_template``, ``shapedirs``, ...) and a
``scipy.sparse.csc_matrix`` joint regressor. A plain ``pickle.load`` needs
chumpy installed (unmaintained, broken on current numpy) and runs whatever
callable the file names. :class:`RestrictedUnpickler` resolves only the few
globals such files use; chumpy and scipy.sparse classes become inert
placeholders that merely record their pickled state, and :func:`load_smpl_pickle`
turns them into numpy arrays and scipy sparse matrices afterwards. Any other
global is refused with :class:`UnsafePickleError`, before anything is called.
"""

from __future__ import annotations

import _compat_pickle
import copyreg
import pickle
from pathlib import Path
from typing import Any

import numpy as np
import scipy.sparse

from fusion_model.body.errors import BodyModelFormatError, UnsafePickleError

__all__ = ["RestrictedUnpickler", "load_smpl_pickle"]

# (module, name) after mapping Python 2 names to Python 3 ones. These build
# numpy arrays, dtypes and scalars, and plain containers; none runs code
# chosen by the file (the classes they instantiate come from this list too).
_ALLOWED: dict[tuple[str, str], Any] = {
    ("numpy._core.multiarray", "_reconstruct"): np._core.multiarray._reconstruct,
    ("numpy._core.multiarray", "scalar"): np._core.multiarray.scalar,
    ("numpy._core.numeric", "_frombuffer"): np._core.numeric._frombuffer,
    ("numpy", "ndarray"): np.ndarray,
    ("numpy", "dtype"): np.dtype,
    ("copyreg", "_reconstructor"): copyreg._reconstructor,
    ("builtins", "object"): object,
    ("builtins", "set"): set,
    ("builtins", "frozenset"): frozenset,
    ("_codecs", "encode"): __import__("_codecs").encode,
}

_SPARSE_FORMATS = {
    "csc_matrix": "csc", "csc_array": "csc",
    "csr_matrix": "csr", "csr_array": "csr",
    "coo_matrix": "coo", "coo_array": "coo",
}


class _Placeholder:
    """An object that only stores the state the pickle gives it (no behaviour)."""

    qualname = "?"

    def __setstate__(self, state: Any) -> None:
        self.state = state


class _ChumpyPlaceholder(_Placeholder):
    pass


class _SparsePlaceholder(_Placeholder):
    sparse_format = "csc"


_placeholder_classes: dict[tuple[str, str], type[_Placeholder]] = {}


def _placeholder(base: type[_Placeholder], module: str, name: str, **attrs: Any) -> type[_Placeholder]:
    key = (module, name)
    if key not in _placeholder_classes:
        _placeholder_classes[key] = type(name, (base,), {"qualname": f"{module}.{name}", **attrs})
    return _placeholder_classes[key]


def _normalise(module: str, name: str) -> tuple[str, str]:
    """Python 2 names -> Python 3 (as ``pickle`` does), and numpy<2's ``numpy.core`` -> ``numpy._core``."""
    if (module, name) in _compat_pickle.NAME_MAPPING:
        module, name = _compat_pickle.NAME_MAPPING[(module, name)]
    elif module in _compat_pickle.IMPORT_MAPPING:
        module = _compat_pickle.IMPORT_MAPPING[module]
    if module == "numpy.core" or module.startswith("numpy.core."):
        module = "numpy._core" + module[len("numpy.core"):]
    return module, name


class RestrictedUnpickler(pickle.Unpickler):
    """Unpickler that resolves only numpy, scipy.sparse and chumpy globals (see module doc).

    ``source`` names the file in error messages.
    """

    def __init__(self, file: Any, source: str, **kwargs: Any) -> None:
        super().__init__(file, **kwargs)
        self.source = source

    def find_class(self, module: str, name: str) -> Any:
        raw = f"{module}.{name}"
        module, name = _normalise(module, name)
        if (module, name) in _ALLOWED:
            return _ALLOWED[(module, name)]
        if module == "chumpy" or module.startswith("chumpy."):
            return _placeholder(_ChumpyPlaceholder, module, name)
        if (module == "scipy.sparse" or module.startswith("scipy.sparse.")) and name in _SPARSE_FORMATS:
            return _placeholder(_SparsePlaceholder, module, name, sparse_format=_SPARSE_FORMATS[name])
        raise UnsafePickleError(
            f"{self.source}: refusing to unpickle global '{raw}': an SMPL-format .pkl holds only numpy "
            "arrays, scipy.sparse matrices and chumpy arrays, so this file is not one (or is unsafe); "
            "nothing from it was run"
        )

    def persistent_load(self, pid: Any) -> Any:
        raise UnsafePickleError(f"{self.source}: refusing a pickle persistent id ({pid!r}); not an SMPL-format file")


def _sparse_from_state(obj: _SparsePlaceholder, where: str) -> scipy.sparse.spmatrix:
    state = obj.state
    if not isinstance(state, dict) or "_shape" not in state:
        raise BodyModelFormatError(f"{where}: {obj.qualname} has no readable state")
    shape = tuple(int(n) for n in state["_shape"])
    if obj.sparse_format == "coo":
        row, col = state["coords"] if "coords" in state else (state["row"], state["col"])
        return scipy.sparse.coo_matrix((state["data"], (row, col)), shape=shape)
    make = scipy.sparse.csc_matrix if obj.sparse_format == "csc" else scipy.sparse.csr_matrix
    return make((state["data"], state["indices"], state["indptr"]), shape=shape)


def _resolve(value: Any, where: str) -> Any:
    """Replace placeholders inside ``value`` by numpy arrays / scipy sparse matrices."""
    if isinstance(value, _ChumpyPlaceholder):
        state = value.state
        # Only a bare ``Ch`` is data ('x' holds the array); subclasses are
        # expressions that need chumpy to evaluate.
        if value.qualname.rsplit(".", 1)[-1] != "Ch" or not isinstance(state, dict) or "x" not in state:
            raise BodyModelFormatError(
                f"{where}: is a chumpy expression ({value.qualname}), not a plain array; "
                "evaluate it once with chumpy (``.r``) and save the file as .npz"
            )
        return np.asarray(state["x"], dtype=np.float64)
    if isinstance(value, _SparsePlaceholder):
        return _sparse_from_state(value, where)
    if isinstance(value, dict):
        return {k: _resolve(v, f"{where}[{k!r}]") for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return type(value)(_resolve(v, f"{where}[{i}]") for i, v in enumerate(value))
    if isinstance(value, np.ndarray) and value.dtype == object:
        return np.array([_resolve(v, where) for v in value.ravel()], dtype=object).reshape(value.shape)
    return value


def load_smpl_pickle(path: str | Path) -> dict[str, Any]:
    """Read an SMPL-format ``.pkl`` into a dict of numpy arrays / scipy sparse matrices / strings.

    Python 2 pickles are read with ``encoding="latin1"`` (what numpy needs for
    their array bytes). Raises :class:`UnsafePickleError` for any global
    outside the allow-list (see module doc) and :class:`BodyModelFormatError`
    for a file that is not a pickled dict.
    """
    path = Path(path)
    with open(path, "rb") as f:
        try:
            data = RestrictedUnpickler(f, str(path), encoding="latin1").load()
        except UnsafePickleError:
            raise
        except (pickle.UnpicklingError, EOFError, TypeError, ValueError, AttributeError) as exc:
            raise BodyModelFormatError(f"{path}: not a readable SMPL-format pickle ({exc})") from exc
    if not isinstance(data, dict):
        raise BodyModelFormatError(f"{path}: expected a pickled dict of arrays, got {type(data).__name__}")
    return _resolve(data, str(path))
