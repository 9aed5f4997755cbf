"""Loading SMPL-format body models: chumpy pickles without chumpy, refused globals, .npz, stand-in."""

from __future__ import annotations

import contextlib
import os
import pickle
import sys
import types
from pathlib import Path

import numpy as np
import pytest
import scipy.sparse
import torch

from fusion_model import load_body_model
from fusion_model.body import BodyModel, BodyModelFormatError, UnsafePickleError, load_body_arrays
from fusion_model.body.safe_pickle import load_smpl_pickle
from fusion_model.body.synthetic import random_body_arrays
from fusion_model.skeleton import PARENTS

SHARED = Path(__file__).resolve().parents[1].parent / "shared"


@pytest.fixture(scope="module")
def arrays():
    return random_body_arrays(num_vertices=300, num_faces=400, seed=3)


def _kintree():
    # SMPL stores the root's parent as uint32's 4294967295.
    return np.stack([np.array(PARENTS, dtype=np.int64) % 2**32, np.arange(24)]).astype(np.uint32)


def _smpl_dict(a):
    return dict(
        v_template=a.v_template, f=a.faces.astype(np.uint32), J_regressor=scipy.sparse.csc_matrix(a.J_regressor),
        weights=a.weights, shapedirs=a.shapedirs, posedirs=a.posedirs, kintree_table=_kintree(),
        bs_style="lbs", bs_type="lrotmin",
    )


@contextlib.contextmanager
def _fake_chumpy():
    """Register stand-in ``chumpy`` / ``chumpy.ch`` modules (pickling only), then remove them."""
    ch_mod = types.ModuleType("chumpy.ch")

    class Ch:
        # chumpy's Ch.__getstate__ returns its __dict__ minus caches: 'x' and bookkeeping.
        def __init__(self, x):
            self.x = np.asarray(x, dtype=np.float64)
            self._dirty_vars = {"x"}
            self._itr = None
            self._depends_on_deps = {}
            self._make_dense = False
            self._make_sparse = False

    Ch.__module__ = "chumpy.ch"
    Ch.__qualname__ = "Ch"
    ch_mod.Ch = Ch
    root = types.ModuleType("chumpy")
    root.ch = ch_mod
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
    sys.modules.update({"chumpy": root, "chumpy.ch": ch_mod})
    try:
        yield Ch
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v


@pytest.mark.parametrize("protocol", [0, 2])
def test_chumpy_pickle_loads_without_chumpy(tmp_path, arrays, protocol):
    data = _smpl_dict(arrays)
    with _fake_chumpy() as Ch:
        for key in ("v_template", "shapedirs", "posedirs", "weights"):
            data[key] = Ch(data[key])
        path = tmp_path / "SMPL_NEUTRAL.pkl"
        path.write_bytes(pickle.dumps(data, protocol=protocol))
    assert "chumpy" not in sys.modules
    model = load_body_model(path, dtype=torch.float64)
    assert "chumpy" not in sys.modules
    assert model.kind == "smpl" and model.num_vertices == 300 and model.num_betas == 10
    assert model.parents == PARENTS
    np.testing.assert_array_equal(model.faces, arrays.faces)
    np.testing.assert_array_equal(model.v_template.numpy(), arrays.v_template)
    np.testing.assert_array_equal(model.J_regressor.numpy(), arrays.J_regressor)
    assert model.fingerprint == BodyModel(arrays).fingerprint


def test_python2_era_scipy_sparse_path_is_read(tmp_path, arrays, monkeypatch):
    """Old SMPL files name ``scipy.sparse.csc.csc_matrix`` with its attributes as pickled state."""
    legacy = types.ModuleType("scipy.sparse.csc")

    class csc_matrix:  # what scipy < 1.8 pickled: the instance __dict__
        def __init__(self, m):
            m = scipy.sparse.csc_matrix(m)
            self._shape, self.data, self.indices, self.indptr = m.shape, m.data, m.indices, m.indptr
            self.maxprint = 50

    csc_matrix.__module__ = "scipy.sparse.csc"
    csc_matrix.__qualname__ = "csc_matrix"
    legacy.csc_matrix = csc_matrix
    data = _smpl_dict(arrays)
    monkeypatch.setitem(sys.modules, "scipy.sparse.csc", legacy)
    data["J_regressor"] = csc_matrix(arrays.J_regressor)
    path = tmp_path / "legacy.pkl"
    path.write_bytes(pickle.dumps(data, protocol=2))
    monkeypatch.undo()
    loaded = load_smpl_pickle(path)
    assert scipy.sparse.issparse(loaded["J_regressor"])
    np.testing.assert_array_equal(loaded["J_regressor"].toarray(), arrays.J_regressor)


def _malicious(tmp_path, global_ref: bytes, name: str) -> Path:
    # Protocol-0 pickle: GLOBAL <module> <name>, then REDUCE with one string argument.
    marker = tmp_path / f"pwned_{name}"
    payload = b"c" + global_ref + b"\n(V" + f"touch {marker}".encode() + b"\ntR."
    path = tmp_path / f"{name}.pkl"
    path.write_bytes(payload)
    return path


