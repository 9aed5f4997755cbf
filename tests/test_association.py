"""Cross-view association and identity tracking on closed-form synthetic geometry."""

from __future__ import annotations

import numpy as np
import pytest

from multiview.association import Tracker, associate, pair_costs, ray_distance, rays_from_anchors, resolve_fragments
from _recon_helpers import body_points, ring_rig


def test_ray_distance_closed_form() -> None:
    # x axis through the origin and a line parallel to y at z = 2: 2 m apart.
    d = ray_distance(np.array([-5.0, 0, 0]), np.array([1.0, 0, 0]), np.array([0.0, -5, 2]), np.array([0.0, 1, 0]))
    assert d == pytest.approx(2.0)
    # Rays pointing away from each other meet only behind their origins: distance of the origins.
    d = ray_distance(np.array([0.0, 0, 0]), np.array([-1.0, 0, 0]), np.array([1.0, 0, 0]), np.array([1.0, 0, 0]))
    assert d == pytest.approx(1.0)


def _detections(rig, people, depth_scale, rng):
    """Per camera: anchors in camera frame with a monocular depth error (scaled along the rays)."""
    out = []
    for c, cam in enumerate(rig):
        order = rng.permutation(len(people))
        pts = np.stack([cam.to_cam(people[i]) for i in order])
        pts = pts * depth_scale[c]  # depth error keeps the rays exactly
        pts += rng.normal(0, 0.01, pts.shape)
        out.append((order, rays_from_anchors(rig, c, pts)))
    return out


@pytest.mark.parametrize("n_cams", [2, 4])
def test_associate_two_people_despite_depth_errors(n_cams: int) -> None:
    rng = np.random.default_rng(n_cams)
    rig = ring_rig(n_cams)
    people = [body_points(np.array([-0.5, 0.3, 1.0]), seed=1), body_points(np.array([0.6, -0.2, 1.0]), seed=2)]
    dets = _detections(rig, people, depth_scale=1 + rng.uniform(-0.15, 0.15, n_cams), rng=rng)
    groups = associate([r for _, r in dets])
    assert len(groups) == 2
    for g in groups:
        assert len(g) == n_cams  # everyone seen by every camera is one group
        identities = {int(dets[c][0][d]) for c, d in g}
        assert len(identities) == 1


def test_person_seen_by_one_camera_is_kept() -> None:
    rig = ring_rig(2)
    a = body_points(np.array([0.0, 0.0, 1.0]))
    b = body_points(np.array([1.2, 1.0, 1.0]), seed=3)
    r0 = rays_from_anchors(rig, 0, np.stack([rig[0].to_cam(a), rig[0].to_cam(b)]))
    r1 = rays_from_anchors(rig, 1, rig[1].to_cam(a)[None])
    groups = associate([r0, r1])
    assert sorted(groups) == [[(0, 0), (1, 0)], [(0, 1)]]
    assert pair_costs(r0, r1)[0, 0] < 1e-6


def test_tracker_keeps_ids_through_a_crossing() -> None:
    tracker = Tracker()
    T = 60
    ts = np.arange(T) / 30.0
    # Two people walk towards each other along x and pass 0.35 m apart in y.
    a = np.stack([np.linspace(-1.5, 1.5, T), np.full(T, 0.175), np.ones(T)], 1)
    b = np.stack([np.linspace(1.5, -1.5, T), np.full(T, -0.175), np.ones(T)], 1)
    rng = np.random.default_rng(0)
    ids = []
    for t in range(T):
        order = rng.permutation(2)  # detection order is arbitrary each frame
        pos = np.stack([a[t], b[t]])[order] + rng.normal(0, 0.02, (2, 3))
        got = tracker.update(pos, ts[t])
        ids.append(got[np.argsort(order)])  # ids of (a, b)
    ids = np.array(ids)
    assert set(ids[:, 0]) == {ids[0, 0]} and set(ids[:, 1]) == {ids[0, 1]}
    assert ids[0, 0] != ids[0, 1]


def test_tracker_starts_new_id_after_long_absence() -> None:
    tracker = Tracker(max_missing_s=0.5)
    first = tracker.update(np.zeros((1, 3)), 0.0)
    again = tracker.update(np.zeros((1, 3)), 0.3)
    later = tracker.update(np.zeros((1, 3)), 2.0)
    assert first[0] == again[0] != later[0]


def test_tracker_trusts_a_single_view_ray_not_its_depth() -> None:
    """A person walking slowly; every 4th frame one camera only, its root 0.6 m off along that ray."""
    tracker = Tracker()
    cam = np.array([-4.0, -2.5, 1.4])
    ids, positions = [], []
    for k in range(60):
        p = np.array([-0.5 + 0.01 * k, 0.1, 1.0])
        origins = np.full((1, 3), np.nan)
        if k % 4 == 3:
            d = (p - cam) / np.linalg.norm(p - cam)
            p = p + 0.6 * d  # monocular depth error
            origins[0] = cam
        ids.append(int(tracker.update(p[None], k / 30.0, origins)[0]))
        positions.append(tracker._tracks[0].position.copy())
    assert set(ids) == {0}
    # The track was never pulled along the ray by the single-view depth.
    truth = np.array([[-0.5 + 0.01 * k, 0.1, 1.0] for k in range(60)])
    assert np.linalg.norm(np.array(positions) - truth, axis=1).max() < 0.05


def _rows(tracks: dict[int, tuple[np.ndarray, np.ndarray]]) -> tuple[np.ndarray, ...]:
    """``{id: (frames, roots)}`` -> flat ids, frames, roots, ray origins (all multi-view: NaN)."""
    ids = np.concatenate([np.full(len(f), i) for i, (f, _) in tracks.items()])
    frames = np.concatenate([f for f, _ in tracks.values()])
    roots = np.concatenate([r for _, r in tracks.values()])
    return ids, frames, roots, np.full((len(ids), 3), np.nan)


def test_fragments_are_merged_into_the_track_they_continue_or_dropped() -> None:
    t = np.arange(100)
    walk = lambda x0, v: np.stack([x0 + v * t / 30.0, np.zeros(100), np.full(100, 0.9)], axis=1)  # noqa: E731
    a, b = walk(-1.5, 0.6), walk(1.5, -0.6)  # two people crossing at frame 75
    keep_a = np.r_[0:40, 46:100]  # person a's id broke for frames 40-45 ...
    tracks = {
        0: (keep_a, a[keep_a]),
        1: (t, b),
        7: (np.arange(40, 46), a[40:46] + [0.05, 0.0, 0.0]),  # ... which came out as a fragment of a
        8: (np.array([20, 21, 22]), b[20:23] + [0.0, 0.4, 0.0]),  # a duplicate of b, in frames b is seen in
        9: (np.array([60, 61]), np.array([[0.0, 3.0, 0.9]] * 2)),  # a ghost far from everyone
    }
    ids, frames, roots, origins = _rows(tracks)
    out, frag = resolve_fragments(ids, frames, roots, origins, min_frames=15, max_distance=0.6, max_gap_frames=30)
    assert frag.merged == {7: 0} and frag.dropped == (8, 9)
    np.testing.assert_array_equal(np.sort(frames[out == 0]), t)  # person a whole again
    assert (out[ids == 1] == 1).all() and (out[np.isin(ids, [8, 9])] == -1).all()
    # A fragment too far in time from any track's end continues nothing.
    late = {0: (t[:50], a[:50]), 3: (np.arange(90, 95), a[90:95])}
    _, frag = resolve_fragments(*_rows(late), min_frames=15, max_distance=0.6, max_gap_frames=30)
    assert frag.dropped == (3,) and not frag.merged
