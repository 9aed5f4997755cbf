"""Triangulation: synthetic closed forms, kornia and pycolmap cross-checks, and the real Pose2Sim trial."""

from __future__ import annotations

import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from calib import Camera, Rig, load_rig
from calib.triangulate import dlt, triangulate
from test_rig_io import random_rig

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
DEMO = SHARED / "calib" / "pose2sim_demo"
TRIAL = DEMO / "S00_P00_T01_BalancingTrial"

# Pose2Sim's BODY_25B skeleton (Pose2Sim/skeletons.py): trc marker -> OpenPose keypoint id, trc column order.
BODY_25B_TRC = {
    "RHip": 12, "RKnee": 14, "RAnkle": 16, "RBigToe": 22, "RSmallToe": 23, "RHeel": 24,
    "LHip": 11, "LKnee": 13, "LAnkle": 15, "LBigToe": 19, "LSmallToe": 20, "LHeel": 21,
    "Neck": 17, "Head": 18, "Nose": 0, "RShoulder": 6, "RElbow": 8, "RWrist": 10,
    "LShoulder": 5, "LElbow": 7, "LWrist": 9,
}


def _points(n: int, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).uniform([-1, -1, 0], [1, 1, 2], (n, 3))


def test_noise_free_points_are_recovered_exactly() -> None:
    rig = random_rig(4, seed=1)
    X = _points(200)
    px = np.stack([c.project(X) for c in rig])
    tri = triangulate(rig, px)
    np.testing.assert_allclose(tri.points, X, atol=1e-9)
    assert np.nanmax(tri.reprojection_error) < 1e-6 and np.all(tri.num_views == 4)


def test_batch_shapes_frames_by_joints() -> None:
    rig = random_rig(3, seed=2)
    X = _points(5 * 7).reshape(5, 7, 3)
    px = np.stack([c.project(X.reshape(-1, 3)).reshape(5, 7, 2) for c in rig])
    conf = np.random.default_rng(0).uniform(0.5, 1.0, (3, 5, 7))
    tri = triangulate(rig, px, conf)
    assert tri.points.shape == (5, 7, 3) and tri.reprojection_error.shape == (3, 5, 7)
    np.testing.assert_allclose(tri.points, X, atol=1e-9)


def test_missing_views_low_confidence_and_too_few_views() -> None:
    rig = random_rig(3, seed=3)
    X = _points(4)
    px = np.stack([c.project(X) for c in rig])
    conf = np.ones((3, 4))
    px[0, 0] = np.nan                 # point 0: 2 views left -> still triangulated
    conf[:2, 1] = 0.1                 # point 1: 1 view above threshold -> NaN
    px[1, 2] += 80.0                  # point 2: view 1 corrupted, dropped by the reprojection test
    tri = triangulate(rig, px, conf, min_confidence=0.3, max_reprojection_error=5.0)
    np.testing.assert_allclose(tri.points[0], X[0], atol=1e-9)
    assert np.all(np.isnan(tri.points[1]))
    np.testing.assert_allclose(tri.points[2], X[2], atol=1e-9)
    assert tri.used[:, 2].tolist() == [True, False, True] and tri.num_views.tolist() == [2, 0, 2, 3]


def test_confidence_weights_favour_the_confident_view() -> None:
    rig = random_rig(3, seed=4)
    X = _points(50)
    px = np.stack([c.project(X) for c in rig])
    px[2] += np.random.default_rng(1).normal(0, 5.0, px[2].shape)     # view 2 noisy
    even = triangulate(rig, px).points
    weighted = triangulate(rig, px, np.array([1.0, 1.0, 0.05])[:, None].repeat(50, 1)).points
    assert np.linalg.norm(weighted - X, axis=1).mean() < 0.5 * np.linalg.norm(even - X, axis=1).mean()


def test_distortion_is_undone_before_triangulating() -> None:
    rig = random_rig(3, seed=5, dist_size=8)
    assert all(np.abs(c.dist[:2]).max() > 1e-3 for c in rig)
    X = _points(100)
    px = np.stack([c.project(X) for c in rig])
    np.testing.assert_allclose(triangulate(rig, px).points, X, atol=1e-7)


def test_shape_errors() -> None:
    rig = random_rig(2)
    with pytest.raises(ValueError, match=r"pixels: expected shape \[V=2, \*, 2\], got \[3, 4, 2\]"):
        triangulate(rig, np.zeros((3, 4, 2)))
    with pytest.raises(ValueError, match="confidence: expected shape"):
        triangulate(rig, np.zeros((2, 4, 2)), np.ones((2, 5)))


def test_dlt_matches_kornia_two_view_dlt() -> None:
    from kornia.geometry.epipolar import triangulate_points

    # kornia solves the pixel-space DLT with unit weights; ours scales each view's rows by its
    # focal length, which is the same linear system when both cameras share fx = fy.
    f = 1000.0
    rig = Rig(tuple(Camera(c.name, c.width, c.height, np.array([[f, 0, c.K[0, 2]], [0, f, c.K[1, 2]], [0, 0, 1]]),
                           np.zeros(0), c.R, c.t) for c in random_rig(2, seed=6)))
    X = _points(64, seed=3)
    px = np.stack([c.project(X) for c in rig]) + np.random.default_rng(2).normal(0, 1.0, (2, 64, 2))
    P = [torch.from_numpy(c.P) for c in rig]
    ref = triangulate_points(P[0], P[1], torch.from_numpy(px[0]), torch.from_numpy(px[1]), solver="svd").numpy()
    np.testing.assert_allclose(triangulate(rig, px).points, ref, atol=1e-9)


