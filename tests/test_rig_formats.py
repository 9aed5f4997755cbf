"""Every rig format: read, write, round trip, conventions, and the real Pose2Sim files."""

from __future__ import annotations

import json
import tomllib
import warnings
from pathlib import Path

import cv2
import numpy as np
import pytest

from calib import Camera, Rig
from calib.formats import RigFormatError
from calib.io import detect_format, load_rig, save_rig
from test_rig_io import assert_rigs_close, random_rig

SHARED = Path(__file__).resolve().parents[1].parent / "shared"
POSE2SIM = SHARED / "calib" / "pose2sim_demo" / "calibration"
needs_pose2sim = pytest.mark.skipif(not (POSE2SIM / "Calib_qualisys.toml").is_file(),
                                    reason=f"Pose2Sim demo calibration absent ({POSE2SIM})")

# format -> (path inside tmp, what survives: names, gravity, pose)
ROUND_TRIPS = {
    "pose2sim": ("Calib.toml", True, False, True),
    "anipose": ("calibration.toml", True, False, True),
    "caliscope": ("camera_array.toml", False, False, True),
    "easymocap": ("easymocap", True, False, True),
    "colmap": ("colmap_bin", True, False, True),
    "colmap-text": ("colmap_txt", True, False, True),
    "fastsam3d": ("fastsam", True, True, False),
}


def _no_pose(rig: Rig) -> Rig:
    return Rig(tuple(Camera(c.name, c.width, c.height, c.K, np.zeros(0), gravity_cam=c.gravity_cam) for c in rig), "unknown")


@pytest.mark.parametrize("fmt", sorted(ROUND_TRIPS))
def test_round_trip(tmp_path: Path, fmt: str) -> None:
    sub, names, gravity, pose = ROUND_TRIPS[fmt]
    rig = random_rig(4, seed=11)
    if fmt == "caliscope":
        rig = Rig(tuple(Camera(f"cam_{i}", c.width, c.height, c.K, c.dist, c.R, c.t) for i, c in enumerate(rig)))
    path = tmp_path / sub
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # fastsam3d warns that it drops poses
        save_rig(rig, path, fmt=fmt)
    assert detect_format(path).name == fmt
    back = load_rig(path)
    assert back.metadata["source_format"] == fmt
    expect = rig if pose else _no_pose(rig)
    assert_rigs_close(expect, back, 1e-9, names=names, gravity=gravity)
    if fmt == "caliscope":
        assert back.names == rig.names


@pytest.mark.parametrize("fmt", ["pose2sim", "anipose", "caliscope", "colmap"])
def test_fisheye_round_trip(tmp_path: Path, fmt: str) -> None:
    rig = random_rig(2, seed=4, fisheye=True, gravity=False)
    rig = Rig(tuple(c for c in rig), "unknown")
    save_rig(rig, tmp_path / "r", fmt=fmt) if fmt == "colmap" else save_rig(rig, tmp_path / "r.toml", fmt=fmt)
    back = load_rig(tmp_path / ("r" if fmt == "colmap" else "r.toml"), fmt=fmt)
    assert [c.model for c in back] == ["fisheye", "fisheye"]
    assert_rigs_close(rig, back, 1e-9, names=fmt != "caliscope")


@needs_pose2sim
def test_reads_real_pose2sim_qualisys_file() -> None:
    rig = load_rig(POSE2SIM / "Calib_qualisys.toml")
    assert rig.metadata["source_format"] == "pose2sim"
    assert rig.names == ["cam_01", "cam_02", "cam_03", "cam_04"]
    c = rig["cam_01"]
    assert (c.width, c.height) == (1088, 1920)
    assert c.K[0, 0] == 1681.244873046875 and c.K[1, 2] == 948.137390140625
    np.testing.assert_array_equal(c.dist, [-0.000721609375, 0.002187234375, 9.5e-06, 1.078125e-05])
    # rotation is a Rodrigues vector of world -> camera, translation in metres
    R = cv2.Rodrigues(np.array([1.6882754799999993, 1.0483220499999997, -0.41955852000000016]))[0]
    np.testing.assert_allclose(c.R, R, atol=1e-15)
    np.testing.assert_array_equal(c.t, [0.3211048899999996, 0.9563320600000009, 2.8907130499999996])
    # Lab cameras stand 1.5-2.5 m above the Qualisys floor (z up) and look down at the capture area.
    assert np.all((rig.centers[:, 2] > 1.0) & (rig.centers[:, 2] < 3.0))
    assert all(cam.viewing_direction[2] < 0 for cam in rig)


