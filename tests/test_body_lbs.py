"""LBS / FK of fusion_model.body against smplx (a second implementation) and closed-form cases."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import torch

import fusion_model.body.lbs as lbs_module
from fusion_model.body import BodyModel
from fusion_model.body.lbs import KinematicTree, forward_kinematics, lbs
from fusion_model.body.synthetic import random_body_arrays
from fusion_model.rotations import axis_angle_to_matrix, matrix_to_rot6d
from fusion_model.skeleton import PARENTS

smplx_lbs = pytest.importorskip("smplx.lbs")


def _tensors(arrays, dtype):
    t = lambda a: torch.as_tensor(np.ascontiguousarray(a), dtype=dtype)  # noqa: E731
    V = arrays.num_vertices
    return dict(
        v_template=t(arrays.v_template),
        shapedirs=t(arrays.shapedirs),
        posedirs=t(arrays.posedirs),
        posedirs_smplx=t(arrays.posedirs.reshape(V * 3, 207).T),
        J_regressor=t(arrays.J_regressor),
        weights=t(arrays.weights),
    )


def _pose(B, dtype, seed=0, scale=0.6):
    g = torch.Generator().manual_seed(seed)
    aa = torch.randn(B, 24, 3, generator=g, dtype=dtype) * scale
    betas = torch.randn(B, 10, generator=g, dtype=dtype)
    transl = torch.randn(B, 3, generator=g, dtype=dtype)
    return aa, betas, transl


@pytest.fixture(scope="module")
def arrays():
    return random_body_arrays(num_vertices=6890, seed=1)


@pytest.fixture(scope="module")
def small():
    return random_body_arrays(num_vertices=400, num_faces=500, seed=2)


@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-10), (torch.float32, 1e-5)])
@pytest.mark.parametrize("correctives", [True, False])
def test_lbs_equals_smplx_lbs(arrays, dtype, tol, correctives):
    T = _tensors(arrays, dtype)
    aa, betas, _ = _pose(5, dtype)
    R = axis_angle_to_matrix(aa)
    posedirs = T["posedirs_smplx"] if correctives else torch.zeros_like(T["posedirs_smplx"])
    v_ref, j_ref = smplx_lbs.lbs(
        betas, R, T["v_template"], T["shapedirs"], posedirs, T["J_regressor"],
        torch.tensor(PARENTS), T["weights"], pose2rot=False,
    )
    v, j = lbs(
        betas, R, T["v_template"], T["shapedirs"], T["posedirs"], T["J_regressor"], PARENTS, T["weights"],
        pose_correctives=correctives,
    )
    assert (v - v_ref).abs().max() < tol
    assert (j - j_ref).abs().max() < tol


def _sparse_arrays(zero_features: bool):
    a = random_body_arrays(num_vertices=6890, seed=5, pose_corrective_density=0.05)
    if zero_features:  # some features without any corrective: dropped from the product
        posedirs = a.posedirs.copy()
        posedirs[:, :, 40:90] = 0
        a = dataclasses.replace(a, posedirs=posedirs)
    return a


# smplx's batch_rodrigues adds 1e-8 to the axis-angle norm: about 1e-8 m apart in float64.
@pytest.mark.parametrize("dtype,tol", [(torch.float64, 1e-7), (torch.float32, 1e-5)])
@pytest.mark.parametrize("posedirs", ["dense", "sparse", "sparse_with_zero_features"])
def test_model_equals_smplx_lbs_plus_translation(arrays, dtype, tol, posedirs):
    if posedirs != "dense":
        arrays = _sparse_arrays(zero_features=posedirs == "sparse_with_zero_features")
    model = BodyModel(arrays, dtype=dtype)
    assert model._pose_sparse == (posedirs != "dense")
    assert model._pose_rows == (157 if posedirs == "sparse_with_zero_features" else 207)
    T = _tensors(arrays, dtype)
    aa, betas, transl = _pose(4, dtype, seed=3)
    v_ref, j_ref = smplx_lbs.lbs(
        betas, aa.reshape(4, 72), T["v_template"], T["shapedirs"], T["posedirs_smplx"], T["J_regressor"],
        torch.tensor(PARENTS), T["weights"], pose2rot=True,
    )
    out = model(aa[:, 0], aa[:, 1:], betas, transl, rotation="axis_angle")
    assert (out.vertices - (v_ref + transl[:, None])).abs().max() < tol
    assert (out.joints - (j_ref + transl[:, None])).abs().max() < tol
    joints_only = model.joints(aa[:, 0], aa[:, 1:], betas, transl, rotation="axis_angle")
    assert torch.equal(joints_only, out.joints)


def test_model_equals_smplx_body_model(arrays):
    """End to end against smplx's own SMPL module built from the same arrays."""
    smplx = pytest.importorskip("smplx")
    from smplx.utils import Struct

    a = arrays
    struct = Struct(
        v_template=a.v_template, f=a.faces, J_regressor=a.J_regressor, weights=a.weights,
        shapedirs=a.shapedirs, posedirs=a.posedirs, kintree_table=np.stack([np.array(PARENTS), np.arange(24)]),
    )
    ref = smplx.SMPL(model_path="", data_struct=struct, num_betas=10, dtype=torch.float64)
    model = BodyModel(a, dtype=torch.float64)
    aa, betas, transl = _pose(3, torch.float64, seed=4)
    r = ref(global_orient=aa[:, 0], body_pose=aa[:, 1:].reshape(3, 69), betas=betas, transl=transl)
    out = model(aa[:, 0], aa[:, 1:], betas, transl, rotation="axis_angle")
    assert (out.vertices - r.vertices).abs().max() < 1e-7
    assert (out.joints - r.joints[:, :24]).abs().max() < 1e-7
    np.testing.assert_array_equal(model.faces, ref.faces.astype(np.int64))


