"""Multi-camera extrinsics (calib.extrinsics) on synthetic rigs with known truth and on OpenCV's stereo set."""

from pathlib import Path

import cv2
import numpy as np
import pytest

from calib.board import parse_board
from calib.camera import Camera
from calib.detect import BoardDetector, Detection, detect_images, expand_images
from calib.extrinsics import (ExtrinsicsError, board_pose, calibrate_rig, chordal_mean, rotation_angle_deg,
                              spanning_tree, Edge)
from calib.intrinsics import calibrate_intrinsics
from calib.simulate import observe, random_board_poses, ring_rig

SHARED = Path(__file__).resolve().parents[1].parent / "shared" / "calib"


def _errors(truth, res):
    """Per camera: rotation error (deg) of cam_from_ref and centre error (m) in the reference frame."""
    ref = truth[res.reference]
    out = {}
    for cam in res.rig:
        true = truth[cam.name]
        R_true = true.R @ ref.R.T
        out[cam.name] = (rotation_angle_deg(cam.R.T @ R_true), float(np.linalg.norm(ref.to_cam(true.center) - cam.center)))
    return out


def _scene(n, spec, spread, frames, seed=0, noise=0.3):
    rng = np.random.default_rng(seed)
    truth = ring_rig(n, spread_deg=spread, rng=rng)
    board = parse_board(spec)
    return truth, board, observe(truth, board, random_board_poses(truth, board, frames, rng), noise, rng)


@pytest.mark.parametrize("n, spec, spread, frames", [
    (2, "charuco:5x7:0.08:0.06:DICT_6X6_250", 60, 60),
    (3, "chessboard:9x6:0.06", 90, 120),
    (4, "charuco:7x9:0.08:0.06:DICT_6X6_250", 180, 100),
    (6, "charuco:6x8:0.07:0.05:DICT_5X5_100", 360, 120),
])
def test_synthetic_rig_recovers_truth(n, spec, spread, frames):
    truth, board, obs = _scene(n, spec, spread, frames)
    res = calibrate_rig(list(truth), obs)
    assert res.unconnected == {} and len(res.rig) == n and res.reference == "cam0"
    for name, (deg, metres) in _errors(truth, res).items():
        assert deg < 0.1, f"{name}: rotation off by {deg:.3f} deg"
        assert metres < 0.002, f"{name}: centre off by {metres * 1e3:.2f} mm"
    # At the optimum the residual is the corner noise: 0.3 px per axis -> ~0.42 px per point.
    assert 0.35 < res.rms_px < 0.45 and res.initial_rms_px > res.rms_px
    assert res.n_observations == sum(res.camera_observations.values()) > 0
    assert res.rig.world_origin == "camera0"
    np.testing.assert_allclose(res.rig["cam0"].R, np.eye(3), atol=1e-12)


def test_unconnected_cameras_are_reported_with_reason():
    truth, board, obs = _scene(3, "charuco:5x7:0.08:0.06:DICT_6X6_250", 90, 80, seed=1)
    extra = ring_rig(5, spread_deg=360, rng=np.random.default_rng(5))
    lonely = Camera("lonely", 1280, 720, extra[2].K, extra[2].dist, extra[2].R, extra[2].t)
    blind = Camera("blind", 1280, 720, extra[3].K)
    # 'lonely' sees the board, but only in frames nobody else has (its own frame numbers).
    obs["lonely"] = [Detection(d.source, d.image_size, d.ids, d.image_points, d.object_points, 10_000 + i)
                     for i, d in enumerate(obs["cam1"]) if len(d)]
    obs["blind"] = [Detection("blind/0", (1280, 720))]
    res = calibrate_rig(list(truth) + [lonely, blind], obs)
    assert set(res.rig.names) == {"cam0", "cam1", "cam2"}
    assert "never in the same frame" in res.unconnected["lonely"]
    assert "no usable board view" in res.unconnected["blind"]
    with pytest.raises(ExtrinsicsError, match="lonely"):
        calibrate_rig(list(truth) + [lonely, blind], obs, require_all=True)


def test_no_overlap_at_all_is_an_error():
    truth, board, obs = _scene(2, "charuco:5x7:0.08:0.06:DICT_6X6_250", 60, 30)
    obs["cam1"] = [Detection(d.source, d.image_size, d.ids, d.image_points, d.object_points, 500 + i)
                   for i, d in enumerate(obs["cam1"])]
    with pytest.raises(ExtrinsicsError, match="no two cameras"):
        calibrate_rig(list(truth), obs)


def test_refined_intrinsics_move_towards_truth():
    truth, board, obs = _scene(3, "charuco:5x7:0.08:0.06:DICT_6X6_250", 120, 150, seed=2)
    off = [c.__class__(c.name, c.width, c.height, c.K * np.array([[1.01, 1, 1.0], [1, 0.99, 1], [1, 1, 1]]), c.dist)
           for c in truth]
    fixed = calibrate_rig(off, obs)
    refined = calibrate_rig(off, obs, refine_intrinsics=True)
    assert refined.rms_px < fixed.rms_px
    for c in refined.rig:
        assert abs(c.K[0, 0] - truth[c.name].K[0, 0]) < 0.3 * abs(off[0].K[0, 0] - truth["cam0"].K[0, 0]) + 2.0
    assert max(m for _, m in _errors(truth, refined).values()) < max(m for _, m in _errors(truth, fixed).values())


