"""Which foot is on the floor (calib.person_world._lower_sole): judged over neighbouring frames,
not on the frame's own noisy heights."""

from __future__ import annotations

import numpy as np

from calib.person_world import _lower_sole


def test_the_lower_foot_is_judged_over_neighbouring_frames():
    """Two soles, the standing one 5 cm lower, alternating every 15 frames (a stance), each
    triangulated with 5 cm of noise per frame: the frame's own heights pick the wrong foot often
    (and pick it where its noise is lowest); the median over +-4 frames rarely."""
    rng = np.random.default_rng(0)
    T = 1500
    stance = (np.arange(T) // 15) % 2  # 0: sole 0 on the floor
    P3 = np.zeros((T, 2, 3))
    P3[:, :, 2] = 0.05 * (np.arange(2)[None] != stance[:, None]) + rng.normal(0, 0.05, (T, 2))
    ok = np.ones((T, 2), bool)
    up = np.array([0.0, 0, 1])
    rows, pick = _lower_sole(P3, ok, [0, 1], up, np.arange(T), 4)
    own_rows, own = _lower_sole(P3, ok, [0, 1], up, None, 4)
    assert np.array_equal(rows, np.arange(T)) and np.array_equal(own_rows, rows)
    right, right_own = np.mean(pick == stance), np.mean(own == stance)
    assert right > right_own + 0.05, (right, right_own)  # measured 0.85 and 0.77
    # The chosen heights (the floor is at 0): the frame's own choice is biased down by the noise
    # (measured -1.2 cm), the judged one hardly (0.1 cm).
    assert abs(P3[rows, pick, 2].mean()) < abs(P3[rows, own, 2].mean()) / 3
    # Two people per frame (frames repeat): rows are no track, each is judged on its own.
    _, two = _lower_sole(P3, ok, [0, 1], up, np.arange(T) // 2, 4)
    assert np.array_equal(two, own)
    # A missing sole is never chosen.
    ok[5, stance[5]] = False
    _, p = _lower_sole(P3, ok, [0, 1], up, np.arange(T), 4)
    assert p[5] == 1 - stance[5]