# SMPL's tree, and one whose levels are not in id order (exercises the reordering).
@pytest.mark.parametrize("parents", [PARENTS, (-1, 2, 0, 1, 0, 4, 2, 4)])
def test_forward_kinematics_matches_sequential_chain(parents):
    """Level-by-level FK equals the plain parent-before-child chain written out here."""
    J = len(parents)
    g = torch.Generator().manual_seed(5)
    R = axis_angle_to_matrix(torch.randn(2, J, 3, generator=g, dtype=torch.float64))
    rest = torch.randn(2, J, 3, generator=g, dtype=torch.float64)
    A, posed = forward_kinematics(R, rest, parents)
    for b in range(2):
        G: dict[int, torch.Tensor] = {}

        def world(i):
            if i not in G:
                p = parents[i]
                local = torch.eye(4, dtype=torch.float64)
                local[:3, :3] = R[b, i]
                local[:3, 3] = rest[b, i] - (rest[b, p] if p >= 0 else 0)
                G[i] = local if p < 0 else world(p) @ local
            return G[i]

        for i in range(J):
            Gi = world(i)
            torch.testing.assert_close(posed[b, i], Gi[:3, 3], rtol=0, atol=1e-12)
            torch.testing.assert_close(A[b, i, :, :3], Gi[:3, :3], rtol=0, atol=1e-12)
            torch.testing.assert_close(A[b, i, :, 3], Gi[:3, 3] - Gi[:3, :3] @ rest[b, i], rtol=0, atol=1e-12)


def test_kinematic_tree_rejects_bad_parents():
    with pytest.raises(ValueError, match="only root"):
        KinematicTree.from_parents((-1, -1, 0))
    with pytest.raises(ValueError, match="do not reach the root"):
        KinematicTree.from_parents((-1, 2, 1))


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_rest_pose_is_exactly_the_template(small, dtype):
    model = BodyModel(small, dtype=dtype)
    eye = torch.eye(3, dtype=dtype)
    out = model(eye.expand(2, 3, 3), eye.expand(2, 23, 3, 3), torch.zeros(2, 10, dtype=dtype), torch.zeros(2, 3, dtype=dtype))
    assert torch.equal(out.vertices, model.v_template.expand(2, -1, -1))
    rest_joints = torch.as_tensor(small.J_regressor @ small.v_template, dtype=dtype)
    torch.testing.assert_close(out.joints, rest_joints.expand(2, -1, -1), rtol=0, atol=1e-6 if dtype == torch.float32 else 1e-12)


def _descendants(j):
    out = {j}
    for i, p in enumerate(PARENTS):
        if p in out:
            out.add(i)
    return out