@needs_pose2sim
def test_real_pose2sim_scene_calibration_agrees_with_qualisys() -> None:
    q = load_rig(POSE2SIM / "Calib_qualisys.toml")
    s = load_rig(POSE2SIM / "Calib_scene.toml")
    assert s.names == ["int_cam01_img", "int_cam02_img", "int_cam03_img", "int_cam04_img"]
    # REFERENCE.md: the two calibrations agree to about 5 cm / 1-2 degrees
    d = np.linalg.norm(q.centers - s.centers, axis=1)
    assert np.all(d < 0.15), d
    for a, b in zip(q, s):
        ang = np.degrees(np.arccos(np.clip((np.trace(a.R @ b.R.T) - 1) / 2, -1, 1)))
        assert ang < 3.0


@needs_pose2sim
def test_pose2sim_write_matches_its_conventions(tmp_path: Path) -> None:
    rig = load_rig(POSE2SIM / "Calib_qualisys.toml")
    save_rig(rig, tmp_path / "Calib.toml")
    doc = tomllib.loads((tmp_path / "Calib.toml").read_text())
    ref = tomllib.loads((POSE2SIM / "Calib_qualisys.toml").read_text())
    assert list(doc) == list(ref)
    for k in ref:
        assert set(doc[k]) == set(ref[k])
        if k != "metadata":
            np.testing.assert_allclose(doc[k]["rotation"], ref[k]["rotation"], atol=1e-12)
            assert doc[k]["translation"] == ref[k]["translation"] and doc[k]["size"] == ref[k]["size"]
    assert doc["metadata"] == {"adjusted": False, "error": 0.0}


def _anipose_text(n: int) -> str:
    rig = random_rig(n, seed=5, gravity=False)
    order = sorted(range(n), key=str)  # what aniposelib's sorted() of keys gives: 0, 1, 10, 11, 2, ...
    parts = []
    for i in order[::-1]:  # written shuffled on purpose
        c = rig[i]
        parts.append(
            f'[cam_{i}]\nname = "{c.name}"\nsize = [{c.width}, {c.height}]\nmatrix = {c.K.tolist()}\n'
            f"distortions = {c.dist.tolist()}\nrotation = {cv2.Rodrigues(c.R)[0].ravel().tolist()}\n"
            f"translation = {c.t.tolist()}\n"
        )
    return "\n".join(parts) + "\n[metadata]\n"


def test_anipose_twelve_cameras_ordered_by_number(tmp_path: Path) -> None:
    p = tmp_path / "calibration.toml"
    p.write_text(_anipose_text(12))
    assert detect_format(p).name == "anipose"
    rig = load_rig(p)
    assert rig.names == [f"cam{i}" for i in range(12)]
    ref = random_rig(12, seed=5, gravity=False)
    assert_rigs_close(ref, rig, 1e-12)
    save_rig(rig, tmp_path / "out.toml", fmt="anipose")
    doc = tomllib.loads((tmp_path / "out.toml").read_text())
    assert [doc[f"cam_{i}"]["name"] for i in range(12)] == rig.names


def test_anipose_singular_distortion_key(tmp_path: Path) -> None:
    p = tmp_path / "calibration.toml"
    p.write_text(_anipose_text(2).replace("distortions =", "distortion ="))
    rig = load_rig(p)
    assert rig[0].dist.size == 5 and np.any(rig[0].dist != 0)


