"""The stand-in's rest geometry: a closed human-shaped surface on SMPL's rest skeleton, symmetric,
with joints, skinning and shape directions that behave as documented."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh
from scipy.spatial import cKDTree

from fusion_model.skeleton import JOINT_NAMES, MIRROR
from fusion_model.standin import standin_arrays

J = {n: i for i, n in enumerate(JOINT_NAMES)}

# Typical rest joints of SMPL's neutral model (J_regressor @ v_template, metres, y up), rounded;
# an independent target for the stand-in's layout: SMPL poses must rotate about the same places.
SMPL_NEUTRAL_REST = {
    "pelvis": (0.00, -0.22, 0.03), "left_hip": (0.07, -0.31, 0.02), "left_knee": (0.10, -0.68, 0.03),
    "left_ankle": (0.09, -1.09, -0.01), "neck": (0.00, 0.29, -0.02), "head": (0.00, 0.37, 0.04),
    "left_shoulder": (0.17, 0.23, -0.02), "left_elbow": (0.43, 0.21, -0.04), "left_wrist": (0.69, 0.22, -0.05),
}


@pytest.fixture(scope="module")
def standin() -> dict[str, np.ndarray]:
    return standin_arrays()


@pytest.fixture(scope="module")
def mesh(standin) -> trimesh.Trimesh:
    return trimesh.Trimesh(standin["v_template"], standin["f"], process=False)


def _height(v: np.ndarray) -> float:
    return float(v[:, 1].max() - v[:, 1].min())


def test_closed_outward_genus_zero(mesh):
    assert mesh.is_watertight
    assert mesh.is_winding_consistent
    assert mesh.euler_number == 2  # one closed sphere-like surface, no handles
    assert len(mesh.split(only_watertight=False)) == 1
    assert mesh.volume > 0.05  # outward normals; a 1.7 m body displaces ~0.06 m^3
    # No duplicated vertices, no degenerate or sliver triangles.
    assert len(np.unique(np.round(mesh.vertices, 6), axis=0)) == len(mesh.vertices)
    edges = mesh.vertices[mesh.faces] - mesh.vertices[mesh.faces][:, [1, 2, 0]]
    quality = 4 * np.sqrt(3) * mesh.area_faces / (edges**2).sum(axis=(1, 2))
    assert quality.min() > 0.2  # 1 = equilateral


def test_rest_frame_and_height(standin):
    v = standin["v_template"]
    assert 1.65 <= _height(v) <= 1.80
    low = v[v[:, 1] < v[:, 1].min() + 0.02]
    high = v[v[:, 1] > v[:, 1].max() - 0.02]
    assert np.all(np.abs(low[:, 0]) > 0.04) and np.all(low[:, 0] ** 2 < 0.2**2)  # feet, not a midline part
    assert np.all(np.abs(high[:, 0]) < 0.06)  # the top of the head
    assert -1.20 < v[:, 1].min() < -1.12 and 0.45 < v[:, 1].max() < 0.56  # SMPL's vertical placement


def test_joints_match_smpl_rest_layout(standin):
    joints = standin["J_regressor"] @ standin["v_template"]
    for name, xyz in SMPL_NEUTRAL_REST.items():
        np.testing.assert_allclose(joints[J[name]], xyz, atol=0.025, err_msg=name)
        mirror = joints[MIRROR[J[name]]] * [-1, 1, 1]
        np.testing.assert_allclose(mirror, xyz, atol=0.025, err_msg=f"mirror of {name}")


def _winding_numbers(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Generalised winding number of each point (1 inside a closed outward mesh, 0 outside)."""
    a, b, c = (vertices[faces[:, i]][None] - points[:, None] for i in range(3))  # (P, F, 3)
    la, lb, lc = (np.linalg.norm(x, axis=-1) for x in (a, b, c))
    det = np.einsum("pfk,pfk->pf", a, np.cross(b, c))
    den = la * lb * lc + (a * b).sum(-1) * lc + (b * c).sum(-1) * la + (c * a).sum(-1) * lb
    return (2 * np.arctan2(det, den)).sum(axis=1) / (4 * np.pi)  # Van Oosterom & Strackee