@pytest.mark.parametrize("joint", [4, 9, 13, 18])
def test_rotating_a_joint_moves_only_what_it_skins(small, joint):
    model = BodyModel(small, dtype=torch.float64)
    g = torch.Generator().manual_seed(joint)
    aa = torch.randn(1, 24, 3, generator=g, dtype=torch.float64) * 0.4
    betas = torch.randn(1, 10, generator=g, dtype=torch.float64)
    before = model(aa[:, 0], aa[:, 1:], betas, rotation="axis_angle", pose_correctives=False).vertices[0]
    aa2 = aa.clone()
    aa2[0, joint] += torch.tensor([0.5, -0.3, 0.2], dtype=torch.float64)
    after = model(aa2[:, 0], aa2[:, 1:], betas, rotation="axis_angle", pose_correctives=False).vertices[0]
    skinned = torch.as_tensor(small.weights[:, sorted(_descendants(joint))].sum(axis=1) > 0)
    assert skinned.any() and (~skinned).any()
    assert torch.equal(after[~skinned], before[~skinned])
    assert ((after[skinned] - before[skinned]).norm(dim=1) > 1e-9).all()


def test_rotation_formats_agree(small):
    model = BodyModel(small, dtype=torch.float64)
    aa, betas, transl = _pose(3, torch.float64, seed=6)
    R = axis_angle_to_matrix(aa)
    by_matrix = model(R[:, 0], R[:, 1:], betas, transl)
    by_aa = model(aa[:, 0], aa[:, 1:], betas, transl, rotation="axis_angle")
    by_aa_flat = model(aa[:, 0], aa[:, 1:].reshape(3, 69), betas, transl, rotation="axis_angle")
    r6 = matrix_to_rot6d(R) * 1.7  # Gram-Schmidt ignores the scale
    by_6d = model(r6[:, 0], r6[:, 1:], betas, transl, rotation="rot6d")
    for other in (by_aa, by_aa_flat, by_6d):
        torch.testing.assert_close(other.vertices, by_matrix.vertices, rtol=0, atol=1e-12)
        torch.testing.assert_close(other.joints, by_matrix.joints, rtol=0, atol=1e-12)


def test_21_body_joints_keep_hands_at_identity(small):
    model = BodyModel(small, dtype=torch.float64)
    aa, betas, _ = _pose(2, torch.float64, seed=7)
    aa[:, 22:] = 0
    full = model(aa[:, 0], aa[:, 1:], betas, rotation="axis_angle")
    body = model(aa[:, 0], aa[:, 1:22], betas, rotation="axis_angle")
    torch.testing.assert_close(body.vertices, full.vertices, rtol=0, atol=0)
    R = axis_angle_to_matrix(aa)
    body_m = model(R[:, 0], R[:, 1:22], betas)
    torch.testing.assert_close(body_m.joints, full.joints, rtol=0, atol=1e-12)


def test_fewer_betas_are_zero_padded_and_shared_betas_broadcast(small):
    model = BodyModel(small, dtype=torch.float64)
    aa, betas, _ = _pose(3, torch.float64, seed=8)
    padded = betas.clone()
    padded[:, 4:] = 0
    a = model(aa[:, 0], aa[:, 1:], betas[:, :4], rotation="axis_angle")
    b = model(aa[:, 0], aa[:, 1:], padded, rotation="axis_angle")
    torch.testing.assert_close(a.vertices, b.vertices, rtol=0, atol=1e-12)
    shared = model(aa[:, 0], aa[:, 1:], betas[0], rotation="axis_angle")
    each = model(aa[:, 0], aa[:, 1:], betas[0].expand(3, -1), rotation="axis_angle")
    torch.testing.assert_close(shared.vertices, each.vertices, rtol=0, atol=0)
    none = model(aa[:, 0], aa[:, 1:], None, rotation="axis_angle")
    zero = model(aa[:, 0], aa[:, 1:], torch.zeros(3, 10, dtype=torch.float64), rotation="axis_angle")
    torch.testing.assert_close(none.vertices, zero.vertices, rtol=0, atol=1e-12)


def test_leading_batch_shape_and_batch_independence(small):
    model = BodyModel(small, dtype=torch.float64)
    aa, betas, transl = _pose(6, torch.float64, seed=9)
    flat = model(aa[:, 0], aa[:, 1:], betas, transl, rotation="axis_angle")
    grid = model(aa[:, 0].reshape(2, 3, 3), aa[:, 1:].reshape(2, 3, 23, 3), betas.reshape(2, 3, 10),
                 transl.reshape(2, 3, 3), rotation="axis_angle")
    assert grid.vertices.shape == (2, 3, small.num_vertices, 3) and grid.joints.shape == (2, 3, 24, 3)
    torch.testing.assert_close(grid.vertices.reshape(6, -1, 3), flat.vertices, rtol=0, atol=0)
    one = model(aa[4:5, 0], aa[4:5, 1:], betas[4:5], transl[4:5], rotation="axis_angle")
    torch.testing.assert_close(one.vertices[0], flat.vertices[4], rtol=0, atol=1e-12)


