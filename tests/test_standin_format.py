"""The stand-in body's file format: SMPL's keys, shapes, dtypes and invariants; npz round trip; cache."""

from __future__ import annotations

import numpy as np
import pytest

from fusion_model.skeleton import PARENTS
from fusion_model.standin import MODEL_KIND, SHAPE_MEANINGS, cache_path, standin_arrays, write_standin_npz
from fusion_model.standin import _cache

SMPL_KEYS = {"v_template", "f", "J_regressor", "weights", "shapedirs", "posedirs", "kintree_table"}


@pytest.fixture(scope="module")
def standin() -> dict[str, np.ndarray]:
    return standin_arrays()


def test_keys_shapes_dtypes(standin):
    assert set(standin) == SMPL_KEYS | {"model_kind", "description"}
    V = standin["v_template"].shape[0]
    assert V >= 6000
    expect = {
        "v_template": ((V, 3), np.float64), "J_regressor": ((24, V), np.float64),
        "weights": ((V, 24), np.float64), "shapedirs": ((V, 3, 10), np.float64),
        "posedirs": ((V, 3, 207), np.float64), "kintree_table": ((2, 24), np.int64),
    }
    for key, (shape, dtype) in expect.items():
        assert standin[key].shape == shape, key
        assert standin[key].dtype == dtype, key
    f = standin["f"]
    assert f.dtype == np.int64 and f.ndim == 2 and f.shape[1] == 3
    assert f.min() == 0 and f.max() == V - 1  # every vertex used, none out of range
    for key in SMPL_KEYS:
        assert np.isfinite(standin[key]).all(), key


def test_kintree_is_smpls(standin):
    kt = standin["kintree_table"]
    assert kt[0, 0] == 4294967295  # SMPL files store the root's parent as uint32 -1
    assert kt[0, 1:].tolist() == list(PARENTS[1:])
    assert kt[1].tolist() == list(range(24))


def test_weights_and_regressor_are_convex(standin):
    for key, axis in (("weights", 1), ("J_regressor", 1)):
        a = standin[key]
        assert a.min() >= 0.0, key
        np.testing.assert_allclose(a.sum(axis=axis), 1.0, atol=1e-12, err_msg=key)


def test_metadata_says_standin_not_smpl(standin):
    assert str(standin["model_kind"]) == MODEL_KIND == "mvfuse-standin"
    text = str(standin["description"])
    assert "stand-in" in text and "NOT SMPL" in text and "License-free" in text and "mvfuse" in text
    for meaning in SHAPE_MEANINGS:  # every shape direction is documented in the file itself
        assert meaning in text
    assert "dual-quaternion" in text  # how the pose correctives were made


def test_write_npz_round_trip(standin, tmp_path):
    path = write_standin_npz(tmp_path / "standin.npz")
    with np.load(path, allow_pickle=False) as data:  # no pickles: plain arrays and strings only
        assert set(data.files) == set(standin)
        for key in standin:
            assert data[key].dtype == standin[key].dtype, key
            np.testing.assert_array_equal(data[key], standin[key], err_msg=key)


def test_returns_fresh_copies():
    a = standin_arrays()
    a["v_template"][:] = 0.0
    assert np.any(standin_arrays()["v_template"])


def test_cache_location_follows_env(monkeypatch, tmp_path):
    monkeypatch.setenv("MVFUSE_CACHE", str(tmp_path / "c"))
    assert cache_path().parent == tmp_path / "c"
    assert cache_path().name.startswith("standin-v")


@pytest.mark.slow
def test_rebuild_on_bad_cache_is_bit_identical(standin, monkeypatch, tmp_path):
    """A corrupt cache file is rebuilt from scratch, and the rebuild equals the cached arrays bit for bit."""
    monkeypatch.setenv("MVFUSE_CACHE", str(tmp_path))
    cache_path().write_bytes(b"not an npz")
    _cache._cached_arrays.cache_clear()
    try:
        rebuilt = standin_arrays()
    finally:
        _cache._cached_arrays.cache_clear()
    for key in standin:
        np.testing.assert_array_equal(rebuilt[key], standin[key], err_msg=key)
    with np.load(cache_path(), allow_pickle=False) as data:  # and the cache file was replaced
        np.testing.assert_array_equal(data["weights"], standin["weights"])
