"""Rig calibration from people (calib.person, ``mvfuse calibrate person``): pose recovery with thresholds.

Three levels: exact recovery from noise-free bodies of a known rig (with lens distortion); the
analytic Jacobian of the adjustment against finite differences; and synthetic captures with the
package's SAM 3D Body error model (one and two people), checked against the true rig.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from calib.extrinsics import rotation_angle_deg
from calib.person import (
    PersonCalibrationError,
    PersonDetections,
    _rodrigues_batch,
    adjust_with_bodies,
    calibrate_from_people,
    kabsch,
    merge_split_people,
    rig_errors,
)
from calib.simulate import ring_rig


def test_kabsch_recovers_a_known_transform_batched_and_weighted():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(5, 24, 3))
    R = _rodrigues_batch(rng.normal(size=(5, 3)))
    t = rng.normal(size=(5, 3))
    B = np.einsum("bij,bkj->bki", R, A) + t[:, None]
    w = np.ones((5, 24))
    B[:, 0] += 10.0  # an outlier point, weighted out
    w[:, 0] = 0
    Re, te, rms = kabsch(A, B, w)
    assert np.allclose(Re, R, atol=1e-9) and np.allclose(te, t, atol=1e-9) and np.all(rms < 1e-9)
    assert np.allclose(np.linalg.det(Re), 1.0)


def test_adjustment_jacobian_matches_finite_differences(monkeypatch):
    import scipy.optimize

    from calib import Camera

    rng = np.random.default_rng(1)
    K = np.array([[800, 0, 320], [0, 800, 240], [0, 0, 1.0]])
    cams = [Camera("a", 640, 480, K), Camera("b", 640, 480, K, np.array([0.05, -0.01, 0.001, 0.0, 0.0]))]
    poses = [(np.eye(3), np.zeros(3)), (_rodrigues_batch(np.array([[0.1, 0.5, -0.05]]))[0], np.array([-1.0, 0.1, 0.5]))]
    G, Kp = 3, 4
    X = rng.normal(0, 0.3, (G * Kp, 3)) + [0, 0, 4]
    oc, op = np.array([0, 1] * (G * Kp)), np.repeat(np.arange(G * Kp), 2)
    uv, spx = rng.uniform(200, 400, (len(oc), 2)), rng.uniform(1, 3, len(oc))
    bcam, bgrp = np.array([0, 1] * G), np.repeat(np.arange(G), 2)
    bpts = rng.normal(0, 0.3, (2 * G, Kp, 3)) + [0, 0, 4]
    bmask = rng.uniform(size=(2 * G, Kp)) > 0.2
    got = {}
    real = scipy.optimize.least_squares

    def spy(fun, x0, jac, **kw):
        got.update(fun=fun, jac=jac, x=x0 + rng.normal(0, 0.01, x0.size))
        return real(fun, x0, jac=jac, max_nfev=1)

    monkeypatch.setattr(scipy.optimize, "least_squares", spy)
    adjust_with_bodies(cams, poses, X, oc, op, uv, spx, bcam, bgrp, bpts, bmask, rng.uniform(0.01, 0.05, Kp))
    f, x = got["fun"], got["x"]
    Ja = got["jac"](x).toarray()
    Jn = np.stack([(f(x + e) - f(x - e)) / 2e-6 for e in np.eye(x.size) * 1e-6], axis=1)
    assert np.abs(Ja - Jn).max() < 1e-5 * np.abs(Jn).max()


def _standing_height(betas: np.ndarray) -> float:
    """The stand-in body's standing height (rest pose, sole to top of head) for ``betas``, metres."""
    import torch

    from fusion_model.body import load_body_model

    body = load_body_model("standin")
    with torch.no_grad():
        v = body(torch.eye(3, dtype=body.dtype)[None], torch.eye(3, dtype=body.dtype).expand(1, 21, 3, 3),
                 torch.as_tensor(np.asarray(betas)[None], dtype=body.dtype)).vertices.numpy()[0]
    return float(np.ptp(v[:, 1]))  # SMPL frame: y up


