"""Checkpoints: bit-exact round trip; refusal of a checkpoint made for another body model."""

import dataclasses
import json

import numpy as np
import pytest
import torch
from _fusion_helpers import indices, standin, synth_batch, untrained_model

from fusion_model.body import BodyModel
from fusion_model.checkpoint import BodyModelMismatchError, CheckpointError, load_fusion_model, save_checkpoint
from fusion_model.prior import PosePrior


@pytest.mark.parametrize("ray_view", [False, True])
def test_round_trip_gives_identical_outputs(tmp_path, ray_view):
    m = untrained_model(ray_view=ray_view)
    m.prior = PosePrior(hidden=32)
    with torch.no_grad():
        m.prior.mlp[-1].weight.normal_(0, 0.01)
    (tmp_path / "run").mkdir()
    st, js = save_checkpoint(tmp_path / "run", m, {"note": "test"})
    assert st.name == "model.safetensors" and js.name == "model.json" and st.parent.name == "run"
    meta = json.loads(js.read_text())
    assert meta["subsample_indices"] == [int(i) for i in m.indices]
    assert meta["body"]["fingerprint"] == m.body.fingerprint
    assert meta["training"]["note"] == "test"
    loaded = load_fusion_model(tmp_path / "run")
    b = synth_batch(4)
    with torch.no_grad():
        for refine in (False, True):
            a = m.fuse_world(b.points, b.R, b.t, b.mask, refine=refine)
            c = loaded.fuse_world(b.points, b.R, b.t, b.mask, refine=refine)
            for x, y in zip((a.joints, a.betas, a.view_weights, a.body_pose), (c.joints, c.betas, c.view_weights, c.body_pose)):
                assert torch.equal(x, y)
    # The other spellings of the same checkpoint.
    want = loaded.net.state_dict()
    for other in (load_fusion_model(st), load_fusion_model(js.with_suffix(""))):
        got = other.net.state_dict()
        assert got.keys() == want.keys() and all(torch.equal(got[k], want[k]) for k in want)


def test_checkpoint_for_another_body_model_is_refused(tmp_path):
    m = untrained_model()
    save_checkpoint(tmp_path / "run", m)
    arrays, _ = standin()
    other = BodyModel(dataclasses.replace(arrays, v_template=arrays.v_template * 1.01))
    assert other.fingerprint != m.body.fingerprint
    with pytest.raises(BodyModelMismatchError, match=f"{m.body.fingerprint}.*{other.fingerprint}"):
        load_fusion_model(tmp_path / "run", body=other)


def test_malformed_checkpoints_name_the_file_and_key(tmp_path):
    m = untrained_model()
    st, js = save_checkpoint(tmp_path / "run", m)      # a NAME: run.safetensors + run.json
    assert js.name == "run.json"
    meta = json.loads(js.read_text())
    del meta["subsample_indices"]
    js.write_text(json.dumps(meta))
    with pytest.raises(CheckpointError, match="run.json: missing key 'subsample_indices'"):
        load_fusion_model(tmp_path / "run")
    js.write_text("{")
    with pytest.raises(CheckpointError, match="not valid JSON"):
        load_fusion_model(tmp_path / "run")
    with pytest.raises(FileNotFoundError, match="no such fusion checkpoint"):
        load_fusion_model(tmp_path / "nowhere")


def test_subsample_indices_must_fit_the_body():
    from fusion_model.fusion import FusionModel

    m = untrained_model()
    bad = np.asarray(m.indices).copy()
    bad[0] = m.body.num_vertices
    with pytest.raises(ValueError, match="indices"):
        FusionModel(m.net, m.body, bad, arrays=standin()[0])


def test_a_first_release_checkpoint_still_loads(tmp_path):
    # Checkpoints written before the network had `rank`, `gelu` and `ray_view` keys describe a
    # full-rank input layer, exact GELU and no ray view; they must load as exactly that.
    from fusion_model.fusion import FusionModel
    from fusion_model.network import FusionNet, NetworkConfig

    torch.manual_seed(0)
    arrays, body = standin()
    net = FusionNet(NetworkConfig(num_points=300, hidden=64, feature=32, decoder_hidden=64, rank=0, gelu="none"))
    with torch.no_grad():
        net.decoder[-1].weight.normal_(0, 0.05)
    m = FusionModel(net, body, indices(300), arrays=arrays).eval()
    st, js = save_checkpoint(tmp_path, m)
    meta = json.loads(js.read_text())
    for key in ("rank", "gelu", "ray_view"):
        del meta["network"][key]
    js.write_text(json.dumps(meta))
    loaded = load_fusion_model(tmp_path)
    assert (loaded.net.config.rank, loaded.net.config.gelu, loaded.net.config.ray_view) == (0, "none", False)
    b = synth_batch(4)
    with torch.no_grad():
        assert torch.equal(m.fuse_world(b.points, b.R, b.t, b.mask).joints, loaded.fuse_world(b.points, b.R, b.t, b.mask).joints)
