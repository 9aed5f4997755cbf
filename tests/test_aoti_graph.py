"""Single frames compiled by AOTInductor (``--runtime aoti``) give the torch path's output:
procedural and real motion with SAM 3D Body-level errors, masked views; batches run in torch;
the compiled package is cached, guarded by its sidecar, and a missing compiler is a clear error.

One package (2 views) is compiled for the whole module: about 1.5 minutes on the 2-core machine."""

import json
import shutil

import pytest
import torch

import fusion_model.aoti_graph as aoti_graph
from fusion_model import load_fusion_model
from fusion_model.evaluate import benchmark_batch
from fusion_model.graph_runtime import cache_file, with_runtime, write_sidecar

from _fusion_helpers import CMU, real_motion_batch

pytestmark = [pytest.mark.slow,
              pytest.mark.skipif(shutil.which("g++") is None and shutil.which("c++") is None,
                                 reason="no C++ compiler: runtime 'aoti' cannot compile")]


@pytest.fixture(scope="module")
def model():
    return load_fusion_model()


@pytest.fixture(scope="module")
def cache(tmp_path_factory):
    return tmp_path_factory.mktemp("aoti")


@pytest.fixture(scope="module")
def engine(model, cache):
    engine = aoti_graph.AotiFusion(model, cache_dir=cache)
    engine.prepare(2)
    return engine


def _camera_frame(b):
    return torch.einsum("bcij,bcnj->bcni", b.R, b.points) + b.t[:, :, None]


def _assert_frames_match(model, engine, b, mask):
    cam = _camera_frame(b)
    for k in range(cam.shape[0]):
        got = engine.fuse(cam[k], b.R[k], b.t[k], mask[k], return_vertices=True)
        with torch.inference_mode():
            want = model.fuse(cam[k], b.R[k], b.t[k], mask[k], return_vertices=True)
        for name in ("joints", "vertices", "transl", "body_pose", "global_orient", "view_weights"):
            err = float((getattr(got, name) - getattr(want, name)).abs().max())
            assert err <= 1e-4, (k, name, err)
        assert torch.isfinite(got.joints).all()


def test_single_frames_match_torch_on_procedural_motion(model, engine):
    b = benchmark_batch(model, views=2, frames=6, seed=61)
    mask = torch.ones(6, 2, dtype=torch.bool)
    mask[1, 0] = mask[4, 1] = False
    b.points[~mask] = float("nan")            # a masked view may hold anything
    _assert_frames_match(model, engine, b, mask)
    assert set(engine._frames) == {2}


@pytest.mark.skipif(not (CMU / "cartwheel.npz").exists(), reason="../shared/motion/cmu_amp (real CMU clips) absent")
def test_single_frames_match_torch_on_real_motion(model, engine):
    b = real_motion_batch(model, "cartwheel", step=40, frames=6, seed=5)
    _assert_frames_match(model, engine, b, b.mask)


def test_batches_run_in_torch(model, engine):
    b = benchmark_batch(model, views=3, frames=5, seed=62)
    got = engine.fuse(_camera_frame(b), b.R, b.t)
    with torch.inference_mode():
        want = model.fuse(_camera_frame(b), b.R, b.t)
    assert torch.equal(got.joints, want.joints)
    with torch.inference_mode():
        assert torch.equal(engine.fuse_world(b.points, b.R, b.t).joints, model.fuse_world(b.points, b.R, b.t).joints)
    assert set(engine._frames) == {2}                 # nothing compiled for the 3-view batch
    assert with_runtime(model, "aoti").runtime == "aoti"


