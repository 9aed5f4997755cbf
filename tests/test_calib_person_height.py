"""The person's standing height from posture-invariant bone lengths (calib.person_height) and each
prediction's own standing height from its surface (multiview.person_inputs.standing_heights),
against the body model's rest pose."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from calib.person_height import chain_length, median_chain_length, standing_height_from_bones


@pytest.fixture(scope="module")
def body():
    from fusion_model.body import load_body_model

    return load_body_model("standin")


def _posed(body, betas: np.ndarray, pose_aa: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices and joints ``(F, V, 3)``, ``(F, 24, 3)`` of ``body`` in ``F`` poses (axis-angle ``(F, 21, 3)``)."""
    from fusion_model.rotations import axis_angle_to_matrix

    F = len(pose_aa)
    with torch.no_grad():
        out = body(torch.eye(3, dtype=body.dtype).expand(F, 3, 3),
                   axis_angle_to_matrix(torch.as_tensor(pose_aa, dtype=body.dtype)),
                   torch.as_tensor(np.repeat(betas[None], F, 0), dtype=body.dtype))
    return out.vertices.numpy().astype(np.float64), out.joints.numpy().astype(np.float64)


def test_chain_length_is_the_sum_of_the_bones_and_ignores_the_posture(body):
    rng = np.random.default_rng(0)
    betas = np.zeros(body.num_betas)
    betas[:4] = rng.normal(0, 1, 4)
    _, J = _posed(body, betas, rng.normal(0, 0.4, (6, 21, 3)))
    L = chain_length(J, np.ones(J.shape[:2], bool))
    b = lambda a, c: np.linalg.norm(J[0, a] - J[0, c])  # noqa: E731
    ref = (b(7, 4) + b(4, 1) + b(1, 0) + b(8, 5) + b(5, 2) + b(2, 0)) / 2 + b(0, 3) + b(3, 6) + b(6, 9) + b(9, 12) + b(12, 15)
    assert np.allclose(L, ref, rtol=1e-6)  # every pose: rigid bones
    valid = np.ones(J.shape[:2], bool)
    valid[2, 4] = False
    assert np.isnan(chain_length(J, valid)[2]) and np.isfinite(chain_length(J, valid)[[0, 1, 3]]).all()


def test_standing_height_from_bones_recovers_a_scaled_person_in_any_posture(body):
    """Three views' bodies of a person in varied postures, each joint's rotation 6 deg off per view
    (a monocular estimator's pose error), combined (their mean) in a rig unit 1.3x the metre with
    1 cm of triangulation noise and a few wild frames: height = median ratio x chain within 0.3 %.
    The plain lengths of the combined bones are off by more (shortened by the views' spread,
    lengthened by the noise)."""
    rng = np.random.default_rng(1)
    betas = np.zeros(body.num_betas)
    betas[:3] = [1.0, -0.5, 0.3]
    pose = rng.normal(0, 0.3, (300, 21, 3))
    V, J = _posed(body, betas, pose)
    H = np.ptp(_posed(body, betas, np.zeros((1, 21, 3)))[0][0, :, 1])
    ok = np.ones(J.shape[:2], bool)
    ratios = H / chain_length(J, ok)
    views = np.stack([_posed(body, betas, pose + rng.normal(0, np.radians(6), pose.shape))[1] for _ in range(3)], 1)
    views[::7, 2] = np.nan  # a view missing now and then
    tri = 1.3 * np.nanmean(views, axis=1) + rng.normal(0, 0.01, J.shape)
    tri[::20] += rng.normal(0, 0.3, tri[::20].shape)  # wild frames (swaps, bad views)
    got = standing_height_from_bones(tri, ok, views, ratios)
    assert abs(got / (1.3 * H) - 1) < 0.003, (got, 1.3 * H)
    plain = np.median(ratios) * np.nanmedian(chain_length(tri, ok))
    assert abs(plain / (1.3 * H) - 1) > 2 * abs(got / (1.3 * H) - 1), (plain, got, 1.3 * H)
    # The head top's height in a bent posture is no measure of it; the bones still are.
    assert np.ptp(V[:, :, 1], axis=1).min() < 0.97 * H
    assert np.isnan(standing_height_from_bones(tri, ok, views, np.array([np.nan])))
    assert np.isnan(median_chain_length(tri, np.zeros(J.shape[:2], bool), views))


def test_standing_heights_of_predictions_match_the_rest_pose(body):
    from multiview.person_inputs import standing_heights

    rng = np.random.default_rng(2)
    T, P = 3, 2
    Hs = np.zeros((T, P))
    verts = np.zeros((T, P, body.num_vertices, 3))
    for p in range(P):
        betas = np.zeros(body.num_betas)
        betas[:5] = rng.normal(0, 1, 5)
        V, _ = _posed(body, betas, rng.normal(0, 0.3, (T, 21, 3)))
        verts[:, p] = V + [0.2, -0.1, 3.0]  # anywhere in the camera frame
        Hs[:, p] = np.ptp(_posed(body, betas, np.zeros((1, 21, 3)))[0][0, :, 1])
    valid = np.ones((T, P), bool)
    valid[1, 0] = False
    got = standing_heights(verts, valid)
    assert np.isnan(got[1, 0])
    assert np.allclose(got[valid], Hs[valid], rtol=2e-3), (got, Hs)
    assert standing_heights(verts[:, :, :100], valid) is None  # not the stand-in's topology
