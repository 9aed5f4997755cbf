"""Rig files: mvfuse's own TOML format, format detection and the io entry points."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from calib import Camera, Rig
from calib.formats import RigFormatError
from calib.io import detect_format, get_format, list_formats, load_rig, save_rig


def random_rig(n: int = 3, seed: int = 0, *, dist_size: int = 5, fisheye: bool = False,
               gravity: bool = True) -> Rig:
    """Cameras on a ring 3-4 m from the origin, looking at it, with random intrinsics."""
    rng = np.random.default_rng(seed)
    cams = []
    for i in range(n):
        ang = 2 * np.pi * i / n + rng.uniform(-0.3, 0.3)
        centre = np.array([3.5 * np.cos(ang), 3.5 * np.sin(ang), rng.uniform(1.0, 2.0)])
        z = -centre / np.linalg.norm(centre)            # optical axis towards the origin
        x = np.cross(z, [0.0, 0.0, 1.0]); x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R_world_from_cam = np.stack([x, y, z], axis=1)
        R_world_from_cam = R_world_from_cam @ Rotation.from_rotvec(rng.normal(0, 0.05, 3)).as_matrix()
        R = R_world_from_cam.T
        w, h = (1280, 720) if i % 2 else (1088, 1920)
        f = rng.uniform(600, 1700)
        K = np.array([[f, 0, w / 2 + rng.uniform(-20, 20)], [0, f * rng.uniform(0.99, 1.01), h / 2 + rng.uniform(-20, 20)], [0, 0, 1]])
        if fisheye:
            dist = rng.normal(0, 0.02, 4)
        else:
            dist = np.concatenate([rng.normal(0, 0.05, 2), rng.normal(0, 0.001, 2), rng.normal(0, 0.01, 4)])[:dist_size]
        g = R @ np.array([0.0, 0.0, -1.0]) if gravity else None
        cams.append(Camera(f"cam{i}", w, h, K, dist, R, -R @ centre, "fisheye" if fisheye else "pinhole",
                           serial=f"SN{1000 + i}" if i % 2 == 0 else None, gravity_cam=g))
    return Rig(tuple(cams), "floor", {"note": "synthetic"})


def assert_rigs_close(a: Rig, b: Rig, tol: float = 1e-9, *, names: bool = True, gravity: bool = True) -> None:
    assert len(a) == len(b)
    for ca, cb in zip(a, b):
        if names:
            assert ca.name == cb.name
        assert (ca.width, ca.height, ca.model) == (cb.width, cb.height, cb.model)
        np.testing.assert_allclose(cb.K, ca.K, rtol=tol, atol=tol)
        n = max(ca.dist.size, cb.dist.size)
        np.testing.assert_allclose(np.pad(cb.dist, (0, n - cb.dist.size)), np.pad(ca.dist, (0, n - ca.dist.size)), atol=tol)
        np.testing.assert_allclose(cb.R, ca.R, atol=tol)
        np.testing.assert_allclose(cb.t, ca.t, atol=tol)
        if gravity and ca.gravity_cam is not None:
            np.testing.assert_allclose(cb.gravity_cam, ca.gravity_cam, atol=tol)


def test_own_toml_round_trip_is_bit_exact(tmp_path: Path) -> None:
    rig = random_rig(4, seed=3)
    p1, p2 = tmp_path / "a.toml", tmp_path / "b.toml"
    assert save_rig(rig, p1).name == "mvfuse"
    back = load_rig(p1)
    save_rig(back, p2)
    assert p1.read_bytes() == p2.read_bytes()
    assert back.world_origin == "floor" and back.metadata == rig.metadata
    for ca, cb in zip(rig, back):
        assert ca.name == cb.name and ca.serial == cb.serial
        for k in ("K", "dist", "R", "t", "gravity_cam"):
            assert np.array_equal(getattr(ca, k), getattr(cb, k)), k


def test_own_toml_fisheye_and_no_gravity(tmp_path: Path) -> None:
    rig = random_rig(2, seed=1, fisheye=True, gravity=False)
    save_rig(rig, tmp_path / "r.toml")
    back = load_rig(tmp_path / "r.toml")
    assert [c.model for c in back] == ["fisheye", "fisheye"]
    assert all(c.gravity_cam is None for c in back)
    assert_rigs_close(rig, back, 0.0)


def test_own_toml_is_versioned_and_documented_keys(tmp_path: Path) -> None:
    import tomllib
    save_rig(random_rig(1), tmp_path / "r.toml")
    doc = tomllib.loads((tmp_path / "r.toml").read_text())
    assert doc["format"] == "mvfuse-rig" and doc["version"] == 1
    assert set(doc["cameras"][0]) >= {"name", "size", "K", "dist", "model", "R", "t"}


@pytest.mark.parametrize("edit, message", [
    (lambda s: s.replace('version = 1', 'version = 7'), "unsupported 'version' 7"),
    (lambda s: s.replace('format = "mvfuse-rig"', 'format = "other"'), "'format' must be"),
    (lambda s: s.replace('name = "cam0"', 'name = "cam1"'), "unique"),
    (lambda s: s.replace("[[cameras]]\nname", "[[cameras]]\nnom", 1), "missing key 'name'"),
])
def test_own_toml_errors_name_file_and_key(tmp_path: Path, edit, message: str) -> None:
    p = tmp_path / "r.toml"
    save_rig(random_rig(2), p)
    p.write_text(edit(p.read_text()))
    with pytest.raises(RigFormatError, match=message) as info:
        load_rig(p, fmt="mvfuse")
    assert str(p) in str(info.value)


def test_own_toml_bad_camera_values_name_camera_and_field(tmp_path: Path) -> None:
    import tomli_w, tomllib
    p = tmp_path / "r.toml"
    save_rig(random_rig(2), p)
    doc = tomllib.loads(p.read_text())
    doc["cameras"][1]["K"][0][0] = -5.0
    p.write_text(tomli_w.dumps(doc))
    with pytest.raises(ValueError, match=r"camera 'cam1' K: focal lengths must be positive"):
        load_rig(p)


def test_detection_and_errors(tmp_path: Path) -> None:
    p = tmp_path / "r.toml"
    save_rig(random_rig(1), p)
    assert detect_format(p).name == "mvfuse"
    with pytest.raises(FileNotFoundError, match="missing.toml"):
        load_rig(tmp_path / "missing.toml")
    (tmp_path / "junk.toml").write_text("a = 1\n")
    with pytest.raises(RigFormatError, match="not a recognised rig file"):
        load_rig(tmp_path / "junk.toml")
    with pytest.raises(RigFormatError, match="unknown rig format 'nope'"):
        get_format("nope")
    with pytest.raises(RigFormatError, match="cannot tell the rig format"):
        save_rig(random_rig(1), tmp_path / "rig.xyz")
    assert "mvfuse" in [f.name for f in list_formats()]
