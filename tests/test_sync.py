"""Time sync: frame matching across rates, drops and disorder; clock offsets from the data."""

from __future__ import annotations

import numpy as np
import pytest

from _recon_helpers import body_points, ring_rig
from multiview.association import rays_from_anchors
from multiview.sync import SyncError, estimate_offsets, match_frames


def test_match_frames_same_rate_with_drops_and_disorder() -> None:
    t = np.arange(100) / 30.0
    b_idx = np.delete(np.arange(100), [10, 11, 50])  # camera b dropped 3 frames
    tb = t[b_idx] + 0.004  # and its clock jitters a little
    perm = np.arange(tb.size)
    perm[[20, 21]] = perm[[21, 20]]  # two frames arrive out of order
    m = match_frames({"a": t, "b": tb[perm]})
    assert m.num_frames == 100 and m.fps == pytest.approx(30.0)
    assert np.array_equal(m.index[:, 0], np.arange(100))
    got = m.index[:, 1]
    assert list(np.flatnonzero(got < 0)) == [10, 11, 50]
    # index points into b's input order: undo the permutation to get the original frame ids
    assert np.array_equal(b_idx[perm[got[got >= 0]]], np.delete(np.arange(100), [10, 11, 50]))
    assert m.out_of_order["b"] == 1 and m.unmatched == {"a": 0, "b": 0}
    assert any("no frame for 3 of 100" in p for p in m.problems())


def test_match_frames_different_and_drifting_rates() -> None:
    ta = np.arange(300) / 30.0
    tb = np.arange(600) / 60.0 * 1.001  # 60 fps, its clock 0.1 % fast
    m = match_frames({"a": ta, "b": tb})
    assert m.fps == pytest.approx(30.0)
    ok = m.index[:, 1] >= 0
    assert ok.sum() >= 298
    gap = np.abs(tb[m.index[ok, 1]] - m.timestamps[ok])
    assert gap.max() <= 0.5 / 60 + 1e-9  # the nearest of b's frames, not just any within the slot
    assert m.unmatched["b"] == 600 - ok.sum()


def test_match_frames_rejects_bad_input() -> None:
    with pytest.raises(SyncError, match="camera 'b'"):
        match_frames({"a": [0.0, 1.0], "b": [0.0, np.nan]})
    with pytest.raises(SyncError, match="camera 'b': no timestamps"):
        match_frames({"a": [0.0, 1.0], "b": []})


def _walk_rays(rig, T, lag_frames, rng, speed=1.3):
    """Per camera, per frame rays of one person walking a circle; camera 1 records ``lag`` frames late."""
    t = np.arange(T) / 30.0
    def centre(time):
        return np.array([0.8 * np.cos(speed * time), 0.8 * np.sin(speed * time), 1.0])
    base = body_points(np.zeros(3))
    out = {}
    for c, cam in enumerate(rig):
        shown = t - (lag_frames / 30.0 if c == 1 else 0.0)  # what the camera saw at its timestamp
        out[cam.name] = [rays_from_anchors(rig, c, (cam.to_cam(base + centre(s)) * rng.uniform(0.9, 1.1))[None])
                         for s in shown]
    return {n: t for n in out}, out


def test_estimate_offsets_finds_a_three_frame_lag() -> None:
    rig = ring_rig(2)
    times, rays = _walk_rays(rig, 150, lag_frames=3, rng=np.random.default_rng(0))
    est = estimate_offsets(times, rays, max_offset_s=0.5)
    # camera 1's frame at t shows the scene of t - 0.1 s: 0.1 s must be subtracted from its clock
    assert est.offsets["cam1"] == pytest.approx(-3 / 30.0, abs=0.25 / 30)
    assert est.offsets["cam0"] == 0.0 and est.frames_used["cam1"] >= 10 and est.distinct["cam1"]
    m = match_frames(times, offsets=est.offsets)
    assert m.offsets[1] == pytest.approx(est.offsets["cam1"])


def test_a_person_standing_still_gives_no_offset() -> None:
    # No motion, no evidence: the curve is flat noise (monocular jitter) and the lowest point a
    # chance; the bootstrap over frames sees it wander and the timestamps are kept.
    rig = ring_rig(2)
    times, rays = _walk_rays(rig, 150, lag_frames=3, rng=np.random.default_rng(1), speed=0.0)
    est = estimate_offsets(times, rays, max_offset_s=0.5)
    assert not est.distinct["cam1"]
