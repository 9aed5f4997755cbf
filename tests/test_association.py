"""Cross-view association and identity tracking on closed-form synthetic geometry."""

from __future__ import annotations

import numpy as np
import pytest

from multiview.association import Tracker, associate, pair_costs, ray_distance, rays_from_anchors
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