def test_caliscope_reads_matrix_rotation_and_legacy_port_tables(tmp_path: Path) -> None:
    rig = random_rig(2, seed=2, gravity=False)
    c0, c1 = rig
    new = tmp_path / "camera_array.toml"
    new.write_text(
        f"[cameras.0]\ncam_id = 0\nsize = [{c0.width}, {c0.height}]\nmatrix = {c0.K.tolist()}\n"
        f"distortions = {c0.dist.tolist()}\nrotation = {c0.R.tolist()}\ntranslation = {c0.t.tolist()}\nerror = 0.2\n"
        f"[cameras.1]\ncam_id = 1\nsize = [{c1.width}, {c1.height}]\nmatrix = {c1.K.tolist()}\n"
        f"distortions = {c1.dist.tolist()}\nrotation = {cv2.Rodrigues(c1.R)[0].ravel().tolist()}\n"
        f"translation = {c1.t.tolist()}\n"
    )
    back = load_rig(new)
    assert back.names == ["cam_0", "cam_1"]
    assert_rigs_close(rig, back, 1e-12, names=False)
    legacy = tmp_path / "config.toml"
    legacy.write_text(new.read_text().replace("[cameras.0]\ncam_id = 0", "[cam_0]\nport = 0")
                      .replace("[cameras.1]\ncam_id = 1", "[cam_1]\nport = 1"))
    assert detect_format(legacy).name == "caliscope"
    assert_rigs_close(rig, load_rig(legacy), 1e-12, names=False)
    unposed = tmp_path / "unposed.toml"
    unposed.write_text(new.read_text().split("[cameras.1]")[0].replace(f"translation = {c0.t.tolist()}\n", ""))
    with pytest.raises(RigFormatError, match=r"camera 0 has no pose \(missing \['translation'\]\)"):
        load_rig(unposed)


def test_easymocap_files_and_pairs(tmp_path: Path) -> None:
    rig = random_rig(3, seed=8, gravity=False)
    save_rig(rig, tmp_path / "em", fmt="easymocap")
    fs = cv2.FileStorage(str(tmp_path / "em" / "extri.yml"), cv2.FILE_STORAGE_READ)
    np.testing.assert_allclose(cv2.Rodrigues(fs.getNode("R_cam1").mat())[0], rig[1].R, atol=1e-12)
    np.testing.assert_array_equal(fs.getNode("Rot_cam1").mat(), rig[1].R)
    np.testing.assert_array_equal(fs.getNode("T_cam1").mat().ravel(), rig[1].t)
    fs.release()
    # either file of the pair names the rig
    assert_rigs_close(rig, load_rig(tmp_path / "em" / "intri.yml"), 1e-12)
    assert_rigs_close(rig, load_rig(tmp_path / "em" / "extri.yml"), 1e-12)
    (tmp_path / "lonely").mkdir()
    (tmp_path / "em" / "intri.yml").rename(tmp_path / "lonely" / "intri.yml")
    with pytest.raises(FileNotFoundError, match="extri.yml"):
        load_rig(tmp_path / "lonely", fmt="easymocap")


def test_easymocap_without_size_estimates_it(tmp_path: Path) -> None:
    rig = random_rig(1, seed=8, gravity=False)
    save_rig(rig, tmp_path / "em", fmt="easymocap")
    p = tmp_path / "em" / "intri.yml"
    lines = [ln for ln in p.read_text().splitlines() if not ln.startswith(("H_", "W_"))]
    p.write_text("\n".join(lines) + "\n")
    with pytest.warns(UserWarning, match="estimated as twice the principal point"):
        back = load_rig(tmp_path / "em")
    assert abs(back[0].width - rig[0].width) <= 40 and back.metadata["size_estimated"] == "cam0"


