"""The per-frame fusion exported as one ONNX graph runs on ONNX Runtime with the torch path's
output (issue 16, item 1): procedural and real motion with SAM 3D Body-level errors, any batch
and view count, masked views; standard operators only; the sidecar guards the body and weights."""

import json

import numpy as np
import pytest
import torch

pytest.importorskip("onnxruntime")
onnx = pytest.importorskip("onnx")

from fusion_model import load_fusion_model  # noqa: E402
from fusion_model.evaluate import benchmark_batch  # noqa: E402
from fusion_model.graph_runtime import with_runtime  # noqa: E402
from fusion_model.onnx_graph import OPSET, OnnxFusion, export_onnx  # noqa: E402

from _fusion_helpers import CMU, real_motion_batch  # noqa: E402



@pytest.fixture(scope="module")
def model():
    return load_fusion_model()


@pytest.fixture(scope="module")
def graph(model, tmp_path_factory):
    return export_onnx(model, tmp_path_factory.mktemp("onnx") / "fusion")


@pytest.fixture(scope="module")
def engine(model, graph):
    return OnnxFusion(model, graph, threads=1)


def _camera_frame(b):
    return torch.einsum("bcij,bcnj->bcni", b.R, b.points) + b.t[:, :, None]


def _assert_parity(model, engine, b, mask):
    with torch.inference_mode():
        want = model.fuse(_camera_frame(b), b.R, b.t, mask, return_vertices=True)
    got = engine.fuse(_camera_frame(b), b.R, b.t, mask, return_vertices=True)
    for name in ("joints", "vertices", "transl"):
        err = float((getattr(got, name) - getattr(want, name)).abs().max())
        assert err <= 1e-4, (name, err)
    assert float((got.view_weights - want.view_weights).abs().max()) <= 1e-4
    assert float((got.body_pose - want.body_pose).abs().max()) <= 1e-4


@pytest.mark.parametrize("views,frames", [(1, 5), (2, 16), (3, 7), (4, 9)])
def test_graph_matches_torch_on_procedural_motion(model, engine, views, frames):
    # Exported from a 2-view, 2-frame example: other counts must run (dynamic axes), masks too.
    b = benchmark_batch(model, views=views, frames=frames, seed=40 + views)
    mask = torch.ones(frames, views, dtype=torch.bool)
    if views > 1:
        mask[::4, 0] = False
        mask[2::4, -1] = False
    b.points[~mask] = float("nan")            # a masked view may hold anything
    _assert_parity(model, engine, b, mask)


@pytest.mark.skipif(not (CMU / "cartwheel.npz").exists(), reason="../shared/motion/cmu_amp (real CMU clips) absent")
def test_graph_matches_torch_on_real_motion(model, engine):
    b = real_motion_batch(model, "cartwheel", step=10, frames=24, seed=3)
    _assert_parity(model, engine, b, b.mask)


def test_graph_uses_standard_operators_only(graph):
    m = onnx.load(str(graph))
    onnx.checker.check_model(m)
    assert {o.domain for o in m.opset_import} <= {"", "ai.onnx"} and m.opset_import[0].version == OPSET
    assert {n.domain for n in m.graph.node} <= {""}
    # No linear-algebra operators a graph runtime may lack (there are none in ONNX; contrib ones exist).
    assert not {n.op_type for n in m.graph.node} & {"Inverse", "Det", "SVD", "Eig"}
    side = json.loads(graph.with_name(graph.name + ".json").read_text())
    assert side["opset"] == OPSET and side["outputs"][0] == "joints"


def test_sidecar_guards_body_and_weights(model, graph, tmp_path):
    side = graph.with_name(graph.name + ".json")
    meta = json.loads(side.read_text())
    for key, value, message in [("body", {**meta["body"], "fingerprint": "0" * 64}, "another body"),
                                ("model_digest", "feedfacefeedface", "re-export")]:
        bad = tmp_path / f"{key}.onnx"
        bad.write_bytes(graph.read_bytes())
        bad.with_name(bad.name + ".json").write_text(json.dumps({**meta, key: value}))
        with pytest.raises(ValueError, match=message):
            OnnxFusion(model, bad)
    lonely = tmp_path / "lonely.onnx"
    lonely.write_bytes(graph.read_bytes())
    with pytest.raises(FileNotFoundError, match="sidecar"):
        OnnxFusion(model, lonely)