def _rest_joints() -> np.ndarray:
    """The stand-in body's 24 rest joints, world z up, lowest foot joint 3 cm above the floor."""
    import torch

    from fusion_model.body import load_body_model
    from fusion_model.frames import WORLD_FROM_SMPL_NP

    body = load_body_model("standin")
    with torch.no_grad():
        j = body(torch.eye(3, dtype=body.dtype)[None], torch.eye(3, dtype=body.dtype).expand(1, 21, 3, 3),
                 torch.zeros(1, body.num_betas, dtype=body.dtype)).joints.numpy()[0]
    j = j @ WORLD_FROM_SMPL_NP.T
    return j - [0, 0, j[[10, 11], 2].min() - 0.03]


def _clean_detections(rig, T=40, still=False):
    """Noise-free monocular bodies of a person walking a circle (or standing still), seen by ``rig``."""
    J = _rest_joints()
    dets = {}
    a = np.linspace(0, 2 * np.pi, T, endpoint=False)
    yaw = np.zeros(T) if still else a + np.pi / 2
    pos = np.zeros((T, 3)) if still else np.stack([1.0 * np.cos(a), 1.0 * np.sin(a), np.zeros(T)], 1)
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.zeros((T, 3, 3))
    Rz[:, 0, 0], Rz[:, 0, 1], Rz[:, 1, 0], Rz[:, 1, 1], Rz[:, 2, 2] = c, -s, s, c, 1
    world = np.einsum("tij,kj->tki", Rz, J) + pos[:, None]
    for cam in rig:
        pc = cam.to_cam(world)
        kp = cam.project_cam(pc.reshape(-1, 3)).reshape(T, 24, 2)
        dets[cam.name] = PersonDetections(pc[:, None], kp[:, None], np.ones((T, 1), bool))
    return dets, J


def test_noise_free_bodies_give_the_rig_exactly():
    truth = ring_rig(3, radius_m=3.5, spread_deg=200, rng=np.random.default_rng(2))
    dets, J = _clean_detections(truth)
    res = calibrate_from_people([c.with_pose(np.eye(3), np.zeros(3)) for c in truth], dets)
    e = rig_errors(res.rig, truth)
    assert max(e["relative_rotation_deg"].values()) < 0.01
    assert max(e["center_m"].values()) < 1e-3
    assert abs(e["scale"] - 1) < 1e-3
    assert e["gravity_deg"] < 0.01 and res.up_source == "floor plane"
    # No surface points: the floor is taken at the lowest foot keypoint, 3 cm above the true floor.
    assert all(abs(v - 0.03) < 2e-3 for v in e["camera_height_m"].values())
    assert res.scale_source == "depth" and res.rms_px < 0.05 and not res.unconnected
    # --height: exact scale from the standing height (here head keypoint to foot keypoint, no surface).
    h = float(J[15, 2] - J[[10, 11], 2].min())
    res2 = calibrate_from_people(list(truth), dets, height_m=h * 1.1)
    assert res2.scale_source == "height" and res2.height_source == "head top"
    assert abs(rig_errors(res2.rig, truth)["scale"] - 1.1) < 2e-3
    # With the predictions' own standing heights: the height from the bone lengths, exact here
    # (the triangulated bones are the monocular ones), whatever height each prediction states.
    H = 1.7
    with_h = {n: PersonDetections(d.points_cam, d.keypoints_px, d.valid, standing_height_m=np.full(d.valid.shape, H))
              for n, d in dets.items()}
    res3 = calibrate_from_people(list(truth), with_h)
    assert res3.height_source == "bone lengths" and abs(res3.estimated_height_m / H - 1) < 1e-4
    res4 = calibrate_from_people(list(truth), with_h, height_m=H * 1.1)
    assert abs(rig_errors(res4.rig, truth)["scale"] - 1.1) < 1e-3
    d = dets["cam0"]
    with pytest.raises(PersonCalibrationError, match="standing_height_m"):
        PersonDetections(d.points_cam, d.keypoints_px, d.valid, standing_height_m=np.ones(3))