def test_colmap_model_mapping_and_pixel_centre(tmp_path: Path) -> None:
    import pycolmap

    rec = pycolmap.Reconstruction()
    specs = [("SIMPLE_PINHOLE", [800, 320, 240]), ("PINHOLE", [800, 810, 320, 240]),
             ("SIMPLE_RADIAL", [800, 320, 240, 0.1]), ("RADIAL", [800, 320, 240, 0.1, -0.02]),
             ("OPENCV", [800, 810, 320, 240, 0.1, -0.02, 0.001, 0.002]),
             ("FULL_OPENCV", [800, 810, 320, 240, 0.1, -0.02, 0.001, 0.002, 0.01, 0.001, 0.002, 0.003]),
             ("OPENCV_FISHEYE", [800, 810, 320, 240, 0.1, -0.02, 0.001, 0.002])]
    for i, (model, params) in enumerate(specs, start=1):
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model=model, width=640, height=480, params=params, camera_id=i))
        rec.add_image_with_trivial_frame(pycolmap.Image(name=f"v{i}/000001.jpg", camera_id=i, image_id=i),
                                         pycolmap.Rigid3d(pycolmap.Rotation3d(np.eye(3)), np.array([0.0, 0.0, float(i)])))
    rec.write(str(tmp_path))
    rig = load_rig(tmp_path)
    assert rig.names == [f"v{i}" for i in range(1, 8)]
    np.testing.assert_allclose(rig[0].K, [[800, 0, 319.5], [0, 800, 239.5], [0, 0, 1]])
    np.testing.assert_allclose(rig[3].dist, [0.1, -0.02, 0, 0])
    assert rig[5].dist.size == 8 and rig[6].model == "fisheye"
    np.testing.assert_allclose(rig[2].t, [0, 0, 3])
    # Same pixel from pycolmap's own projection and ours (after the 0.5 shift).
    X = np.array([[0.3, -0.2, 2.0]])
    for i, cam in enumerate(rig, start=1):
        uv_colmap = rec.cameras[i].img_from_cam(X[0])
        uv_ours = cam.project_cam(X)[0]
        np.testing.assert_allclose(uv_ours + 0.5, uv_colmap, atol=1e-9)


def test_colmap_refuses_other_models(tmp_path: Path) -> None:
    import pycolmap

    rec = pycolmap.Reconstruction()
    rec.add_camera_with_trivial_rig(pycolmap.Camera(model="FOV", width=640, height=480, params=[800, 810, 320, 240, 0.5], camera_id=1))
    rec.add_image_with_trivial_frame(pycolmap.Image(name="a.jpg", camera_id=1, image_id=1), pycolmap.Rigid3d())
    rec.write(str(tmp_path))
    with pytest.raises(RigFormatError, match="COLMAP model FOV is not supported"):
        load_rig(tmp_path)


def test_colmap_refuses_skew(tmp_path: Path) -> None:
    c = random_rig(1)[0]
    K = c.K.copy(); K[0, 1] = 2.0
    with pytest.raises(RigFormatError, match="no skew"):
        save_rig(Rig((Camera("s", c.width, c.height, K),)), tmp_path / "m", fmt="colmap")


def test_fastsam3d_schema(tmp_path: Path) -> None:
    rig = _no_pose(random_rig(2, seed=9))
    save_rig(rig, tmp_path / "intr", fmt="fastsam3d")
    doc = json.loads((tmp_path / "intr" / "raw_video_1.json").read_text())
    assert set(doc) == {"name", "camera_matrix", "gravity", "width", "height"}
    np.testing.assert_allclose(np.linalg.norm(doc["gravity"]), 1.0)
    one = tmp_path / "single.json"
    one.write_text(json.dumps({"camera_matrix": doc["camera_matrix"], "gravity": [0, 9.81, 0], "width": 848, "height": 480}))
    r1 = load_rig(one)
    assert r1.names == ["single"] and r1.metadata["extrinsics"] == "none"
    np.testing.assert_allclose(r1[0].gravity_cam, [0, 1, 0])
    with pytest.raises(RigFormatError, match="needs a gravity vector per camera"):
        save_rig(random_rig(1, gravity=False), tmp_path / "x", fmt="fastsam3d")
    with pytest.warns(UserWarning, match="holds no distortion or pose"):
        save_rig(random_rig(1), tmp_path / "y", fmt="fastsam3d")