def test_regressor_recovers_joints_inside_the_body(standin):
    from fusion_model.standin._anatomy import REST_JOINTS

    joints = standin["J_regressor"] @ standin["v_template"]
    assert np.abs(joints - REST_JOINTS).max() < 0.01
    winding = _winding_numbers(joints, standin["v_template"], standin["f"])
    np.testing.assert_allclose(winding, 1.0, atol=1e-6)  # every joint lies inside the surface
    outside = joints + np.array([0.0, 0.0, 0.5])
    np.testing.assert_allclose(_winding_numbers(outside, standin["v_template"], standin["f"]), 0.0, atol=1e-6)


def test_arms_horizontal_feet_forward(standin):
    v = standin["v_template"]
    joints = standin["J_regressor"] @ v
    for side in ("left", "right"):
        sh, wr, hand = joints[J[f"{side}_shoulder"]], joints[J[f"{side}_wrist"]], joints[J[f"{side}_hand"]]
        assert abs(wr[1] - sh[1]) < 0.03 and abs(hand[1] - sh[1]) < 0.04  # T-pose
        assert abs(wr[0]) > 0.6
        assert np.sign(wr[0]) == (1 if side == "left" else -1)  # left along +x
        ankle = joints[J[f"{side}_ankle"]]
        foot = v[(v[:, 1] < ankle[1]) & (np.abs(v[:, 0] - ankle[0]) < 0.08)]
        assert foot[:, 2].max() - ankle[2] > 0.14  # toes reach well ahead (+z) of the ankle
        assert ankle[2] - foot[:, 2].min() < 0.09  # the heel only a little behind
    nose = v[np.argmax(v[:, 2] * (v[:, 1] > 0.3))]  # the front of the head faces +z
    assert abs(nose[0]) < 0.02 and nose[2] > 0.12


def test_mirror_symmetry(standin):
    v, w, sd, reg = standin["v_template"], standin["weights"], standin["shapedirs"], standin["J_regressor"]
    dist, mirror = cKDTree(v).query(v * [-1, 1, 1])
    assert dist.max() < 1e-3
    assert len(np.unique(mirror)) == len(v)  # a one-to-one mirror map
    np.testing.assert_allclose(w[mirror][:, list(MIRROR)], w, atol=1e-6)
    np.testing.assert_allclose(sd[mirror] * np.array([-1, 1, 1])[None, :, None], sd, atol=1e-6)
    np.testing.assert_allclose(reg[list(MIRROR)][:, mirror], reg, atol=1e-6)


def test_weights_are_smooth_and_local(standin, mesh):
    w = standin["weights"]
    e = mesh.edges_unique
    assert np.abs(w[e[:, 0]] - w[e[:, 1]]).max() < 0.35  # no seams between neighbouring vertices
    v = standin["v_template"]
    joints = standin["J_regressor"] @ v
    # Each vertex's dominant joint is the one whose bone it sits on.
    dominant = w.argmax(axis=1)

    def owned(name: str) -> np.ndarray:
        own = v[dominant == J[name]]
        assert len(own) > 20, name
        return own

    knee, ankle, hip = joints[J["left_knee"]], joints[J["left_ankle"]], joints[J["right_hip"]]
    shin = owned("left_knee")
    assert shin[:, 1].min() > ankle[1] - 0.05 and shin[:, 1].max() < knee[1] + 0.08 and shin[:, 0].min() > 0
    thigh = owned("right_hip")
    assert thigh[:, 1].min() > joints[J["right_knee"], 1] - 0.08 and thigh[:, 1].max() < hip[1] + 0.1
    assert thigh[:, 0].max() < 0.0
    forearm = owned("left_elbow")
    assert forearm[:, 0].min() > joints[J["left_elbow"], 0] - 0.06
    assert forearm[:, 0].max() < joints[J["left_wrist"], 0] + 0.06
    assert owned("left_hand")[:, 0].min() > joints[J["left_wrist"], 0]
    assert owned("head")[:, 1].min() > joints[J["neck"], 1]


