"""``BodyModel``: a stateless torch module around :mod:`fusion_model.body.lbs`."""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.sparse
import torch
from torch import nn

from fusion_model.body.arrays import NUM_POSE_BASIS, BodyArrays
from fusion_model.body.fingerprint import body_fingerprint
from fusion_model.body.lbs import KinematicTree, _constants, _rigid_transforms, _skin
from fusion_model.rotations import axis_angle_to_matrix, rot6d_to_matrix
from fusion_model.skeleton import NUM_BODY_JOINTS, NUM_JOINTS

__all__ = ["BodyModel", "BodyOutput", "Rotation"]

Rotation = Literal["matrix", "axis_angle", "rot6d"]
_ROT_SIZE = {"axis_angle": 3, "rot6d": 6}
_SPARSE_DENSITY = 0.2
"""Pose correctives with at most this share of non-zeros are multiplied as a sparse matrix."""


@dataclass(frozen=True)
class BodyOutput:
    """A posed body. Frame: the model's canonical frame rotated by ``global_orient`` (world
    frame when ``global_orient`` is world-from-body, see docs/conventions.md), plus ``transl``.

    Attributes:
        vertices: ``[*, V, 3]`` metres, or ``None`` when not asked for.
        joints: ``[*, 24, 3]`` metres, SMPL's joint order.
    """

    vertices: torch.Tensor | None  # [*, V, 3]
    joints: torch.Tensor  # [*, 24, 3]


