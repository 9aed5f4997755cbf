"""Offline smoothing: no lag on polynomial motion, rotations through 180 degrees, gaps filled or reported."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from fusion_model.body import BodyModel
from fusion_model.body.synthetic import random_body_arrays
from multiview.result import Result
from multiview.smoothing import smooth_result


@pytest.fixture(scope="module")
def body() -> BodyModel:
    return BodyModel(random_body_arrays(num_vertices=200, num_faces=100, seed=1), dtype=torch.float64)


def _joints_fn(body: BodyModel):
    def fn(go, bp, betas, transl):
        t = lambda a: torch.as_tensor(np.asarray(a), dtype=torch.float64)  # noqa: E731
        return body.joints(t(go), t(bp), t(betas), t(transl), rotation="axis_angle").numpy()
    return fn


def _result(go, bp, betas, transl, valid, body) -> Result:
    T = len(valid)
    j = _joints_fn(body)(go, bp, betas, transl)
    z = ~valid
    go, bp, betas, transl, j = (a.copy() for a in (go, bp, betas, transl, j))
    for a in (go, bp, betas, transl, j):
        a[z] = 0
    f32 = lambda a: a[None].astype(np.float32)  # noqa: E731
    return Result(np.arange(T) / 30.0, ("cam0",), np.array([0]), valid[None], np.zeros((1, T), bool), f32(go), f32(bp),
                  f32(betas), f32(transl), f32(j), np.ones((1, T, 1), np.float32), body.kind, body.fingerprint, 30.0)


def test_quadratic_motion_passes_without_lag_and_gaps(body: BodyModel) -> None:
    T = 60
    t = np.arange(T) / 30.0
    transl = np.stack([0.5 * t ** 2, 1.2 * t, np.full(T, 0.9)], 1)
    # Root yaw sweeping through 180 degrees: axis-angle jumps from +pi to -pi there.
    yaw = np.linspace(2.6, 3.7, T)
    go = Rotation.from_euler("z", yaw[:, None]).as_rotvec()
    bp = np.zeros((T, 21, 3))
    bp[:, 3, 0] = 0.3 * np.sin(2 * t)  # a slow knee bend
    betas = np.tile(np.linspace(-1, 1, body.num_betas), (T, 1))
    valid = np.ones(T, bool)
    valid[20:23] = False  # short gap: filled
    valid[40:50] = False  # long gap: reported
    res = _result(go, bp, betas, transl, valid, body)
    out, report = smooth_result(res, _joints_fn(body), window_s=0.3, max_gap=5)
    assert out.valid[0, 20:23].all() and out.filled[0, 20:23].all()
    assert not out.valid[0, 40:50].any() and not np.any(out.joints[0, 40:50])
    assert [(g.start, g.length, g.filled) for g in report.gaps] == [(20, 3, True), (40, 10, False)]
    assert report.problems(30.0) == ["person 0: seen by no camera in 1 gap(s) of more than the fillable length, "
                                     "10 frame(s) (0.33 s) left empty (timeline frames 40-49)"]
    ok = out.valid[0]
    # Quadratic translation passes unchanged: a centred quadratic Savitzky-Golay filter has no lag
    # (away from the filled gap, whose linear fill is not quadratic).
    far = ok.copy()
    far[15:28] = False
    np.testing.assert_allclose(out.transl[0, far], transl[far], atol=2e-5)
    assert np.abs(out.transl[0, 20:23] - transl[20:23]).max() < 3e-3
    err = (Rotation.from_rotvec(out.global_orient[0, ok]).inv() * Rotation.from_euler("z", yaw[ok][:, None])).magnitude()
    assert np.degrees(err).max() < 0.5  # continuous through +-180 degrees, filled gap included
    want = _joints_fn(body)(out.global_orient[0, ok], out.body_pose[0, ok], out.betas[0, ok], out.transl[0, ok])
    np.testing.assert_allclose(out.joints[0, ok], want, atol=1e-5)


def test_noise_is_reduced(body: BodyModel) -> None:
    rng = np.random.default_rng(0)
    T = 90
    t = np.arange(T) / 30.0
    transl = np.stack([np.sin(t), np.cos(t), np.full(T, 0.9)], 1)
    go = Rotation.from_euler("zx", np.stack([t, 0.2 * np.sin(3 * t)], 1)).as_rotvec()
    bp = np.zeros((T, 21, 3))
    betas = np.zeros((T, body.num_betas))
    noisy_t = transl + rng.normal(0, 0.02, transl.shape)
    noisy_g = (Rotation.from_rotvec(rng.normal(0, np.radians(3), (T, 3))) * Rotation.from_rotvec(go)).as_rotvec()
    noisy_b = betas + rng.normal(0, 0.2, betas.shape)
    out, _ = smooth_result(_result(noisy_g, bp, noisy_b, noisy_t, np.ones(T, bool), body), _joints_fn(body))
    before = np.linalg.norm(noisy_t - transl, axis=1).mean()
    after = np.linalg.norm(out.transl[0] - transl, axis=1).mean()
    assert after < 0.6 * before
    rot_before = (Rotation.from_rotvec(noisy_g).inv() * Rotation.from_rotvec(go)).magnitude().mean()
    rot_after = (Rotation.from_rotvec(out.global_orient[0]).inv() * Rotation.from_rotvec(go)).magnitude().mean()
    assert rot_after < 0.6 * rot_before
    assert np.ptp(out.betas[0], axis=0).max() == 0.0  # one shape per person
    assert np.abs(out.betas[0, 0]).max() < 0.1


def test_zero_window_only_fills(body: BodyModel) -> None:
    T = 20
    rng = np.random.default_rng(1)
    transl = rng.normal(0, 1, (T, 3))
    valid = np.ones(T, bool)
    valid[5] = False
    res = _result(np.zeros((T, 3)), np.zeros((T, 21, 3)), np.zeros((T, body.num_betas)), transl, valid, body)
    out, _ = smooth_result(res, _joints_fn(body), window_s=0.0)
    keep = valid
    np.testing.assert_allclose(out.transl[0, keep], transl[keep], atol=1e-6)
    np.testing.assert_allclose(out.transl[0, 5], 0.5 * (transl[4] + transl[6]), atol=1e-6)


def test_smooth_track_keeps_a_quadratic_track_and_cuts_its_noise(body: BodyModel) -> None:
    from multiview.smoothing import smooth_track

    T, fps = 60, 30.0
    t = np.arange(T) / fps
    rng = np.random.default_rng(0)
    go = torch.as_tensor(Rotation.from_rotvec(np.tile([0.2, -0.1, 0.3], (T, 1))).as_matrix())
    bp = torch.as_tensor(Rotation.from_rotvec(rng.normal(0, 0.3, (21, 3))).as_matrix()).expand(T, 21, 3, 3)
    betas = torch.zeros(T, body.num_betas, dtype=torch.float64)
    transl = torch.as_tensor(np.stack([0.5 * t, 1.0 - 0.2 * t ** 2, 0.9 + 0 * t], 1))
    # A Savitzky-Golay filter of order 2 passes constant rotations and a quadratic path unchanged.
    out = smooth_track(body, go, bp, betas, transl, fps)
    torch.testing.assert_close(out[0], go, atol=1e-5, rtol=0)
    torch.testing.assert_close(out[1], bp, atol=1e-5, rtol=0)
    torch.testing.assert_close(out[3], transl, atol=1e-5, rtol=0)
    noisy = transl + torch.as_tensor(rng.normal(0, 0.01, (T, 3)))
    smoothed = smooth_track(body, go, bp, betas + 0.1 * torch.randn(T, body.num_betas, dtype=torch.float64), noisy, fps)
    assert float((smoothed[3] - transl).norm(dim=-1).mean()) < 0.6 * float((noisy - transl).norm(dim=-1).mean())
    assert float(smoothed[2].std(0).max()) < 1e-6        # one shape per person