def test_shape_directions_mean_what_they_say(standin):
    v, sd, reg = standin["v_template"], standin["shapedirs"], standin["J_regressor"]

    def shaped(k: int, beta: float) -> tuple[np.ndarray, np.ndarray]:
        vb = v + beta * sd[:, :, k]
        return vb, reg @ vb

    # stature: betas -3..3 span roughly 1.50..1.95 m
    assert _height(shaped(0, -3.0)[0]) < 1.52
    assert _height(shaped(0, 3.0)[0]) > 1.88
    vol = lambda vb: trimesh.Trimesh(vb, standin["f"], process=False).volume  # noqa: E731
    assert vol(shaped(1, 2.0)[0]) > 1.25 * vol(v)  # girth
    assert vol(shaped(1, -2.0)[0]) < 0.8 * vol(v)
    _, j_leg = shaped(2, 1.0)
    rest = reg @ v
    leg = lambda j, s: np.linalg.norm(j[J[f"{s}_hip"]] - j[J[f"{s}_ankle"]])  # noqa: E731
    assert leg(j_leg, "left") - leg(rest, "left") > 0.03
    arm = lambda j: j[J["left_wrist"], 0] - j[J["left_shoulder"], 0]  # noqa: E731
    assert arm(shaped(3, 1.0)[1]) - arm(rest) > 0.01
    width = lambda j, n: j[J[f"left_{n}"], 0] - j[J[f"right_{n}"], 0]  # noqa: E731
    assert width(shaped(4, 1.0)[1], "shoulder") - width(rest, "shoulder") > 0.01
    assert width(shaped(5, 1.0)[1], "hip") - width(rest, "hip") > 0.005
    torso = lambda j: j[J["neck"], 1] - j[J["pelvis"], 1]  # noqa: E731
    assert torso(shaped(6, 1.0)[1]) - torso(rest) > 0.012
    head_top = lambda vb: vb[:, 1].max() - (reg @ vb)[J["head"], 1]  # noqa: E731
    assert head_top(shaped(7, 1.0)[0]) > 1.04 * head_top(v)
    v8 = shaped(8, 2.0)[0]
    assert vol(v8) > 1.1 * vol(v)
    trunk = np.abs(v[:, 0]) < 0.1  # limb thickness leaves the trunk's middle alone
    trunk &= (v[:, 1] > -0.2) & (v[:, 1] < 0.15)
    assert np.abs(v8[trunk] - v[trunk]).max() < 0.01
    neck = lambda j: j[J["head"], 1] - j[J["neck"], 1]  # noqa: E731
    assert neck(shaped(9, 1.0)[1]) - neck(rest) > 0.005
    # Every direction is a distinct displacement field.
    flat = sd.reshape(-1, sd.shape[2])
    assert np.linalg.matrix_rank(flat) == sd.shape[2]


def test_extreme_shapes_stay_closed_and_sane(standin):
    v, sd, f = standin["v_template"], standin["shapedirs"], standin["f"]

    def normals(x: np.ndarray) -> np.ndarray:
        n = np.cross(x[f[:, 1]] - x[f[:, 0]], x[f[:, 2]] - x[f[:, 0]])
        return n / np.linalg.norm(n, axis=1, keepdims=True)

    rest = normals(v)
    for k in range(sd.shape[2]):
        for beta in (-3.0, 3.0):
            vb = v + beta * sd[:, :, k]
            m = trimesh.Trimesh(vb, f, process=False)
            assert m.volume > 0.03, (k, beta)
            assert m.area_faces.min() > 1e-7, (k, beta)
            assert 1.40 < _height(vb) < 2.0, (k, beta)
            # No folds: no triangle turns by more than 60 degrees from its rest orientation.
            assert (normals(vb) * rest).sum(axis=1).min() > 0.5, (k, beta)