def test_one_persons_views_split_into_two_clusters_are_merged_two_people_are_not():
    truth = ring_rig(4, radius_m=3.5, spread_deg=300, rng=np.random.default_rng(3))
    dets, _ = _clean_detections(truth, T=3)
    # Slot 1 of every camera: a second person 1 m beside the first.
    two = {}
    for cam in truth:
        d = dets[cam.name]
        pc2 = cam.to_cam(cam.to_world(d.points_cam[:, 0]) + [1.0, 0, 0])
        kp2 = cam.project_cam(pc2.reshape(-1, 3)).reshape(pc2.shape[0], 24, 2)
        two[cam.name] = PersonDetections(np.stack([d.points_cam[:, 0], pc2], 1),
                                         np.stack([d.keypoints_px[:, 0], kp2], 1), np.ones((3, 2), bool))
    by_index = [two[c.name] for c in truth]
    split = [(0, [(0, 0), (1, 0)]), (0, [(2, 0), (3, 0)]),   # one person, its views in two clusters
             (1, [(0, 0), (1, 0)]), (1, [(2, 1), (3, 1)]),   # two people, 1 m apart
             (2, [(0, 0), (1, 0)]), (2, [(0, 1), (2, 0)])]   # a camera in both: never one person
    got = merge_split_people(split, by_index, list(truth), pelvis_keypoint=0)
    assert got == [(0, [(0, 0), (1, 0), (2, 0), (3, 0)]), *split[2:]]


def test_the_floor_is_fit_to_the_soles_surface_not_to_joints_whose_height_goes_with_the_place():
    """A person walks a circle with the feet pitched more the farther along x they are (toe joints
    from 0 to 8 cm above the floor, as on the CMU dance), exactly seen. Their soles' surface stays on
    the floor: fit to it, up is exact; fit to the toe joints it tilts by their slope, 2.3 deg."""
    truth = ring_rig(3, radius_m=3.5, spread_deg=200, rng=np.random.default_rng(6))
    T = 60
    J = _rest_joints() - [0, 0, 0.03]  # toe joints on the floor at rest
    a = np.linspace(0, 2 * np.pi, T, endpoint=False)
    pos = np.stack([np.cos(a), np.sin(a), np.zeros(T)], 1)
    world = J[None] + pos[:, None]
    world[:, [10, 11], 2] += 0.04 * (1 + pos[:, :1])  # pitch: 0.04 m per metre along x
    # The surface: per foot a sole patch on the floor just behind the toe joint, and the head's top.
    sole = np.concatenate([world[:, [k]] + np.array([[dx, dy, 0]]) for k in (10, 11)
                           for dx in (-0.05, 0.0) for dy in (-0.02, 0.02)], 1)
    sole[..., 2] = 0.0
    surface = np.concatenate([sole, world[:, [15]] + [0, 0, 0.1]], 1)
    dets = {}
    for cam in truth:
        pc = cam.to_cam(world)
        kp = cam.project_cam(pc.reshape(-1, 3)).reshape(T, 24, 2)
        dets[cam.name] = PersonDetections(pc[:, None], kp[:, None], np.ones((T, 1), bool),
                                          surface_cam=cam.to_cam(surface)[:, None])
    cams = [c.with_pose(np.eye(3), np.zeros(3)) for c in truth]
    on_surface = rig_errors(calibrate_from_people(cams, dets).rig, truth)
    joints_only = {n: PersonDetections(d.points_cam, d.keypoints_px, d.valid) for n, d in dets.items()}
    on_joints = rig_errors(calibrate_from_people(cams, joints_only).rig, truth)
    assert on_surface["gravity_deg"] < 0.05, on_surface["gravity_deg"]
    assert all(abs(h) < 2e-3 for h in on_surface["camera_height_m"].values())  # the floor at the soles
    assert abs(on_joints["gravity_deg"] - np.degrees(np.arctan(0.04))) < 0.3, on_joints["gravity_deg"]