def test_outlier_observation_is_dropped():
    truth, board, obs = _scene(3, "charuco:5x7:0.08:0.06:DICT_6X6_250", 90, 80, seed=3)
    k = next(i for i, d in enumerate(obs["cam1"]) if len(d) > 15)
    d = obs["cam1"][k]
    # A mis-associated detection: right shape, pixels shifted by 8 px.
    obs["cam1"][k] = Detection(d.source, d.image_size, d.ids, d.image_points + np.array([8.0, -5.0]), d.object_points, d.frame_index)
    res = calibrate_rig(list(truth), obs)
    assert ("cam1", d.frame_index) in res.dropped or d.frame_index not in res.frame_rms_px["cam1"]
    assert max(deg for deg, _ in _errors(truth, res).values()) < 0.1


def test_chordal_mean_and_tree_basics():
    rng = np.random.default_rng(0)
    R0 = cv2.Rodrigues(np.array([0.3, -0.2, 1.0]))[0]
    Rs = np.stack([R0 @ cv2.Rodrigues(rng.normal(0, 0.002, 3))[0] for _ in range(50)])
    assert rotation_angle_deg(chordal_mean(Rs).T @ R0) < 0.05
    I, z = np.eye(3), np.zeros(3)
    edges = [Edge("a", "b", I, z, 5, 5, 0.1), Edge("b", "c", I, z, 50, 50, 0.1), Edge("a", "c", I, z, 40, 40, 0.1),
             Edge("d", "e", I, z, 9, 9, 0.1)]
    group, parent = spanning_tree(["a", "b", "c", "d", "e"], edges)
    assert group == ["a", "b", "c"]
    assert parent["c"][0] == "a" and parent["b"][0] == "c"  # max-weight edges a-c (40), c-b (50)


def test_board_pose_matches_opencv_solvepnp():
    cam = ring_rig(1, rng=np.random.default_rng(4))[0]
    board = parse_board("chessboard:9x6:0.03")
    R = cv2.Rodrigues(np.array([0.2, 0.4, 0.1]))[0]
    t = np.array([-0.1, -0.05, 0.7])
    uv = cam.project_cam(board.object_points @ R.T + t)
    (R_est, t_est), rms = board_pose(cam, Detection("x", (1280, 720), np.arange(54), uv, board.object_points.copy(), 0))
    ok, rvec, tvec = cv2.solvePnP(board.object_points, uv, cam.K, cam.dist)
    np.testing.assert_allclose(R_est, cv2.Rodrigues(rvec)[0], atol=1e-6)
    np.testing.assert_allclose(t_est, tvec.reshape(3), atol=1e-6)
    assert rms < 1e-6


def test_opencv_stereo_pairs_baseline_and_agreement_with_stereo_calibrate():
    root = SHARED / "opencv_stereo"
    if not root.exists():
        pytest.skip(f"reference data {root} is absent")
    board = parse_board("chessboard:9x6:1")  # square = 1: lengths in squares
    det = BoardDetector(board, "classic", 5)
    left = detect_images(board, expand_images(f"{root}/left*.jpg"), det, progress=False)
    right = detect_images(board, expand_images(f"{root}/right*.jpg"), det, progress=False)
    cams = [calibrate_intrinsics(d, n, fix_k3=False).camera for d, n in ((left, "left"), (right, "right"))]
    res = calibrate_rig(cams, {"left": left, "right": right})
    R, T = res.rig.relative_pose("left", "right")
    assert abs(np.linalg.norm(T) - 3.33) < 0.05 and T[0] < -3.2 and np.abs(T[1:]).max() < 0.2
    # OpenCV's stereoCalibrate (intrinsics fixed) on the same corners: same answer.
    obj = [d.object_points.astype(np.float32) for d in left]
    out = cv2.stereoCalibrate(obj, [d.image_points.astype(np.float32) for d in left],
                              [d.image_points.astype(np.float32) for d in right], cams[0].K.copy(), cams[0].dist.copy(),
                              cams[1].K.copy(), cams[1].dist.copy(), (640, 480), flags=cv2.CALIB_FIX_INTRINSIC)
    R_cv, T_cv = out[5], out[6].reshape(3)
    assert rotation_angle_deg(R.T @ R_cv) < 0.05
    assert np.linalg.norm(T - T_cv) < 0.01
    assert abs(res.rms_px - out[0]) < 0.02


@pytest.mark.parametrize("model", ["pinhole", "fisheye"])
def test_analytic_jacobian_matches_finite_differences(model):
    from calib.extrinsics import _Problem

    rng = np.random.default_rng(0)
    base = ring_rig(2, spread_deg=60, rng=rng)
    dist = np.array([0.05, -0.01, 0.002, 0.001]) if model == "fisheye" else np.array([-0.1, 0.02, 0.001, -0.002, 0.01])
    cams = [Camera(c.name, c.width, c.height, c.K, dist, model=model) for c in base]
    obj = parse_board("chessboard:4x3:0.05").object_points
    groups = [(0, 0, obj, rng.normal(300, 1, (12, 2))), (1, 0, obj, rng.normal(300, 1, (12, 2)))]
    prob = _Problem(cams, 0, [0], groups, refine_intrinsics=True)
    board = (cv2.Rodrigues(np.array([0.1, 0.2, 0.3]))[0], np.array([-0.1, -0.05, 1.5]))
    x = prob.pack([(np.eye(3), np.zeros(3)), (base[1].R @ base[0].R.T, np.array([0.5, 0.1, 0.2]))], [board])
    J = prob.jacobian(x).toarray()
    num = np.zeros_like(J)
    for i in range(x.size):
        h = 1e-6 * max(1.0, abs(x[i]))
        e = np.zeros(x.size)
        e[i] = h
        num[:, i] = (prob.residuals(x + e) - prob.residuals(x - e)) / (2 * h)
    scale = np.maximum(np.abs(num).max(axis=0), 1.0)  # per parameter: pixels per unit
    assert (np.abs(J - num).max(axis=0) / scale).max() < 1e-5
