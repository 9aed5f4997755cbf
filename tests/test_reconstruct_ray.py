"""Reconstruction with the Ray executor on a local 2-CPU Ray: identical to local runs, resume, failures (issue 17)."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from _recon_helpers import weights_for_tests
from fusion_model.body import load_body_model
from multiview.reconstruct import ReconstructConfig, Reconstruction, reconstruct
from multiview.reconstruct_ray import ExecutorError, import_ray, parse_executor
from multiview.result import load_result
from multiview.synth_capture import SynthCaptureConfig, synth_capture

FIELDS = ("person_ids", "valid", "single_view", "filled", "global_orient", "body_pose", "betas", "transl", "joints",
          "view_weights", "timestamps")
CFG = ReconstructConfig(chunk_frames=8)


def test_executor_names_and_a_clear_error_without_ray(monkeypatch) -> None:
    assert parse_executor("local") == ("local", None)
    assert parse_executor("ray") == ("ray", None)
    assert parse_executor("ray:ray://head:10001") == ("ray", "ray://head:10001")
    with pytest.raises(ExecutorError, match="local | ray | ray:ADDRESS"):
        parse_executor("dask")
    from multiview.reconstruct_ray import _check_reachable

    with pytest.raises(ExecutorError, match="nothing answers there"):
        _check_reachable("127.0.0.1:1")  # no cluster: refused at once, not after Ray's minutes of retries
    monkeypatch.setitem(sys.modules, "ray", None)  # import ray -> ImportError, as where it is not installed
    with pytest.raises(ExecutorError, match=r"pip install 'mvfuse\[ray\]'"):
        import_ray()


@pytest.fixture(scope="module")
def ray_session():
    ray = pytest.importorskip("ray")
    ray.init(address="local", num_cpus=2, include_dashboard=False, object_store_memory=128 * 2**20,
             logging_level="warning")

    def _import_pipeline() -> bool:  # nested: Ray ships it by value (the workers cannot import tests/)
        import multiview.reconstruct  # noqa: F401 - torch and the pipeline: most of a worker's start-up

        return True

    # Both workers start importing now, while the captures and local references are made.
    warm = [ray.remote(num_cpus=1)(_import_pipeline).remote() for _ in range(2)]
    yield ray
    ray.get(warm)
    ray.shutdown()


@pytest.fixture(scope="module")
def weights(tmp_path_factory) -> str:
    return weights_for_tests(tmp_path_factory)


@pytest.fixture(scope="module")
def captures(tmp_path_factory) -> list[Path]:
    root = tmp_path_factory.mktemp("captures")
    body = load_body_model("standin")
    out = []
    for seed, people in ((1, 2), (2, 1)):
        out.append(synth_capture(root / f"rec{seed}", SynthCaptureConfig(frames=30, people=people, seed=seed,
                                                                          layout="packed"), body).root)
    return out


@pytest.fixture()
def one_thread():
    """Local references fuse with one torch thread, as each Ray task does: then results are bit-identical."""
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_ray_equals_local_resumes_and_reports_a_failed_capture(ray_session, tmp_path: Path, weights: str,
                                                               captures: list[Path], one_thread) -> None:
    from multiview.reconstruct_ray import reconstruct_on_ray

    local = [reconstruct(c, tmp_path / "local" / f"{c.name}.npz", model=weights, config=CFG, progress=False).result
             for c in captures]
    out = tmp_path / "ray"
    # An interrupted earlier run left chunks 0 and 2 of the first capture: they are reused.
    partial = Reconstruction(captures[0], out / f"{captures[0].name}.npz", model=weights, config=CFG)
    partial.run_chunk(0)
    partial.run_chunk(2)
    broken = tmp_path / "broken"
    broken.mkdir()
    (broken / "capture.toml").write_text("not = [toml")
    summaries = reconstruct_on_ray([*captures, broken], out, model=weights, config=CFG, progress=False)
    assert [s["capture"] for s in summaries] == [str(c) for c in [*captures, broken]]
    assert summaries[0]["chunks"] == 4 and summaries[0]["chunks_reused"] == 2 and summaries[1]["chunks_reused"] == 0
    assert summaries[2]["result"] is None and "capture.toml" in summaries[2]["error"]
    for c, ref in zip(captures, local):
        got = load_result(out / f"{c.name}.npz")
        for f in FIELDS:
            assert np.array_equal(getattr(got, f), getattr(ref, f)), (c.name, f)
    assert not (out / f"{captures[0].name}.npz.work").exists()


def test_cli_one_capture_on_ray(tmp_path: Path, ray_session, weights: str, captures: list[Path], one_thread,
                                capsys) -> None:
    from multiview.cli import main

    assert main(["reconstruct", str(captures[1]), "-o", str(tmp_path / "one"), "--executor", "ray", "--model", weights,
                 "--chunk-frames", "8", "--json"]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["result"] == str(tmp_path / "one.npz") and s["people"] == 1 and s["frames"] == 30
    ref = reconstruct(captures[1], tmp_path / "ref.npz", model=weights, config=CFG, progress=False).result
    assert np.array_equal(load_result(tmp_path / "one.npz").joints, ref.joints)


def test_a_capture_whose_tasks_fail_is_reported_and_the_others_finish(ray_session, tmp_path: Path, weights: str,
                                                                      captures: list[Path], monkeypatch) -> None:
    import shutil

    import multiview.reconstruct_ray as rr

    doomed = tmp_path / "doomed"
    shutil.copytree(captures[1], doomed)

    class DriverOnly(Reconstruction):
        """The driver plans the capture, then its file goes: the workers (which import the real class) cannot read it."""

        def __init__(self, capture_dir, *args, **kwargs) -> None:  # noqa: ANN001
            super().__init__(capture_dir, *args, **kwargs)
            if Path(capture_dir) == doomed:
                (doomed / "cameras" / "cam1.npz").unlink()

    monkeypatch.setattr(rr, "Reconstruction", DriverOnly)
    cfg = ReconstructConfig(chunk_frames=10)  # another resume key than the other tests': no worker has it open
    summaries = rr.reconstruct_on_ray([doomed, captures[0]], tmp_path / "out", model=weights, config=cfg,
                                      progress=False)
    assert summaries[0]["result"] is None and "cam1.npz" in summaries[0]["error"], summaries[0]
    assert summaries[1]["people"] == 2 and load_result(tmp_path / "out" / f"{captures[0].name}.npz").num_frames == 30