@needs_pose2sim
@pytest.mark.parametrize("fmt", sorted(set(ROUND_TRIPS) - {"fastsam3d"}))
def test_real_pose2sim_file_through_every_format(tmp_path: Path, fmt: str) -> None:
    rig = load_rig(POSE2SIM / "Calib_qualisys.toml")
    sub = ROUND_TRIPS[fmt][0]
    save_rig(rig, tmp_path / sub, fmt=fmt)
    back = load_rig(tmp_path / sub)
    assert_rigs_close(rig, back, 1e-9, names=ROUND_TRIPS[fmt][1])
    X = np.random.default_rng(0).uniform([-1, -1, 0], [1, 1, 2], (50, 3))
    for a, b in zip(rig, back):
        np.testing.assert_allclose(b.project(X), a.project(X), atol=1e-6)


def test_colmap_multi_frame_rig_uses_one_frame(tmp_path: Path) -> None:
    import pycolmap
    from scipy.spatial.transform import Rotation

    rec = pycolmap.Reconstruction()
    cams = [pycolmap.Camera(model="PINHOLE", width=640, height=480, params=[500, 500, 320, 240], camera_id=i) for i in (1, 2)]
    for c in cams:
        rec.add_camera(c)
    rig = pycolmap.Rig(rig_id=1)
    rig.add_ref_sensor(cams[0].sensor_id)
    R_sr = Rotation.from_rotvec([0, 0.3, 0]).as_matrix()
    rig.add_sensor(cams[1].sensor_id, pycolmap.Rigid3d(pycolmap.Rotation3d(R_sr), np.array([-0.5, 0, 0])))
    rec.add_rig(rig)
    image_id = 1
    for f in (1, 2):
        frame = pycolmap.Frame(frame_id=f, rig_id=1,
                               rig_from_world=pycolmap.Rigid3d(pycolmap.Rotation3d(np.eye(3)), np.array([0, 0, float(f)])))
        images = []
        for c in cams:
            img = pycolmap.Image(name=f"cam{c.camera_id}/{f:06d}.jpg", camera_id=c.camera_id, image_id=image_id, frame_id=f)
            frame.add_data_id(img.data_id)
            images.append(img)
            image_id += 1
        rec.add_frame(frame)
        for img in images:
            rec.add_image(img)
        rec.register_frame(f)
    rec.write(str(tmp_path))
    got = load_rig(tmp_path)
    assert got.names == ["cam1", "cam2"] and got.metadata["colmap_frame_id"] == "1"
    np.testing.assert_allclose(got[0].t, [0, 0, 1], atol=1e-12)
    R, t = got.relative_pose(0, 1)                     # = sensor_from_rig of camera 2
    np.testing.assert_allclose(R, R_sr, atol=1e-12)
    np.testing.assert_allclose(t, [-0.5, 0, 0], atol=1e-12)


def test_colmap_sequence_without_shared_frames_warns(tmp_path: Path) -> None:
    import pycolmap

    rec = pycolmap.Reconstruction()
    for cid in (1, 2):
        rec.add_camera_with_trivial_rig(pycolmap.Camera(model="PINHOLE", width=640, height=480,
                                                        params=[500, 500, 320, 240], camera_id=cid))
    for image_id, (cid, z) in enumerate([(1, 1.0), (2, 2.0), (1, 3.0), (2, 4.0)], start=1):
        rec.add_image_with_trivial_frame(pycolmap.Image(name=f"c{cid}/{image_id}.png", camera_id=cid, image_id=image_id),
                                         pycolmap.Rigid3d(pycolmap.Rotation3d(np.eye(3)), np.array([0, 0, z])))
    rec.write(str(tmp_path))
    with pytest.warns(UserWarning, match="no frame holds all cameras"):
        got = load_rig(tmp_path)
    np.testing.assert_allclose([c.t[2] for c in got], [1.0, 2.0])