@pytest.mark.parametrize("ref,shown", [
    (b"os\nsystem", "os.system"),
    (b"posix\nsystem", "posix.system"),
    (b"__builtin__\neval", "__builtin__.eval"),
    (b"builtins\nexec", "builtins.exec"),
    (b"subprocess\ncall", "subprocess.call"),
])
def test_other_globals_are_refused_and_nothing_runs(tmp_path, ref, shown):
    path = _malicious(tmp_path, ref, shown.replace(".", "_"))
    with pytest.raises(UnsafePickleError, match=rf"{path}.*'{shown}'") as info:
        load_body_model(path)
    assert isinstance(info.value, ValueError)
    assert not list(tmp_path.glob("pwned_*"))


def test_reduce_through_allowed_numpy_class_cannot_smuggle_a_call(tmp_path):
    # A real pickle whose dict holds an object with a __reduce__ naming os.system.
    class Evil:
        def __reduce__(self):
            return (os.system, ("true",))

    path = tmp_path / "evil.pkl"
    path.write_bytes(pickle.dumps({"v_template": np.zeros((3, 3)), "x": Evil()}, protocol=2))
    with pytest.raises(UnsafePickleError, match="system"):
        load_smpl_pickle(path)


def test_chumpy_expression_is_named(tmp_path, arrays):
    data = _smpl_dict(arrays)
    with _fake_chumpy():
        ops = types.ModuleType("chumpy.ch_ops")

        class add:  # a chumpy expression: evaluating it would need chumpy
            def __init__(self):
                self.a, self.b = 1.0, 2.0

        add.__module__ = "chumpy.ch_ops"
        add.__qualname__ = "add"
        ops.add = add
        sys.modules["chumpy.ch_ops"] = ops
        try:
            data["shapedirs"] = add()
            path = tmp_path / "expr.pkl"
            path.write_bytes(pickle.dumps(data, protocol=2))
        finally:
            sys.modules.pop("chumpy.ch_ops")
    with pytest.raises(BodyModelFormatError, match=r"'shapedirs'.*chumpy\.ch_ops\.add"):
        load_body_model(path)


def _save_npz(path, a, **override):
    d = dict(v_template=a.v_template, f=a.faces, J_regressor=a.J_regressor, weights=a.weights,
             shapedirs=a.shapedirs, posedirs=a.posedirs, kintree_table=_kintree())
    d.update(override)
    np.savez(path, **{k: v for k, v in d.items() if v is not None})
    return path


def test_npz_round_trip_dense_sparse_and_posedirs_layouts(tmp_path, arrays):
    a = arrays
    V = a.num_vertices
    ref = BodyModel(a, dtype=torch.float64)
    sp = scipy.sparse.csc_matrix(a.J_regressor)
    variants = {
        "dense": {},
        "sparse": dict(J_regressor=None, J_regressor_data=sp.data, J_regressor_indices=sp.indices,
                       J_regressor_indptr=sp.indptr, J_regressor_shape=np.array(sp.shape)),
        "posedirs_flat": dict(posedirs=a.posedirs.reshape(V * 3, 207)),
        "posedirs_smplx": dict(posedirs=a.posedirs.reshape(V * 3, 207).T),
    }
    g = torch.Generator().manual_seed(0)
    aa = torch.randn(2, 24, 3, generator=g, dtype=torch.float64)
    want = ref(aa[:, 0], aa[:, 1:], rotation="axis_angle").vertices
    for name, override in variants.items():
        model = load_body_model(_save_npz(tmp_path / f"{name}.npz", a, **override), dtype=torch.float64)
        assert model.kind == "npz", name
        assert model.fingerprint == ref.fingerprint, name
        torch.testing.assert_close(model(aa[:, 0], aa[:, 1:], rotation="axis_angle").vertices, want, rtol=0, atol=1e-12)


def test_npz_model_kind_and_num_betas(tmp_path, arrays):
    path = _save_npz(tmp_path / "standin_like.npz", arrays, model_kind=np.array("mvfuse-standin"),
                     description=np.array("procedural"))
    model = load_body_model(path, num_betas=4)
    assert model.kind == "mvfuse-standin" and model.description == "procedural" and model.num_betas == 4
    assert model.fingerprint != load_body_model(path).fingerprint
    with pytest.raises(BodyModelFormatError, match="num_betas=11"):
        load_body_model(path, num_betas=11)


