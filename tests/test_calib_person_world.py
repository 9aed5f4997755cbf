"""Which foot is on the floor (calib.person_world._lower_sole): judged over neighbouring frames and
along the floor, not on the frame's own noisy heights or the torso's lean."""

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
    up = np.array([0.0, 0, 1])
    rows, pick = _lower_sole(P3, up, np.arange(T), 4)
    own_rows, own = _lower_sole(P3, up, None, 4)
    assert np.array_equal(rows, np.arange(T)) and np.array_equal(own_rows, rows)
    right, right_own = np.mean(pick == stance), np.mean(own == stance)
    assert right > right_own + 0.05, (right, right_own)  # measured 0.85 and 0.77
    # The chosen heights (the floor is at 0): the frame's own choice is biased down by the noise
    # (measured -1.2 cm), the judged one hardly (0.1 cm).
    assert abs(P3[rows, pick, 2].mean()) < abs(P3[rows, own, 2].mean()) / 3
    # Two people per frame (frames repeat): rows are no track, each is judged on its own.
    _, two = _lower_sole(P3, up, np.arange(T) // 2, 4)
    assert np.array_equal(two, own)
    # A missing sole is never chosen.
    P3[5, stance[5]] = np.nan
    _, p = _lower_sole(P3, up, np.arange(T), 4)
    assert p[5] == 1 - stance[5]


def test_the_lower_foot_is_judged_along_the_floor_not_the_leaning_torso():
    """Walking a circle with the swing foot 40 cm ahead and 2 cm up, the torso leaning 7 deg (as on
    the CMU dance): judged along the torso's axis the swing foot looks lower wherever the walk heads
    the lean's way, and those frames lift one side of the floor; judged again along the floor's
    normal, the foot on the floor is found every frame and up is exact."""
    from calib.person_world import world_up

    T = 240
    a = np.linspace(0, 2 * np.pi, T, endpoint=False)
    pos = np.stack([np.cos(a), np.sin(a), np.zeros(T)], 1)
    ahead = np.stack([-np.sin(a), np.cos(a), np.zeros(T)], 1)
    stance = (np.arange(T) // 15) % 2
    P3 = np.zeros((T, 24, 3))
    on, swing = pos - 0.2 * ahead, pos + 0.2 * ahead + [0, 0, 0.02]
    P3[:, 10] = np.where(stance[:, None] == 0, on, swing)
    P3[:, 11] = np.where(stance[:, None] == 0, swing, on)
    P3[:, [7, 8]] = P3[:, [10, 11]] + [0, 0, 0.08]
    P3[:, 0] = pos + [0, 0, 0.9]
    P3[:, 12] = P3[:, 0] + 0.5 * np.array([-np.sin(np.radians(7)), 0, np.cos(np.radians(7))])
    ok = np.ones((T, 24), bool)
    kw = dict(floor_keypoints=[10, 11], foot_keypoints=[7, 8, 10, 11], pelvis_keypoint=0, neck_keypoint=12,
              frames=np.arange(T))
    tilt = [np.degrees(np.arccos(world_up(P3, ok, rejudge=r, **kw)[0][2])) for r in (0, 2)]
    assert tilt[0] > 0.2 and tilt[1] < 0.01, tilt
