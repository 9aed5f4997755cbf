"""One Euro filters: closed-form low-pass when beta = 0, speed adaptation, quaternion continuity."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.signal import lfilter
from scipy.spatial.transform import Rotation

from multiview.teleop.filters import (BodyFilterParams, LiveFilter, OneEuroFilter, OneEuroParams,
                                      QuaternionOneEuroFilter)
from multiview.teleop.schema import PersonState


def test_beta_zero_is_a_first_order_lowpass():
    """With beta = 0 the One Euro filter is y_k = y_{k-1} + a (x_k - y_{k-1}), a = 1 / (1 + tau / dt)."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(200, 3))
    dt, fc = 1 / 30, 2.0
    f = OneEuroFilter(OneEuroParams(min_cutoff_hz=fc, beta=0.0))
    y = np.array([f(xi, i * dt) for i, xi in enumerate(x)])
    a = 1 / (1 + 1 / (2 * np.pi * fc) / dt)
    ref, _ = lfilter([a], [1, a - 1], x[1:], axis=0, zi=((1 - a) * x[0])[None])
    np.testing.assert_allclose(y[1:], ref, atol=1e-12)
    assert np.array_equal(y[0], x[0])  # causal: the first sample passes unchanged


def test_speed_raises_the_cutoff_so_fast_motion_lags_less():
    t = np.arange(0, 2, 1 / 30)
    x = np.stack([3.0 * t, 0 * t, 0 * t], 1)  # 3 m/s ramp
    lag = {}
    for beta in (0.0, 4.0):
        f = OneEuroFilter(OneEuroParams(min_cutoff_hz=1.0, beta=beta))
        y = np.array([f(xi, ti) for xi, ti in zip(x, t)])
        lag[beta] = float(x[-1, 0] - y[-1, 0])
    assert lag[4.0] < 0.3 * lag[0.0]
    # ... while 1 cm jitter at rest is still halved.
    rng = np.random.default_rng(1)
    noise = rng.normal(0, 0.01, (300, 3))
    f = OneEuroFilter(OneEuroParams(min_cutoff_hz=1.0, beta=4.0))
    y = np.array([f(n, i / 30) for i, n in enumerate(noise)])
    assert y[50:].std() < 0.5 * noise.std()


def test_quaternion_filter_ignores_sign_flips_and_stays_unit():
    rng = np.random.default_rng(2)
    t = np.arange(100) / 30
    rots = Rotation.from_rotvec(np.outer(t, [0.0, 0.0, 1.0])) * Rotation.from_rotvec([0.3, 0.2, 0.1])  # 1 rad/s turn
    q = rots.as_quat(scalar_first=True)
    flipped = q * np.where(rng.random(100) < 0.5, -1, 1)[:, None]
    fa, fb = QuaternionOneEuroFilter(), QuaternionOneEuroFilter()
    ya = np.array([fa(qi, ti) for ti, qi in zip(t, q)])
    yb = np.array([fb(qi, ti) for ti, qi in zip(t, flipped)])
    np.testing.assert_allclose(np.abs(np.sum(ya * yb, 1)), 1.0, atol=1e-12)  # same rotations
    np.testing.assert_allclose(np.linalg.norm(yb, axis=1), 1.0, atol=1e-12)
    err = (Rotation.from_quat(ya, scalar_first=True).inv() * rots).magnitude()
    assert err.max() < 0.05  # lags a 1 rad/s turn by under 3 degrees


def _person(pid: int, x: float) -> PersonState:
    j = np.zeros((24, 3)) + [x, 0, 1]
    return PersonState(pid, j[0].copy(), np.array([1.0, 0, 0, 0]), np.array([x, 0, 0]), j, np.zeros((21, 3)),
                       np.zeros(10), np.ones(2))


def test_live_filter_per_person_and_reset():
    f = LiveFilter(BodyFilterParams(), reset_after_s=0.5)
    out = f((_person(0, 0.0), _person(1, 5.0)), 0.0)
    assert [p.root_position[0] for p in out] == [0.0, 5.0]
    out = f((_person(0, 1.0), _person(1, 5.0)), 1 / 30)
    assert 0.0 < out[0].root_position[0] < 1.0 and out[1].root_position[0] == pytest.approx(5.0)
    np.testing.assert_array_equal(out[0].root_position, out[0].joints[0])
    # Person 0 returns after a long gap: no smoothing towards its old position.
    out = f((_person(0, 9.0),), 2.0)
    assert out[0].root_position[0] == 9.0
    assert LiveFilter(None)((_person(0, 3.0),), 0.0)[0].root_position[0] == 3.0