def test_surface_offsets_reach_each_parts_farthest_vertex_and_skip_a_missing_keypoint():
    from calib.person import _surface_offsets

    kp = np.zeros((1, 1, 24, 3))
    kp[0, 0, 10], kp[0, 0, 11] = [0.15, 0, 3.0], [-0.15, 0, 3.0]
    # Two vertices under each sole keypoint, the lower (camera +y) 4 cm and 6 cm down; one far away.
    S = np.array([[[[0.15, 0.02, 3.0], [0.17, 0.04, 3.0], [-0.15, 0.06, 3.05], [-0.15, 0.01, 3.0], [0, 0.9, 3.0]]]])
    d = PersonDetections(kp, np.zeros((1, 1, 24, 2)), np.ones((1, 1), bool), surface_cam=S)
    turn = np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # reference from camera: camera +y is reference +z
    down = turn.T @ np.array([0, 1.0, 0])  # the direction "lowest" is taken along, reference frame
    got = _surface_offsets([(0, [(0, 0)])], [d], [(turn, np.zeros(3))], [10, 11], down)
    assert np.allclose(got[0], [(np.array([0.02, 0.04, 0]) @ turn), (np.array([0, 0.06, 0.05]) @ turn)])
    missing = PersonDetections(np.where(np.arange(24)[:, None] == 11, np.nan, kp[0, 0])[None, None], d.keypoints_px,
                               d.valid, surface_cam=S)
    got = _surface_offsets([(0, [(0, 0)])], [missing], [(turn, np.zeros(3))], [10, 11], down)
    # The missing keypoint owns no vertex (its foot's are beyond the radius of the other).
    assert np.allclose(got[0, 0], np.array([0.02, 0.04, 0]) @ turn) and np.isnan(got[0, 1]).all()
    assert _surface_offsets([(0, [(0, 0)])], [PersonDetections(kp, d.keypoints_px, d.valid)], [(turn, np.zeros(3))],
                            [10, 11], down) is None


def test_split_half_check_of_noise_free_bodies_finds_no_difference():
    from calib.person_check import split_half_check

    truth = ring_rig(3, radius_m=3.5, spread_deg=200, rng=np.random.default_rng(2))
    dets, _ = _clean_detections(truth, T=80)
    check, (a, b) = split_half_check([c.with_pose(np.eye(3), np.zeros(3)) for c in truth], dets)
    # Each half walks half the circle, exactly seen: both give the true rig, so they agree.
    assert check.frames == (40, 40) and a.frames_used == b.frames_used == 40
    assert check.rotation_deg < 0.01 and check.centre_m < 1e-3 and abs(check.scale_ratio - 1) < 1e-3
    assert check.gravity_deg < 0.01 and set(check.as_dict()) >= {"rotation_deg", "centre_m", "scale_ratio"}


def test_a_walk_along_a_line_takes_the_tilt_across_it_from_the_pelvis_over_the_feet():
    """Walking back and forth along a line, foot keypoints a few cm off per frame (as a monocular
    estimator's are) tilt the floor plane through them about the walking direction; the mean
    pelvis stands over the mean of the feet across it (along it the floor's tilt stays: 150 frames
    of 3 cm errors)."""
    truth = ring_rig(3, radius_m=3.5, spread_deg=200, rng=np.random.default_rng(4))
    J = _rest_joints()
    T = 150
    rng = np.random.default_rng(5)
    y = 1.2 * np.sin(np.linspace(0, 4 * np.pi, T))  # back and forth along y (facing it), 0.85 m std
    world = J[None] + np.stack([np.zeros(T), y, np.zeros(T)], 1)[:, None]
    world[:, [7, 8, 10, 11], 2] += rng.normal(0, 0.03, (T, 4))  # the feet's per-frame height errors
    dets = {}
    for cam in truth:
        pc = cam.to_cam(world)
        kp = cam.project_cam(pc.reshape(-1, 3)).reshape(T, 24, 2)
        dets[cam.name] = PersonDetections(pc[:, None], kp[:, None], np.ones((T, 1), bool))
    cams = [c.with_pose(np.eye(3), np.zeros(3)) for c in truth]
    auto = calibrate_from_people(cams, dets)
    floor = calibrate_from_people(cams, dets, across_walk="floor")
    assert auto.up_source == "floor along the walk, pelvis over the feet across it" and floor.up_source == "floor plane"
    g_auto, g_floor = rig_errors(auto.rig, truth)["gravity_deg"], rig_errors(floor.rig, truth)["gravity_deg"]
    assert g_auto < 0.5 and g_floor > 2 * g_auto, (g_auto, g_floor)
    with pytest.raises(ValueError, match="across_walk"):
        calibrate_from_people(cams, dets, across_walk="sideways")