@pytest.mark.parametrize("key,bad,expect", [
    ("v_template", np.zeros((300, 2)), r"'v_template'.*\[V, 3\].*\[300, 2\]"),
    ("f", np.zeros((10, 3)), r"'f'.*integer"),
    ("f", np.full((10, 3), 300), r"'f'.*\[0, 300\)"),
    ("J_regressor", np.zeros((23, 300)), r"'J_regressor'.*\[24, 300\].*\[23, 300\]"),
    ("weights", np.zeros((300, 23)), r"'weights'.*\[300, 24\].*\[300, 23\]"),
    ("shapedirs", np.zeros((299, 3, 10)), r"'shapedirs'.*\[300, 3, S\].*\[299, 3, 10\]"),
    ("posedirs", np.zeros((300, 3, 200)), r"'posedirs'.*\[300, 3, 207\].*\[300, 3, 200\]"),
    ("kintree_table", np.zeros((2, 55)), r"'kintree_table'.*24 joints.*55 joints \(SMPL-H, SMPL-X"),
    ("kintree_table", np.zeros((3, 24)), r"'kintree_table'.*\[2, 24\]"),
    ("kintree_table", np.stack([np.r_[-1, np.zeros(23)], np.arange(24)]), r"'kintree_table'.*SMPL's kinematic tree"),
    ("weights", np.full((300, 24), np.nan), r"'weights'.*non-finite"),
])
def test_wrong_arrays_name_file_and_key(tmp_path, arrays, key, bad, expect):
    path = _save_npz(tmp_path / "bad.npz", arrays, **{key: bad})
    with pytest.raises(BodyModelFormatError, match=expect) as info:
        load_body_model(path)
    assert str(path) in str(info.value)


def test_missing_key_and_missing_file_and_bad_format(tmp_path, arrays):
    path = _save_npz(tmp_path / "nokey.npz", arrays, weights=None)
    with pytest.raises(BodyModelFormatError, match=r"missing key\(s\) \['weights'\]"):
        load_body_model(path)
    with pytest.raises(FileNotFoundError, match="nope.pkl"):
        load_body_model(tmp_path / "nope.pkl")
    (tmp_path / "model.obj").write_text("v 0 0 0\n")
    with pytest.raises(BodyModelFormatError, match=r"\.obj"):
        load_body_model(tmp_path / "model.obj")
    (tmp_path / "junk.pkl").write_bytes(b"not a pickle")
    with pytest.raises(BodyModelFormatError, match="junk.pkl"):
        load_body_model(tmp_path / "junk.pkl")
    with pytest.raises(FileNotFoundError, match="folder"):
        load_body_model(tmp_path)


def test_pickled_object_in_npz_is_refused(tmp_path, arrays):
    path = tmp_path / "obj.npz"
    d = dict(v_template=arrays.v_template, f=arrays.faces, weights=arrays.weights, shapedirs=arrays.shapedirs,
             posedirs=arrays.posedirs, kintree_table=_kintree(),
             J_regressor=np.array(scipy.sparse.csc_matrix(arrays.J_regressor), dtype=object))
    np.savez(path, **d)
    with pytest.raises(BodyModelFormatError, match="'J_regressor'.*pickled"):
        load_body_model(path)


def test_fingerprint_ignores_dtype_and_device_but_not_content(arrays):
    f32 = BodyModel(arrays).fingerprint
    assert f32 == BodyModel(arrays, dtype=torch.float64).fingerprint
    assert len(f32) == 16 and int(f32, 16) >= 0
    other = random_body_arrays(num_vertices=300, num_faces=400, seed=4)
    assert BodyModel(other).fingerprint != f32


def _standin_available() -> bool:
    try:
        import fusion_model.standin  # noqa: F401
    except ImportError:
        return False
    return True


@pytest.mark.skipif(not _standin_available(), reason="fusion_model.standin (the stand-in body) is not installed yet")
def test_standin_loads():
    model = load_body_model("standin")
    assert model.kind == "mvfuse-standin"
    assert model.fingerprint == load_body_model("standin").fingerprint
    eye = torch.eye(3)
    out = model(eye[None], eye.expand(1, 23, 3, 3))
    torch.testing.assert_close(out.vertices[0], model.v_template, rtol=0, atol=0)


@pytest.mark.skipif(not (SHARED / "mhr" / "example_smplx_poses.npy").exists(),
                    reason="../shared/mhr/example_smplx_poses.npy not present")
def test_real_smplx_poses_give_finite_bodies():
    poses = torch.as_tensor(np.load(SHARED / "mhr" / "example_smplx_poses.npy")[:, :66], dtype=torch.float32)
    model = load_body_model("standin") if _standin_available() else BodyModel(random_body_arrays())
    out = model(poses[:, :3], poses[:, 3:66], rotation="axis_angle")
    assert out.vertices.shape == (len(poses), model.num_vertices, 3)
    assert torch.isfinite(out.vertices).all() and torch.isfinite(out.joints).all()
    # Posing moves the body but keeps bone lengths (rigid FK).
    rest = model(torch.zeros(len(poses), 3), torch.zeros(len(poses), 21, 3), rotation="axis_angle").joints
    bones = [(p, c) for c, p in enumerate(PARENTS) if p >= 0]
    length = lambda j: torch.stack([(j[:, c] - j[:, p]).norm(dim=-1) for p, c in bones], 1)  # noqa: E731
    torch.testing.assert_close(length(out.joints), length(rest), rtol=0, atol=1e-5)
