"""Cross-check: the package's bundle adjustment against pycolmap's (Ceres) on the same observations.

pycolmap models the rig directly: one rig whose sensors are the cameras (``sensor_from_rig`` =
``cam_from_cam0``), one frame per board pose with ``rig_from_world`` = ``cam0_from_board`` --
the "world" of each frame is the board, so the board corners are constant 3D points shared by
every frame. Started 1 deg / 2 cm off, Ceres must land on the package's optimum.
"""

import cv2
import numpy as np
import pytest

from calib.board import parse_board
from calib.extrinsics import calibrate_rig, rotation_angle_deg
from calib.simulate import observe, random_board_poses, ring_rig

pycolmap = pytest.importorskip("pycolmap")


def _colmap_rig_ba(res, obs, board, rng):
    rec = pycolmap.Reconstruction()
    names = res.rig.names
    sensor = lambda i: pycolmap.sensor_t(type=pycolmap.SensorType.CAMERA, id=i + 1)  # noqa: E731
    for i, c in enumerate(res.rig):
        d = np.zeros(8)
        d[:c.dist.size] = c.dist  # FULL_OPENCV with k4..k6 = 0 is OpenCV's 5-coefficient model
        rec.add_camera(pycolmap.Camera(model="FULL_OPENCV", width=c.width, height=c.height,
                                       params=[c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2], *d], camera_id=i + 1))
    rig = pycolmap.Rig(rig_id=1)
    rig.add_ref_sensor(sensor(0))
    for i, c in enumerate(res.rig):
        if i:
            R0 = cv2.Rodrigues(rng.normal(0, np.deg2rad(1.0), 3))[0] @ c.R
            rig.add_sensor(sensor(i), pycolmap.Rigid3d(pycolmap.Rotation3d(R0), c.t + rng.normal(0, 0.02, 3)))
    rec.add_rig(rig)
    pids = [rec.add_point3D(p, pycolmap.Track()) for p in board.object_points]
    image_id = 0
    for fi, f in enumerate(sorted(res.world_from_board)):
        R_wb, t_wb = res.world_from_board[f]  # world = cam0 here, so this is cam0_from_board
        frame = pycolmap.Frame(frame_id=fi + 1, rig_id=1)
        frame.rig_from_world = pycolmap.Rigid3d(pycolmap.Rotation3d(R_wb), t_wb)
        images = []
        for i, n in enumerate(names):
            if f in res.frame_rms_px[n]:
                d = next(x for x in obs[n] if x.frame_index == f)
                image_id += 1
                im = pycolmap.Image(name=f"{n}_{f}", points2D=pycolmap.Point2DList(
                    [pycolmap.Point2D(xy=xy) for xy in d.image_points]), camera_id=i + 1, image_id=image_id)
                im.frame_id = fi + 1
                frame.add_data_id(im.data_id)
                images.append((im, d))
        rec.add_frame(frame)
        for im, d in images:
            rec.add_image(im)
            for j, corner in enumerate(d.ids):
                rec.add_observation(pids[corner], pycolmap.TrackElement(im.image_id, j))
        rec.register_frame(fi + 1)
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = opts.refine_principal_point = opts.refine_extra_params = False
    opts.refine_sensor_from_rig = opts.refine_rig_from_world = True
    cfg = pycolmap.BundleAdjustmentConfig()
    for iid in rec.images:
        cfg.add_image(iid)
    for pid in pids:
        cfg.add_constant_point(pid)  # the board's geometry is known: it fixes the gauge
    for i in range(len(names)):
        cfg.set_constant_cam_intrinsics(i + 1)
    pycolmap.create_default_bundle_adjuster(opts, cfg, rec).solve()
    out = {}
    for i, n in enumerate(names):
        T = rec.rig(1).sensor_from_rig(sensor(i)) if i else pycolmap.Rigid3d()
        out[n] = (T.rotation.matrix(), np.asarray(T.translation))
    return out


def test_bundle_adjustment_matches_pycolmap():
    rng = np.random.default_rng(0)
    truth = ring_rig(4, spread_deg=180, rng=rng)
    board = parse_board("charuco:7x9:0.08:0.06:DICT_6X6_250")
    obs = observe(truth, board, random_board_poses(truth, board, 60, rng), 0.3, rng)
    # Plain least squares (no Huber, no outlier pass) to solve the same problem as Ceres' default.
    res = calibrate_rig(list(truth), obs, huber_px=1e6, drop_outliers=False)
    ours = {c.name: (c.R, c.t) for c in res.rig}
    theirs = _colmap_rig_ba(res, obs, board, np.random.default_rng(1))
    for n in res.rig.names:
        assert rotation_angle_deg(ours[n][0].T @ theirs[n][0]) < 1e-4
        assert np.linalg.norm(ours[n][1] - theirs[n][1]) < 1e-6  # metres


def test_scipy_trust_region_solver_agrees():
    rng = np.random.default_rng(2)
    truth = ring_rig(3, spread_deg=90, rng=rng)
    board = parse_board("charuco:5x7:0.08:0.06:DICT_6X6_250")
    obs = observe(truth, board, random_board_poses(truth, board, 40, rng), 0.3, rng)
    lm = calibrate_rig(list(truth), obs, drop_outliers=False)
    trf = calibrate_rig(list(truth), obs, drop_outliers=False, solver="trf")
    assert trf.rms_px == pytest.approx(lm.rms_px, abs=1e-4)
    for a, b in zip(lm.rig, trf.rig):
        assert rotation_angle_deg(a.R.T @ b.R) < 2e-3 and np.linalg.norm(a.center - b.center) < 1e-4