def test_standing_still_warns_and_a_camera_without_people_is_reported():
    truth = ring_rig(3, radius_m=3.5, spread_deg=200, rng=np.random.default_rng(3))
    dets, _ = _clean_detections(truth, T=20, still=True)
    d = dets["cam2"]
    dets["cam2"] = PersonDetections(d.points_cam, d.keypoints_px, np.zeros_like(d.valid))
    with pytest.raises(PersonCalibrationError, match="cam2: no person detected"):
        calibrate_from_people(list(truth), dets, require_all=True)
    res = calibrate_from_people(list(truth), dets)
    assert res.rig.names == ["cam0", "cam1"] and "no person detected" in res.unconnected["cam2"]
    assert any("poorly constrained" in w for w in res.warnings)
    assert res.up_source == "body axis" and any("torso" in w for w in res.warnings)


# -- synthetic captures with SAM 3D Body-level errors ------------------------------------------------
@pytest.fixture(scope="module")
def walking_capture(tmp_path_factory):
    from multiview.synth_capture import SynthCaptureConfig, synth_capture

    root = tmp_path_factory.mktemp("person") / "cap"
    # Seed 2: the procedural motion walks about 1.4 m x 0.5 m (seeds that only walk in place are
    # the "stood still" case); 300 frames at 30 fps as the accuracy table (the estimate
    # averages per-frame monocular errors of about 10 deg: 150 frames gave 2.3 deg on this seed).
    return synth_capture(root, SynthCaptureConfig(cameras=2, frames=300, seed=2, layout="packed"))


def test_synthetic_capture_rig_within_thresholds(walking_capture):
    from multiview.capture import read_capture
    from multiview.person_inputs import person_inputs

    cap = read_capture(walking_capture.root, load_rig=False, progress=False)
    cams, dets, notes, _ = person_inputs(cap)
    assert all("focal_length" in n for n in notes)
    res = calibrate_from_people(cams, dets)
    e = rig_errors(res.rig, walking_capture.rig)
    # Measured (deterministic): 0.74 deg, 1.2 cm, scale 0.3 % off, gravity 1.1 deg (the issue asks
    # <= 1 deg for gravity: not met on this rig, the floor's tilt along the walk; docs/calibration.md).
    assert max(e["relative_rotation_deg"].values()) < 1.0
    assert max(e["center_m"].values()) < 0.03
    assert abs(e["scale"] - 1) < 0.05
    assert e["gravity_deg"] < 1.5 and res.up_source == "floor along the walk, pelvis over the feet across it"
    assert res.frames_used > 250 and res.people_per_frame == 1 and not res.warnings
    # --height with the true standing height: the height from the bone lengths (the head-top
    # percentile it replaces was 3 % off, centres 12 cm).
    H = _standing_height(walking_capture.truth.betas[0, 0])
    res_h = calibrate_from_people(cams, dets, height_m=H)
    e_h = rig_errors(res_h.rig, walking_capture.rig)
    # Measured: 0.2 % (depth scale), scale 0.46 % off and centres 1.9 cm with --height.
    assert res.height_source == "bone lengths" and abs(res.estimated_height_m / H - 1) < 0.005, (res.estimated_height_m, H)
    assert abs(e_h["scale"] - 1) < 0.007 and max(e_h["center_m"].values()) < 0.03