def test_dlt_agrees_with_pycolmap_multi_view_point() -> None:
    import pycolmap

    rig = random_rig(5, seed=7)
    X = _points(20, seed=4)
    px = np.stack([c.project(X) for c in rig]) + np.random.default_rng(3).normal(0, 0.5, (5, 20, 2))
    ours = triangulate(rig, px).points
    for i in range(20):
        rays = np.stack([np.append(c.undistort_points(px[v, i:i + 1])[0], 1.0) for v, c in enumerate(rig)])
        rays /= np.linalg.norm(rays, axis=1, keepdims=True)
        ref = pycolmap.triangulate_multi_view_point([np.concatenate([c.R, c.t[:, None]], 1) for c in rig], rays)
        # pycolmap minimises an angular (ray) error, we an algebraic one: equal within noise.
        assert np.linalg.norm(ours[i] - ref.ravel()) < 5e-3
    assert np.linalg.norm(ours - X, axis=1).mean() < 5e-3


def test_dlt_low_level_nan_for_single_view() -> None:
    P = np.stack([np.eye(3, 4), np.eye(3, 4)])
    X = dlt(P, np.zeros((2, 1, 2)), np.array([[1.0], [0.0]]))
    assert np.all(np.isnan(X))


# --- the real Pose2Sim balancing trial -------------------------------------------------------

def _read_trc(path: Path) -> tuple[list[str], np.ndarray]:
    lines = path.read_text().splitlines()
    names = [n for n in lines[3].split("\t")[2:] if n]
    rows = [[float(x) for x in ln.split("\t")] for ln in lines[5:] if ln.strip()]
    return names, np.asarray(rows)[:, 2:].reshape(len(rows), len(names), 3)


def _read_openpose(cam: int, frames: int) -> np.ndarray:
    """``(frames, people=2, 25, 3)`` BODY_25B keypoints (x, y, confidence); NaN where a person is absent."""
    out = np.full((frames, 2, 25, 3), np.nan)
    for f in range(frames):
        doc = json.loads((TRIAL / "pose" / f"cam{cam:02d}_json" / f"cam{cam:02d}.{f:04d}.json").read_text())
        for p, person in enumerate(doc["people"][:2]):
            out[f, p] = np.asarray(person["pose_keypoints_2d"]).reshape(25, 3)
    return out


@pytest.mark.skipif(not (TRIAL / "pose-3d").is_dir(), reason=f"Pose2Sim demo trial absent ({TRIAL})")
def test_reproduces_pose2sim_trc_on_real_trial() -> None:
    rig = load_rig(DEMO / "calibration" / "Calib_qualisys.toml")
    names, trc = _read_trc(TRIAL / "pose-3d" / "S00_P00_T01_BalancingTrial_0-100.trc")
    assert names == list(BODY_25B_TRC)
    frames = trc.shape[0]
    kp = np.stack([_read_openpose(c, frames) for c in range(1, 5)])          # (4, F, 2, 25, 3)
    # Person association as Pose2Sim's single-person mode: the choice of detections (one per
    # camera) whose triangulated Neck reprojects best.
    neck = BODY_25B_TRC["Neck"]
    combos = list(itertools.product(*[range(2) if np.isfinite(kp[v, :, 1, neck, 0]).any() else [0] for v in range(4)]))
    errs = []
    for combo in combos:
        s = np.stack([kp[v, :, p, neck] for v, p in enumerate(combo)])
        errs.append(triangulate(rig, s[..., :2], s[..., 2], min_confidence=0.3).mean_reprojection_error)
    best = np.nanargmin(np.nan_to_num(np.stack(errs), nan=np.inf), axis=0)
    person = np.array([[combos[b][v] for b in best] for v in range(4)])      # (4, F)
    sel = kp[np.arange(4)[:, None], np.arange(frames)[None], person][:, :, list(BODY_25B_TRC.values())]
    tri = triangulate(rig, sel[..., :2], sel[..., 2], min_confidence=0.3)
    ours_trc_axes = tri.points[..., [1, 2, 0]]                                # trc = (Y, Z, X) of the calibration world
    err_mm = np.linalg.norm(ours_trc_axes - trc, axis=-1) * 1000.0
    # Compare where the trc is raw all-camera triangulation: Pose2Sim keeps all four views when each
    # has confidence >= 0.3 and the mean reprojection error is <= 15 px (no exclusion, no interpolation).
    raw = (sel[..., 2] >= 0.3).all(axis=0) & (tri.mean_reprojection_error <= 15.0)
    assert raw.sum() > 900
    e = err_mm[raw]
    # Measured: median 0.011 mm, 98% within 1 mm; the rest sit in 2 of 100 frames (37, 52) where
    # Pose2Sim's association kept other detections.
    assert np.median(e) < 0.05
    assert np.mean(e < 1.0) > 0.97
    frames_off = np.unique(np.nonzero(raw & (err_mm > 1.0))[0])
    assert len(frames_off) <= 2