class BodyModel(nn.Module):
    """An SMPL-format body model: pose and shape in, vertices and joints out.

    Holds only the model's arrays as buffers (not saved in ``state_dict``; a
    checkpoint records :attr:`fingerprint` instead) and no pose or shape.
    Build it with :func:`fusion_model.load_body_model`. Move or cast it with
    ``.to(device)`` / ``.to(torch.float64)``; inputs must share its dtype.

    Attributes:
        faces: ``[F, 3]`` int64 numpy array of vertex indices.
        num_vertices, num_betas: ``V`` and the number of shape directions ``S``.
        parents: the 24 parent ids (-1 for the root).
        kind: ``"smpl"`` (a ``.pkl``), ``"mvfuse-standin"``, ``"npz"`` (or ``"random"``, see
            :mod:`fusion_model.body.synthetic`).
        fingerprint: 16 hex digits identifying the arrays (see :func:`body_fingerprint`).
        source, description: where the model came from, and its stored description.
        v_template: buffer ``[V, 3]``, rest vertices, metres.
        J_regressor: buffer ``[24, V]``, dense; rest joints are ``J_regressor @ vertices``.
        weights: ``[V, 24]`` skinning weights.
    """

    v_template: torch.Tensor
    J_regressor: torch.Tensor

    def __init__(
        self, arrays: BodyArrays, *, dtype: torch.dtype = torch.float32, device: torch.device | str | None = None
    ) -> None:
        super().__init__()
        if dtype not in (torch.float32, torch.float64):
            raise ValueError(f"dtype: expected torch.float32 or torch.float64, got {dtype}")
        self.faces: np.ndarray = arrays.faces
        self.num_vertices = arrays.num_vertices
        self.num_betas = arrays.num_betas
        self.parents = arrays.parents
        self.kind = arrays.kind
        self.source = arrays.source
        self.description = arrays.description
        self.fingerprint = body_fingerprint(arrays)
        self._tree = KinematicTree.from_parents(arrays.parents)

        V, S = self.num_vertices, self.num_betas
        # Precomputed in float64, then cast: rest joints are linear in betas, so
        # J_regressor is applied once here and never to V vertices per call.
        J_template = arrays.J_regressor @ arrays.v_template  # [24, 3]
        J_dirs = np.einsum("jv,vks->sjk", arrays.J_regressor, arrays.shapedirs)  # [S, 24, 3]
        # Homogeneous rest joints: 4th coordinate 1 in the template, 0 in the directions.
        Jh_template = np.concatenate([J_template, np.ones((NUM_JOINTS, 1))], axis=1)
        Jh_dirs = np.concatenate([J_dirs, np.zeros((S, NUM_JOINTS, 1))], axis=2)
        # Blend matrices with columns coordinate-major (x of all vertices, then y,
        # then z; see lbs._skin): S shape directions, then the pose correctives
        # negated because the pose feature used is I - R. Features whose
        # correctives are all exactly zero are dropped.
        def coordinate_major(rows: np.ndarray) -> np.ndarray:
            return rows.reshape(-1, V, 3).transpose(0, 2, 1).reshape(-1, 3 * V)

        shape_rows = coordinate_major(arrays.shapedirs.reshape(V * 3, S).T)
        posedirs = arrays.posedirs.reshape(V * 3, NUM_POSE_BASIS).T
        pose_index = np.flatnonzero(np.any(posedirs != 0, axis=1))
        pose_rows = coordinate_major(-posedirs[pose_index])
        self._pose_rows = len(pose_index)
        # Mostly-zero correctives (the stand-in's) go through a CSR product that
        # skips the exact zeros: same sums, a fraction of the memory traffic.
        self._pose_sparse = 0 < pose_rows.size and np.count_nonzero(pose_rows) <= _SPARSE_DENSITY * pose_rows.size

        tiny = torch.finfo(dtype).tiny

        def buffer(name: str, value: np.ndarray, type_: torch.dtype = dtype) -> None:
            tensor = torch.as_tensor(np.ascontiguousarray(value), dtype=type_)
            if tensor.is_floating_point():
                # Flush subnormals (|x| < 1.2e-38 in float32) to zero: they slow
                # every product they enter several-fold and are 0 to any precision.
                tensor = tensor.masked_fill(tensor.abs() < tiny, 0.0)
            self.register_buffer(name, tensor, persistent=False)

        buffer("v_template", arrays.v_template)
        buffer("J_regressor", arrays.J_regressor)
        buffer("_v_template_t", arrays.v_template.T.reshape(3 * V))
        buffer("_weights_t", arrays.weights.T)  # [24, V]
        buffer("_pose_index", pose_index, torch.long)
        if self._pose_sparse:
            buffer("_blend", shape_rows)  # [S, 3V]
            # CSR pieces of the [3V, rows] correctives as plain buffers: .to() casts
            # them and deepcopy works, which a sparse buffer would not allow.
            csr = scipy.sparse.csr_matrix(pose_rows.T)
            buffer("_pose_crow", csr.indptr, torch.long)
            buffer("_pose_col", csr.indices, torch.long)
            buffer("_pose_values", csr.data)
            with warnings.catch_warnings():  # torch says once per process that CSR is "beta"
                warnings.simplefilter("ignore", UserWarning)
                self._pose_csr()
        else:
            buffer("_blend", np.concatenate([shape_rows, pose_rows]))  # [S + pose rows, 3V]
        buffer("_Jh_template", Jh_template.reshape(NUM_JOINTS * 4))
        buffer("_Jh_dirs", Jh_dirs.reshape(S, NUM_JOINTS * 4))
        if device is not None:
            self.to(device)

    def _pose_csr(self) -> torch.Tensor:
        """The sparse ``[3V, pose rows]`` pose correctives (built per call from the plain buffers)."""
        size = (3 * self.num_vertices, self._pose_rows)
        return torch.sparse_csr_tensor(self._pose_crow, self._pose_col, self._pose_values, size, check_invariants=False)

    @property
    def dtype(self) -> torch.dtype:
        return self.v_template.dtype

    @property
    def weights(self) -> torch.Tensor:
        """``[V, 24]`` skinning weights (a view of the ``[24, V]`` buffer skinning uses)."""
        return self._weights_t.T

    def extra_repr(self) -> str:
        return f"kind={self.kind!r}, num_vertices={self.num_vertices}, num_betas={self.num_betas}, fingerprint={self.fingerprint!r}"

    # ------------------------------------------------------------------ inputs

    def _check_dtype(self, x: torch.Tensor, name: str) -> None:
        if x.dtype != self.v_template.dtype:
            raise ValueError(
                f"{name}: dtype {x.dtype} differs from the body model's {self.v_template.dtype}; "
                f"cast the input or the model (model.to({x.dtype}))"
            )

    def _rotations(self, global_orient: torch.Tensor, body_pose: torch.Tensor, rotation: str) -> torch.Tensor:
        """``[*, 24, 3, 3]`` relative rotations from the two pose inputs (formats in :meth:`forward`)."""
        self._check_dtype(global_orient, "global_orient")
        self._check_dtype(body_pose, "body_pose")
        if rotation == "matrix":
            if global_orient.shape[-2:] != (3, 3):
                raise ValueError(f"global_orient: expected shape [*, 3, 3] for rotation='matrix', got {list(global_orient.shape)}")
            lead = global_orient.shape[:-2]
            root = global_orient.unsqueeze(-3)
            n = body_pose.shape[-3] if body_pose.dim() >= 3 else -1
            if body_pose.shape[:-3] != lead or body_pose.shape[-2:] != (3, 3) or n not in (23, 21):
                raise ValueError(
                    f"body_pose: expected shape [{', '.join(map(str, lead))}{', ' if lead else ''}23 or 21, 3, 3] "
                    f"for rotation='matrix', got {list(body_pose.shape)}"
                )
            body = body_pose
        elif rotation in _ROT_SIZE:
            k = _ROT_SIZE[rotation]
            if global_orient.shape[-1:] != (k,):
                raise ValueError(f"global_orient: expected shape [*, {k}] for rotation='{rotation}', got {list(global_orient.shape)}")
            lead = global_orient.shape[:-1]
            if body_pose.shape[:-1] == lead and body_pose.shape[-1] in (23 * k, 21 * k):
                body_pose = body_pose.reshape(lead + (body_pose.shape[-1] // k, k))
            if body_pose.shape[:-2] != lead or body_pose.shape[-1] != k or body_pose.shape[-2] not in (23, 21):
                raise ValueError(
                    f"body_pose: expected shape [*, 23 or 21, {k}] or [*, {23 * k} or {21 * k}] with the batch "
                    f"shape of global_orient {list(lead)} for rotation='{rotation}', got {list(body_pose.shape)}"
                )
            convert = axis_angle_to_matrix if rotation == "axis_angle" else rot6d_to_matrix
            both = convert(torch.cat([global_orient.unsqueeze(-2), body_pose], dim=-2))
            root, body = both[..., :1, :, :], both[..., 1:, :, :]
        else:
            raise ValueError(f"rotation: expected 'matrix', 'axis_angle' or 'rot6d', got {rotation!r}")
        parts = [root, body]
        if body.shape[-3] == NUM_BODY_JOINTS:
            eye = _constants(body.dtype, body.device)[0]
            parts.append(eye.expand(lead + (NUM_JOINTS - 1 - NUM_BODY_JOINTS, 3, 3)))
        return torch.cat(parts, dim=-3).reshape(-1, NUM_JOINTS, 3, 3)

    def _betas(self, betas: torch.Tensor | None, lead: torch.Size, n: int) -> torch.Tensor | None:
        """``[n, S]`` betas (zero-padded), or ``None`` for the mean shape."""
        if betas is None:
            return None
        self._check_dtype(betas, "betas")
        S = self.num_betas
        if betas.dim() == 0 or betas.shape[-1] > S or betas.shape[:-1] not in (lead, torch.Size()):
            raise ValueError(
                f"betas: expected shape [{', '.join(map(str, lead))}{', ' if lead else ''}S] or [S] "
                f"with S <= {S}, got {list(betas.shape)}"
            )
        betas = betas.reshape(-1, betas.shape[-1]).expand(n, -1)
        if betas.shape[-1] < S:
            betas = torch.cat([betas, betas.new_zeros(n, S - betas.shape[-1])], dim=-1)
        return betas

    # ----------------------------------------------------------------- forward

    def forward(
        self,
        global_orient: torch.Tensor,
        body_pose: torch.Tensor,
        betas: torch.Tensor | None = None,
        transl: torch.Tensor | None = None,
        *,
        rotation: Rotation = "matrix",
        pose_correctives: bool = True,
        return_vertices: bool = True,
    ) -> BodyOutput:
        """Pose and shape the body.

        Args:
            global_orient: rotation of the root (pelvis) about its rest
                position, to the output frame from the model's canonical frame:
                ``[*, 3, 3]`` (``rotation="matrix"``), ``[*, 3]`` axis-angle
                (radians) or ``[*, 6]`` 6D (first two columns).
            body_pose: rotations of joints 1..23 relative to their parents,
                ``[*, 23, 3, 3]`` / ``[*, 23, 3]`` / ``[*, 23, 6]`` (axis-angle and
                6D also flattened, ``[*, 69]`` / ``[*, 138]``). Giving the 21 body
                joints 1..21 instead (what the fusion decoder predicts) keeps the
                hands 22, 23 at identity.
            betas: ``[*, S']`` or ``[S']`` (one shape for all), ``S' <= num_betas``;
                the missing coefficients are zero. ``None``: mean shape.
            transl: ``[*, 3]`` metres, added after the rotation about the root
                joint (SMPL's convention): root position = ``J_pelvis(betas) + transl``.
            rotation: the format of both rotation inputs.
            pose_correctives: apply the pose blend shapes (SMPL does).
            return_vertices: ``False`` takes the joints-only path (as :meth:`joints`).

        Returns:
            :class:`BodyOutput` with ``vertices [*, V, 3]`` (or ``None``) and
            ``joints [*, 24, 3]``, metres.
        """
        rot_mats = self._rotations(global_orient, body_pose, rotation)
        lead = global_orient.shape[:-2] if rotation == "matrix" else global_orient.shape[:-1]
        n = rot_mats.shape[0]
        betas_n = self._betas(betas, lead, n)
        if transl is not None:
            self._check_dtype(transl, "transl")
            if transl.shape != lead + (3,):
                raise ValueError(f"transl: expected shape {list(lead) + [3]}, got {list(transl.shape)}")
            transl = transl.reshape(n, 1, 3)

        eye = _constants(rot_mats.dtype, rot_mats.device)[0]
        eye_minus_rot = eye - rot_mats
        if betas_n is None:
            rest_joints_h = self._Jh_template.view(1, NUM_JOINTS, 4)
        else:
            rest_joints_h = torch.addmm(self._Jh_template, betas_n, self._Jh_dirs).view(n, NUM_JOINTS, 4)
        transforms, joints = _rigid_transforms(rot_mats, eye_minus_rot, rest_joints_h, self._tree)
        if transl is not None:
            joints = joints + transl
        joints = joints.reshape(lead + (NUM_JOINTS, 3))
        if not return_vertices:
            return BodyOutput(vertices=None, joints=joints)

        V, S = self.num_vertices, self.num_betas
        rows = self._pose_rows if pose_correctives else 0
        if rows:
            pose_feature = eye_minus_rot[:, 1:].reshape(n, NUM_POSE_BASIS)
            if rows < NUM_POSE_BASIS:
                pose_feature = pose_feature.index_select(1, self._pose_index)
        if rows and not self._pose_sparse:
            # Dense correctives: one GEMM for the whole batch reads the big blend matrix once.
            coeffs = pose_feature if betas_n is None else torch.cat([betas_n, pose_feature], dim=1)
            blend = self._blend[S:] if betas_n is None else self._blend
            v_posed_t = torch.addmm(self._v_template_t, coeffs, blend).view(n, 3, V)

            def points_t(start: int, stop: int) -> torch.Tensor:
                return v_posed_t[start:stop]
        else:
            # Shape directions and sparse correctives are small: build each chunk's
            # points where the skinning uses them, never the whole [B, 3, V].
            def points_t(start: int, stop: int) -> torch.Tensor:
                if betas_n is None:
                    v = self._v_template_t.view(1, 3 * V)
                else:
                    v = torch.addmm(self._v_template_t, betas_n[start:stop], self._blend[:S])
                if rows:
                    v = v + torch.mm(self._pose_csr(), pose_feature[start:stop].T).T
                return v.view(-1, 3, V).expand(stop - start, 3, V)

        vertices = _skin(transforms, points_t, self._weights_t, None if transl is None else transl.transpose(1, 2))
        return BodyOutput(vertices=vertices.reshape(lead + (V, 3)), joints=joints)

    def joints(
        self,
        global_orient: torch.Tensor,
        body_pose: torch.Tensor,
        betas: torch.Tensor | None = None,
        transl: torch.Tensor | None = None,
        *,
        rotation: Rotation = "matrix",
    ) -> torch.Tensor:
        """Posed joints ``[*, 24, 3]`` (metres) without computing vertices; arguments as in :meth:`forward`.

        Pose correctives move vertices only, so the joints equal ``forward(...).joints``.
        """
        return self.forward(global_orient, body_pose, betas, transl, rotation=rotation, return_vertices=False).joints