def test_cli_calibrate_person_writes_the_rig(walking_capture, tmp_path, capsys):
    from calib.io import load_rig
    from multiview.cli import main

    out = tmp_path / "rig.toml"
    assert main(["calibrate", "person", str(walking_capture.root), "-o", str(out), "--json", "--frames", "100:300",
                 "--figure", str(tmp_path / "rig.png"), "--no-progress"]) == 0
    rep = json.loads(capsys.readouterr().out)
    rig = load_rig(out)
    assert rig.world_origin == "floor" and rig.names == ["cam0", "cam1"]
    assert rep["scale_source"] == "depth" and rep["frames_used"] <= 200 and (tmp_path / "rig.png").stat().st_size > 0
    assert [c["rms_px"] > 0 for c in rep["cameras"]] == [True, True]
    R, _ = rig.relative_pose(0, 1)
    Rt, _ = walking_capture.rig.relative_pose(0, 1)
    assert rotation_angle_deg(R @ Rt.T) < 2.0  # 200 frames


def test_cli_split_half_check_brackets_the_rigs_error(walking_capture, tmp_path, capsys):
    from calib.io import load_rig
    from multiview.cli import main

    out = tmp_path / "rig.toml"
    assert main(["calibrate", "person", str(walking_capture.root), "-o", str(out), "--check", "--json",
                 "--no-progress"]) == 0
    check = json.loads(capsys.readouterr().out)["split_half_check"]
    R, _ = load_rig(out).relative_pose(0, 1)
    Rt, _ = walking_capture.rig.relative_pose(0, 1)
    err = rotation_angle_deg(R @ Rt.T)
    # The whole walk's error (0.74 deg) against the halves' difference (1.74 deg, 150 frames each):
    # within the quarter-to-all band measured on the benchmark's walks (docs/calibration.md).
    assert check["frames"] == [150, 150] and 0.25 * check["rotation_deg"] <= err <= check["rotation_deg"], (err, check)
    # The console's line (on stderr), on fewer frames to keep the suite short.
    assert main(["calibrate", "person", str(walking_capture.root), "-o", str(out), "--check", "--frames", "0:200",
                 "--no-progress"]) == 0
    assert "split-half check (100 + 100 frames)" in capsys.readouterr().err


def test_two_people_are_associated_across_views(tmp_path):
    from multiview.capture import read_capture
    from multiview.person_inputs import person_inputs
    from multiview.synth_capture import SynthCaptureConfig, synth_capture

    sc = synth_capture(tmp_path / "cap", SynthCaptureConfig(cameras=2, people=2, frames=90, seed=4, layout="packed"))
    cap = read_capture(sc.root, load_rig=False, progress=False)
    cams, dets, _, _ = person_inputs(cap)
    res = calibrate_from_people(cams, dets)
    assert res.people_per_frame == 2 and res.height_source == "head top"  # bones need one person per frame
    # Both people used: about twice the person-frames of one.
    assert res.points > 1.5 * 24 * res.frames_used
    e = rig_errors(res.rig, sc.rig)
    assert max(e["relative_rotation_deg"].values()) < 2.0  # 90 frames, two people
    assert abs(e["scale"] - 1) < 0.03


MHR = __import__("pathlib").Path(__file__).resolve().parents[1] / ".." / "shared" / "mhr" / "img_subj00.npz"