def test_bad_input_is_refused_before_the_graph(model, engine):
    b = benchmark_batch(model, views=2, frames=3, seed=1)
    cam = _camera_frame(b)
    with pytest.raises(ValueError, match="every row"):
        engine.fuse(cam, b.R, b.t, torch.zeros(3, 2, dtype=torch.bool))
    cam[0, 0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="points_cam"):
        engine.fuse(cam, b.R, b.t)
    with pytest.raises(ValueError, match="refine"):
        engine.fuse(cam, b.R, b.t, refine=True)


def test_with_runtime_names_the_choices(model, engine):
    assert with_runtime(model, "torch") is model
    # Callers put models in eval mode; the torch model's eval() would hand back the torch model.
    assert engine.eval() is engine and engine.body is model.body
    with pytest.raises(AttributeError):
        OnnxFusion.__new__(OnnxFusion).body          # no model yet: an error, not a recursion
    with pytest.raises(ValueError, match="'torch', 'onnxruntime', 'aoti'"):
        with_runtime(model, "tensorrt")


def test_single_frame_call_as_the_live_path(model, engine):
    # [V, P, 3] for one frame, full body topology (the subsample is taken first), as teleop calls it.
    b = benchmark_batch(model, views=2, frames=1, seed=9)
    full = torch.zeros(2, model.body.num_vertices, 3)
    full[:, model.indices] = _camera_frame(b)[0]
    got = engine.fuse(full, b.R[0], b.t[0])
    with torch.inference_mode():
        want = model.fuse(full, b.R[0], b.t[0])
    assert np.allclose(got.joints.numpy(), want.joints.numpy(), atol=1e-4)


def test_cache_holds_one_export_per_weights_and_code(model, monkeypatch, tmp_path):
    # A graph traced by other code (an upgrade) is another file, not the stale one reused.
    import fusion_model.graph_runtime as graph_runtime
    from fusion_model.onnx_graph import cached_export

    first = cached_export(model, tmp_path)
    stamp = first.stat().st_mtime_ns
    assert cached_export(model, tmp_path) == first and first.stat().st_mtime_ns == stamp
    monkeypatch.setattr(graph_runtime, "graph_code_digest", lambda: "0123456789abcdef")
    other = cached_export(model, tmp_path)
    assert other != first and other.exists() and other.with_name(other.name + ".json").exists()
    assert graph_runtime.model_digest(model) in first.name and graph_runtime.model_digest(model) in other.name


def test_single_frames_run_on_a_fixed_shape_graph(model, graph, monkeypatch, tmp_path):
    # The live path: one frame of V views on a graph traced for exactly that (its shape arithmetic
    # folded), same outputs as torch, masked views too; a fixed graph refuses other shapes.
    monkeypatch.setenv("MVFUSE_CACHE", str(tmp_path))
    engine = OnnxFusion(model, graph, threads=1, frame_graphs=True)
    engine.prepare(3)
    frame = tmp_path / "onnx" / next(p.name for p in (tmp_path / "onnx").glob("*-frame3.onnx"))
    assert json.loads(frame.with_name(frame.name + ".json").read_text())["fixed_shape"] == [1, 3]
    assert len(onnx.load(str(frame)).graph.node) < 0.8 * len(onnx.load(str(graph)).graph.node)
    b = benchmark_batch(model, views=3, frames=4, seed=21)
    cam = _camera_frame(b)
    for k, mask in enumerate([torch.ones(3, dtype=torch.bool), torch.tensor([True, False, True])]):
        got = engine.fuse(cam[k], b.R[k], b.t[k], mask)
        with torch.inference_mode():
            want = model.fuse(cam[k], b.R[k], b.t[k], mask)
        assert float((got.joints - want.joints).abs().max()) <= 1e-4
        assert float((got.view_weights - want.view_weights).abs().max()) <= 1e-4
    assert set(engine._frames) == {3}
    fixed = OnnxFusion(model, frame, threads=1)
    with pytest.raises(ValueError, match="fixed_shape"):
        fixed.fuse(cam[:2], b.R[:2], b.t[:2])