@pytest.mark.parametrize("density", [1.0, 0.1])
def test_gradients_flow_and_match_finite_differences(density):
    tiny = random_body_arrays(num_vertices=30, num_faces=10, num_betas=3, seed=10, pose_corrective_density=density)
    model = BodyModel(tiny, dtype=torch.float64)
    assert model._pose_sparse == (density < 1)
    aa, betas, transl = _pose(1, torch.float64, seed=11)
    inputs = (aa[:, 0].clone().requires_grad_(), aa[:, 1:].clone().requires_grad_(),
              betas[:, :3].clone().requires_grad_(), transl.clone().requires_grad_())

    def f(go, bp, be, tr):
        out = model(go, bp, be, tr, rotation="axis_angle")
        return out.vertices, out.joints

    assert torch.autograd.gradcheck(f, inputs, fast_mode=True)
    r6 = torch.randn(2, 24, 6, dtype=torch.float64, requires_grad=True)
    model(r6[:, 0], r6[:, 1:], rotation="rot6d").vertices.square().sum().backward()
    assert r6.grad is not None and torch.isfinite(r6.grad).all() and r6.grad.abs().sum() > 0


def test_float32_and_float64_models_agree_and_to_casts(small):
    m32 = BodyModel(small)
    m64 = BodyModel(small, dtype=torch.float64)
    aa, betas, transl = _pose(2, torch.float64, seed=12)
    out64 = m64(aa[:, 0], aa[:, 1:], betas, transl, rotation="axis_angle")
    out32 = m32(aa[:, 0].float(), aa[:, 1:].float(), betas.float(), transl.float(), rotation="axis_angle")
    torch.testing.assert_close(out32.vertices.double(), out64.vertices, rtol=0, atol=1e-5)
    cast = BodyModel(small).to(torch.float64)
    assert cast.dtype == torch.float64
    torch.testing.assert_close(cast(aa[:, 0], aa[:, 1:], betas, transl, rotation="axis_angle").vertices,
                               out64.vertices, rtol=0, atol=1e-6)
    assert m32.state_dict() == {}  # buffers are the model file's, not checkpoint state


def test_bad_inputs_name_the_argument(small):
    model = BodyModel(small)
    go, bp = torch.zeros(2, 3), torch.zeros(2, 23, 3)
    with pytest.raises(ValueError, match="body_pose"):
        model(go, torch.zeros(2, 22, 3), rotation="axis_angle")
    with pytest.raises(ValueError, match="global_orient"):
        model(go, bp)  # axis-angle given as matrices
    with pytest.raises(ValueError, match="betas"):
        model(go, bp, torch.zeros(2, 11), rotation="axis_angle")
    with pytest.raises(ValueError, match="transl"):
        model(go, bp, None, torch.zeros(3, 3), rotation="axis_angle")
    with pytest.raises(ValueError, match="dtype"):
        model(go.double(), bp.double(), rotation="axis_angle")
    with pytest.raises(ValueError, match="rotation"):
        model(go, bp, rotation="quat")


@pytest.mark.parametrize("sparse", [False, True])
def test_chunked_skinning_equals_one_chunk(monkeypatch, sparse):
    arrays = random_body_arrays(num_vertices=400, num_faces=500, seed=13,
                                pose_corrective_density=0.05 if sparse else 1.0)
    model = BodyModel(arrays, dtype=torch.float64)
    aa, betas, transl = _pose(5, torch.float64, seed=14)
    whole = model(aa[:, 0], aa[:, 1:], betas, transl, rotation="axis_angle").vertices
    monkeypatch.setattr(lbs_module, "_CHUNK_BYTES", 1)  # one body per chunk
    with torch.no_grad():
        chunked = model(aa[:, 0], aa[:, 1:], betas, transl, rotation="axis_angle").vertices
    torch.testing.assert_close(chunked, whole, rtol=0, atol=1e-12)
    pose = aa.clone().requires_grad_()
    tracked = model(pose[:, 0], pose[:, 1:], betas, transl, rotation="axis_angle").vertices
    torch.testing.assert_close(tracked.detach(), whole, rtol=0, atol=1e-12)
    tracked.sum().backward()
    assert pose.grad is not None and pose.grad.abs().sum() > 0