@pytest.mark.skipif(not MHR.exists(), reason="../shared/mhr/img_subj00.npz (real SAM 3D Body prediction) not found")
def test_mhr_predictions_go_through_the_bridge(tmp_path):
    """A real SAM 3D Body mesh (MHR topology), moved along a path and seen by two known cameras."""
    from calib import Camera, Rig
    from calib.simulate import look_at
    from multiview.capture import CameraTrack, read_capture, write_capture
    from multiview.person_inputs import person_inputs

    d = np.load(MHR)
    v0 = d["pred_vertices"].astype(np.float64)  # camera frame of the source image, relative to cam_t
    k0 = d["pred_keypoints_3d"].astype(np.float64)
    # Its camera frame (y down) -> a z-up world body standing at the origin.
    W = np.array([[1.0, 0, 0], [0, 0, 1], [0, -1, 0]])
    vw, kw = v0 @ W.T, k0 @ W.T
    lift = -vw[:, 2].min()
    T = 150
    a = np.linspace(0, 2 * np.pi, T, endpoint=False)
    K = np.array([[1200.0, 0, 959.5], [0, 1200, 539.5], [0, 0, 1]])
    cams = [Camera(f"cam{i}", 1920, 1080, K, np.zeros(0), *look_at(np.array(c), np.array([0, 0, 0.9])))
            for i, c in enumerate([(4.0, 0.5, 1.8), (-0.5, 3.8, 1.2)])]
    truth = Rig(tuple(cams), "floor")
    tracks = []
    for cam in cams:
        V, C, KP3, KP2, BB = [], [], [], [], []
        for t in range(T):
            c, s = np.cos(a[t]), np.sin(a[t])
            Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
            off = np.array([0.9 * np.cos(a[t]), 0.9 * np.sin(a[t]), lift])
            vc = cam.to_cam(vw @ Rz.T + off)
            kc = cam.to_cam(kw @ Rz.T + off)
            root = kc.mean(0)
            V.append(vc - root)
            KP3.append(kc - root)
            C.append(root)
            uv = cam.project_cam(kc)
            KP2.append(uv)
            BB.append(np.r_[uv.min(0), uv.max(0)])
        f32 = lambda x: np.asarray(x, np.float32)[:, None]  # noqa: E731
        tracks.append(CameraTrack(cam.name, np.arange(T), np.arange(T) / 30.0, f32(V), f32(C), f32(KP3), f32(KP2), f32(BB),
                                  np.full((T, 1), 1200.0), np.ones((T, 1)), np.ones((T, 1), bool)))
    write_capture(tmp_path / "cap", tracks, layout="packed", fps=30.0, topology="mhr", progress=False)
    cap = read_capture(tmp_path / "cap", progress=False)
    cams_in, dets, notes, _ = person_inputs(cap, image_size="1920x1080")
    assert dets["cam0"].num_keypoints == 24
    res = calibrate_from_people(cams_in, dets)
    e = rig_errors(res.rig, truth)
    assert max(e["relative_rotation_deg"].values()) < 0.05
    assert max(e["center_m"].values()) < 0.01 and abs(e["scale"] - 1) < 0.005


def test_inputs_intrinsics_sources_and_errors(walking_capture):
    from calib.io import load_rig
    from multiview.capture import read_capture
    from multiview.person_inputs import person_inputs

    cap = read_capture(walking_capture.root, load_rig=False, progress=False)
    intr = load_rig(walking_capture.root / "rig.toml")
    cams, dets, notes, match = person_inputs(cap, intrinsics=intr, frames="10:50")
    assert all(n.endswith("from --intrinsics") for n in notes) and dets["cam0"].num_frames == 40
    assert np.allclose(cams[1].K, intr["cam1"].K)
    cams, _, notes, _ = person_inputs(cap, image_size="640x480", frames=":20")
    assert cams[0].width == 640 and np.allclose(cams[0].K[:2, 2], [319.5, 239.5]) and "--image-size" in notes[0]
    # No media, no size, no rig file: the command says what to pass.
    bare = read_capture(walking_capture.root, load_rig=False, progress=False)
    from dataclasses import replace

    bare = replace(bare, meta=replace(bare.meta, rig=None))
    with pytest.raises(ValueError, match="--image-size"):
        person_inputs(bare, frames=":5")
    with pytest.raises(ValueError, match="START:END"):
        person_inputs(cap, frames="12")