def test_package_is_cached_and_guarded(model, engine, cache, monkeypatch, tmp_path):
    path = cache_file(model, "aoti", ".pt2", cache, frame_views=2)
    stamp = path.stat().st_mtime_ns
    meta = json.loads(path.with_name(path.name + ".json").read_text())
    assert meta["fixed_shape"] == [1, 2] and meta["format"] == aoti_graph.FORMAT

    def no_compile(*args, **kwargs):
        raise AssertionError("compiled again although the cache holds the package")

    monkeypatch.setattr(aoti_graph, "compile_frame_package", no_compile)
    again = aoti_graph.AotiFusion(model, cache_dir=cache)
    again.prepare(2)
    assert path.stat().st_mtime_ns == stamp
    # A package whose sidecar names other weights is refused, by key.
    other = cache_file(model, "aoti", ".pt2", tmp_path, frame_views=2)
    other.parent.mkdir(parents=True, exist_ok=True)
    shutil.copy(path, other)
    other.with_name(other.name + ".json").write_text(json.dumps({**meta, "model_digest": "feedfacefeedface"}))
    with pytest.raises(ValueError, match="model_digest"):
        aoti_graph.AotiFusion(model, cache_dir=tmp_path).prepare(2)


def test_bad_input_is_refused_before_the_package(model, engine):
    b = benchmark_batch(model, views=2, frames=1, seed=63)
    cam = _camera_frame(b)[0]
    with pytest.raises(ValueError, match="every row"):
        engine.fuse(cam, b.R[0], b.t[0], torch.zeros(2, dtype=torch.bool))
    cam[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="points_cam"):
        engine.fuse(cam, b.R[0], b.t[0])
    with pytest.raises(ValueError, match="refine"):
        engine.fuse(cam, b.R[0], b.t[0], refine=True)


def test_a_damaged_package_is_a_clear_error(model, tmp_path):
    path = cache_file(model, "aoti", ".pt2", tmp_path, frame_views=2)
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes(b"not a package")
    write_sidecar(path, model, aoti_graph.FORMAT, [1, 2])
    with pytest.raises(RuntimeError, match="does not load.*delete it"):
        aoti_graph.AotiFusion(model, cache_dir=tmp_path).prepare(2)


def test_no_compiler_is_a_clear_error(model, monkeypatch, tmp_path):
    monkeypatch.setattr(aoti_graph.shutil, "which", lambda name: None)
    with pytest.raises(RuntimeError, match="no compiler"):
        aoti_graph.compile_frame_package(model, tmp_path / "fusion", 2)


def test_model_compile_fills_the_cache_ahead_of_the_live_start(model, engine, cache, monkeypatch, tmp_path):
    # `mvfuse model compile --views ...`: a cached package is listed, a missing one compiled (here by a
    # stand-in compiler that writes what the real one does, to keep the suite to one compile).
    from _fusion_helpers import run_cli

    monkeypatch.setenv("MVFUSE_CACHE", str(tmp_path))
    done = cache_file(model, "aoti", ".pt2", cache, frame_views=2)
    target = cache_file(model, "aoti", ".pt2", frame_views=2)
    target.parent.mkdir(parents=True)
    shutil.copy(done, target)
    shutil.copy(done.with_name(done.name + ".json"), target.with_name(target.name + ".json"))
    compiled = []

    def fake_compile(model, path, views):
        compiled.append(views)
        path.write_bytes(b"package")
        write_sidecar(path, model, aoti_graph.FORMAT, [1, views], compile_s=1.0)
        return path

    monkeypatch.setattr(aoti_graph, "compile_frame_package", fake_compile)
    rc, out = run_cli("model", "compile", "--views", "2", "3", "--json")
    assert rc == 0 and compiled == [3]
    rows = {r["views"]: r for r in json.loads(out)["result"]}
    assert rows[2]["cached"] and rows[2]["package"] == str(target)
    assert not rows[3]["cached"] and rows[3]["compile_s"] == 1.0
    assert aoti_graph.AotiFusion(model).fuse(*_one_frame(model)).joints.shape == (1, 24, 3)   # the copied package runs
    with pytest.raises(SystemExit, match="at least 1"):
        run_cli("model", "compile", "--views", "0")


def _one_frame(model):
    b = benchmark_batch(model, views=2, frames=1, seed=64)
    return _camera_frame(b)[0], b.R[0], b.t[0]
