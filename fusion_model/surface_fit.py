"""Closed-form fit of the body model to one surface: the fusion's analytic first estimate.

A posed surface of an SMPL-format body is linear blend skinning of its rest surface,
``x_i = sum_j w_ij A_j [v_i; 1]`` with ``A_j [3, 4]`` the rest->posed transform of joint ``j``.
Given the posed points and a guess of the rest points, that is *linear* in the 24 transforms, so
they come from one least-squares product with a pseudo-inverse built once for the subsample
(:class:`SurfaceFit`); each linear part is then projected on the nearest rotation (SVD). With the part rotations fixed, the surface is linear in the shape
coefficients and the translation once the joints are carried through the kinematic chain (bone
lengths then constrain the shape), so those come from a second small least-squares solve. Two
rounds, the second with the shape and the pose correctives of the first folded in, reproduce an
error-free surface to about a millimetre of joint error, in **any** orientation (the fit never
sees the world's axes), from a few dozen tensor ops and no iterations to tune.

On a monocular prediction, the fit is that view's own body: the fusion network
(:mod:`fusion_model.fit_network`) corrects the views' combined estimate, so that wherever the
views agree (clean input) the answer is the fit's, whatever the pose.

Why not Gauss-Newton with autograd or an optimiser: those need tens of steps through the
kinematic chain per frame (the iterative baseline takes 75 ms and stops at 9 mm on exact views,
``fusion_model/evaluate.py``); this is exact up to the blend regions after two linear solves.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import nn

from fusion_model._checks import check_shape
from fusion_model.body.lbs import KinematicTree, _select
from fusion_model.linalg import gather_columns, solve_spd
from fusion_model.rotations import nearest_rotation
from fusion_model.skeleton import NUM_BODY_JOINTS, NUM_JOINTS, PARENTS

POSED_PARTS = 1 + NUM_BODY_JOINTS
"""Parts whose rotation is estimated: the root and the 21 body joints (the hands, joints 22
and 23, keep their wrists' rotation, as SMPL's 21-joint body pose does)."""

_BODY_TREE = KinematicTree.from_parents(tuple(PARENTS[:POSED_PARTS]))


@dataclass(frozen=True)
class SurfaceFitResult:
    """A body fitted to surfaces, leading dims ``(*)`` as given.

    Attributes:
        part_rotations: ``(*, 22, 3, 3)`` each part's rotation in the points' frame (the root
            and joints 1..21): ``global_orient`` for the root, the chained product for the rest.
        body_pose: ``(*, 21, 3, 3)`` joint rotations relative to their parents.
        betas: ``(*, S)`` shape coefficients.
        transl: ``(*, 3)`` metres, the body model's translation in the points' frame.
    """

    part_rotations: torch.Tensor
    body_pose: torch.Tensor
    betas: torch.Tensor
    transl: torch.Tensor

    @property
    def global_orient(self) -> torch.Tensor:
        """``(*, 3, 3)`` root rotation in the points' frame."""
        return self.part_rotations[..., 0, :, :]


def local_from_part_rotations(part_rotations: torch.Tensor) -> torch.Tensor:
    """``(*, 22, 3, 3)`` parts' rotations (frame of the points) -> ``(*, 22, 3, 3)`` rotations
    relative to each parent (the root's unchanged): ``R_j = G_parent^T G_j``."""
    parents = list(PARENTS[1:POSED_PARTS])
    rel = part_rotations[..., parents, :, :].transpose(-1, -2) @ part_rotations[..., 1:, :, :]
    return torch.cat([part_rotations[..., :1, :, :], rel], dim=-3)


def part_rotations_from_local(global_orient: torch.Tensor, body_pose: torch.Tensor) -> torch.Tensor:
    """``(*, 3, 3)`` root rotation and ``(*, 21, 3, 3)`` rotations relative to their parents ->
    ``(*, 22, 3, 3)`` each part's rotation in the root's frame (the inverse of
    :func:`local_from_part_rotations`): ``G_j = G_parent G_j^local`` down the chain, one product
    per depth of the tree (8 instead of 21: the op count, not the arithmetic, sets the time of
    one frame, eager or as an exported graph)."""
    local = torch.cat([global_orient[..., None, :, :], body_pose], dim=-3)
    lead = local.shape[:-3]
    flat = local.reshape(-1, POSED_PARTS, 3, 3)
    chain = [flat[:, :1]]
    for joints, parents in _BODY_TREE.levels:
        chain.append(torch.matmul(_select(chain[-1], parents), _select(flat, joints)))
    parts = torch.cat(chain, dim=1)
    if _BODY_TREE.order != tuple(range(POSED_PARTS)):
        parts = _select(parts, tuple(sorted(range(POSED_PARTS), key=_BODY_TREE.order.__getitem__)))
    return parts.reshape(*lead, POSED_PARTS, 3, 3)


def with_hands(part_rotations: torch.Tensor) -> torch.Tensor:
    """``(*, 22, 3, 3)`` -> ``(*, 24, 3, 3)``: the hands (22, 23) take their wrists' (20, 21) rotation."""
    return torch.cat([part_rotations, part_rotations[..., 20:22, :, :]], dim=-3)


class SurfaceFit(nn.Module):
    """The closed-form fit (module doc) for one body model and vertex subsample.

    Args:
        arrays: the body model's arrays (:class:`fusion_model.body.BodyArrays`, SMPL's y-up frame).
        indices: ``[N]`` vertex ids of the subsample the surfaces hold.
        smoothness: weight of the pull of each joint's affine transform toward its parent's
            (square metres): it keeps the parts with few dominant vertices (toes, collars, neck)
            determined. 1e-5 leaves error-free surfaces within 1 mm of joint error.
        shape_prior: Tikhonov weight on the shape coefficients in the second solve.
        rounds: fit rounds (2: the second with the first's shape and pose correctives).
        shape_stride: the shape solve reads every this many points (the rotations read all): 11
            coefficients do not need a thousand points, and its per-point products (the
            blended rotations and the residual at the shape points) scale with them.

    Attributes:
        rotation_cov: ``[22, 3, 3]`` rad^2 per m^2: the covariance of each fitted part rotation's
            error (a right perturbation, the rest frame) per unit variance of independent noise
            on the points' coordinates, to first order (feet, neck, collars, head and wrists,
            fitted from few points, are 5-9 deg off at 4 mm of noise; the trunk under 1 deg).
    """

    def __init__(self, arrays, indices: np.ndarray, *, smoothness: float = 1e-5, shape_prior: float = 1e-3,
                 rounds: int = 2, shape_stride: int = 4, dtype: torch.dtype = torch.float32) -> None:
        super().__init__()
        idx = np.asarray(indices, dtype=np.int64)
        W = np.asarray(arrays.weights, dtype=np.float64)[idx]                 # [N, 24]
        vt = np.asarray(arrays.v_template, dtype=np.float64)[idx]             # [N, 3]
        sd = np.asarray(arrays.shapedirs, dtype=np.float64)[idx]              # [N, 3, S]
        pd = np.asarray(arrays.posedirs, dtype=np.float64)[idx]               # [N, 3, 207]
        Jr = np.asarray(arrays.J_regressor, dtype=np.float64)
        vt_full = np.asarray(arrays.v_template, dtype=np.float64)
        sd_full = np.asarray(arrays.shapedirs, dtype=np.float64)
        N, S = len(idx), sd.shape[2]
        self.rounds, self.num_betas = int(rounds), int(S)
        self.shape_prior = float(shape_prior)

        # Affine least squares x = D T, D[i, (j, k)] = w_ij [v_i; 1]_k, with the smoothness rows.
        vh = np.concatenate([vt, np.ones((N, 1))], axis=1)
        D = (W[:, :, None] * vh[:, None, :]).reshape(N, NUM_JOINTS * 4)
        L = np.zeros((NUM_JOINTS - 1, NUM_JOINTS))
        for j in range(1, NUM_JOINTS):
            L[j - 1, j], L[j - 1, PARENTS[j]] = 1.0, -1.0
        H = D.T @ D + smoothness * np.kron(L.T @ L, np.eye(4))
        pinv = np.linalg.solve(H, D.T)                                        # [96, N]

        # Pose correctives: only the features with any non-zero column (the stand-in's are sparse).
        pose_rows = pd.transpose(2, 0, 1).reshape(pd.shape[2], N * 3)         # [207, 3N]
        # Features of the 21 body joints only: the hands keep their wrists' rotation, so theirs are zero.
        used = np.flatnonzero(np.abs(pose_rows[:9 * NUM_BODY_JOINTS]).sum(1) > 0)
        rest_joints = np.concatenate([(Jr @ vt_full)[None], np.einsum("jv,vks->sjk", Jr, sd_full)])  # [S+1, 24, 3]
        # Posed joints are linear in the bones once the rotations are fixed:
        # p_j = J_0 + sum over the chain k of G_parent(k) (J_k - J_parent(k)).
        bones = rest_joints.copy()
        bones[:, 1:] -= rest_joints[:, list(PARENTS[1:])]
        chain = np.zeros((NUM_JOINTS, NUM_JOINTS))
        for j in range(NUM_JOINTS):
            k = j
            while k >= 0:
                chain[j, k] = 1.0
                k = PARENTS[k]
        bone_parent = [0] + list(PARENTS[1:])       # the root's "bone" (J_0) is not rotated

        t = lambda a, dt=dtype: torch.as_tensor(np.ascontiguousarray(a), dtype=dt)  # noqa: E731
        self.shape_stride = max(1, int(shape_stride))
        sel = np.arange(0, N, self.shape_stride)
        pose_cols = pose_rows[used].reshape(len(used), N, 3).transpose(0, 2, 1)           # [F, 3, N]
        # Per-point quantities are laid out batch first, points last ([B, 3, N]): every product
        # over the points is one GEMM with the points in its columns, and the per-point 3 x 3
        # products run over contiguous point rows. Only the 22 posed parts' linear parts of the
        # transforms are read (the rotations).
        pinv_lin = pinv.T.reshape(N, NUM_JOINTS, 4)[:, :POSED_PARTS, :3].reshape(N, -1)
        self.register_buffer("pinv_t", t(pinv_lin), persistent=False)                     # [N, (22, 3)]
        # The features' entries of the 22 relative rotations (the root's, 9 entries, has none), and
        # the identity's values there (a feature is R - I).
        self.register_buffer("pose_entries", t(used + 9, torch.long), persistent=False)
        self.register_buffer("pose_identity", t(np.tile(np.eye(3).ravel(), NUM_BODY_JOINTS)[used]), persistent=False)
        self.register_buffer("pose_cols_sel", t(pose_cols[:, :, sel].reshape(len(used), -1)), persistent=False)
        # A round's rest offsets (shape and pose correctives) blended and carried through the
        # pseudo-inverse, per joint, coefficient and rest coordinate: the next round's transforms
        # are the surfaces' less the rotated sum of these (see forward), with no per-point pass.
        phi = np.concatenate([sd, pose_cols.transpose(2, 1, 0)], axis=2)                # [N, 3, S + F]
        self.register_buffer("refit_rows", t(np.einsum("ij,icq,im->qmcj", W, phi, pinv_lin)
                                              .reshape(phi.shape[2], -1)), persistent=False)  # [S+F, (22*3, c, j)]
        self.register_buffer("rest_joints", t(rest_joints), persistent=False)             # [S+1, 24, 3]
        self.register_buffer("shape_weights_t", t(W[sel].T), persistent=False)            # [24, n]
        self.register_buffer("shape_template", t(vt[sel].T.reshape(1, -1)), persistent=False)  # [1, (3, n)]
        self._shape_sums(W[sel], sd[sel], shape_prior * len(sel) / N, t)    # the prior per point of the whole surface
        self.register_buffer("bones", t(bones), persistent=False)                         # [S+1, 24, 3]
        self.register_buffer("chain_t", t(chain.T), persistent=False)                     # [24, 24]
        self.register_buffer("rest_joints_t", t(rest_joints.transpose(0, 2, 1)), persistent=False)  # [S+1, 3, 24]
        self.register_buffer("bone_parent", t(bone_parent, torch.long), persistent=False)
        # The rotations' own error from noise on the points, to first order: each part's linear part
        # is X P_j (P_j [N, 3] of the pseudo-inverse), so i.i.d. noise of variance s^2 per coordinate
        # gives M = R^T dA rows of covariance s^2 Q_j, Q_j = P_j^T P_j, and the rotation's
        # right perturbation vee(skew(M)) the covariance s^2 (tr(Q_j) I - Q_j) / 4.
        P = pinv_lin.reshape(N, POSED_PARTS, 3)
        Q = np.einsum("njk,njl->jkl", P, P)
        self.register_buffer("rotation_cov", t(0.25 * (np.trace(Q, axis1=1, axis2=2)[:, None, None] * np.eye(3) - Q)),
                             persistent=False)                                     # [22, 3, 3]

    def _shape_sums(self, Ws: np.ndarray, sds: np.ndarray, prior: float, t) -> None:
        """Point sums of the shape solve's normal equations, for ``[n, 24]`` skinning weights and
        ``[n, 3, S]`` shape directions at its points, and its Tikhonov weight ``prior`` (see
        :meth:`_shape_solve`)."""
        n, S = sds.shape[0], sds.shape[2]
        reg = lambda name, a, dt=None: self.register_buffer(name, t(a, *([dt] if dt else [])), persistent=False)  # noqa: E731
        # The design rows' means over the points, from the joint motion ([(s, r, j), (s, r)]) and
        # from the rotations ([(r, c, j), (s, r)]): block-diagonal, so that each is one GEMM with
        # 3S columns (with S columns, or as a matrix-vector product, a frame's result depends on
        # its place in the batch, and a masked view must leave the others' bit-exact).
        eye = np.eye(3)
        reg("shape_mean_motion", np.einsum("st,rq,j->srjtq", np.eye(S), eye, Ws.mean(0)).reshape(S * 3 * NUM_JOINTS, S * 3))
        reg("shape_mean_rot", np.einsum("ics,rq,ij->rcjsq", sds, eye, Ws).reshape(9 * NUM_JOINTS, S * 3) / n)
        reg("shape_prior_eye", prior * np.eye(S))
        reg("shape_weights", Ws)                                                              # [n, 24]
        reg("shape_ww", Ws.T @ Ws)                                                            # [24, 24]
        reg("shape_wwsd", np.einsum("ik,ij,ict->ckjt", Ws, Ws, sds).reshape(3 * NUM_JOINTS, NUM_JOINTS * S))
        # The rotated directions' Gram matrix through the parts: sum_i D_i^T M_i^T M_i D_i is
        # sum over joint pairs (j, k) sharing points of G_j^T G_k against sum_i w_ij w_ik D_i D_i^T,
        # each unordered pair once (both orders in its sums).
        j, k = np.nonzero(np.triu(Ws.T @ Ws) > 0)
        wjk = Ws[:, j] * Ws[:, k]                                                             # [n, P]
        dd = np.einsum("ip,ias,ibt->abpst", wjk, sds, sds)
        dd = dd + (j != k)[:, None, None] * dd.transpose(1, 0, 2, 3, 4)
        reg("shape_pairs", np.concatenate([j, k]), torch.long)                                          # [2P]
        reg("shape_sdsd", dd.reshape(9 * len(j), S * S))                                     # [(a, b, pair), (s, t)]
        reg("shape_sd_rows", sds.transpose(2, 1, 0).reshape(S, 3 * n))                       # [S, (c, i)]

    @property
    def num_points(self) -> int:
        return int(self.pinv_t.shape[0])

    @staticmethod
    def _rotations(T: torch.Tensor) -> torch.Tensor:
        """``[B, 3, 22 * 3]`` the linear parts of the affine least-squares transforms (rows ``r``,
        then part ``j`` and column ``k``) -> the 22 parts' rotations ``[B, 22, 3, 3]``."""
        # Contiguous first: elementwise ops keep their input's strides, so a transposed view would
        # make every reshape of the polar iteration a copy (1.6x its time batched).
        return nearest_rotation(T.view(T.shape[0], 3, POSED_PARTS, 3).transpose(1, 2).contiguous())

    @staticmethod
    def _blend(per_joint: torch.Tensor, weights_t: torch.Tensor) -> torch.Tensor:
        """``[B, *k, 24]`` per-joint quantities and ``[24, n]`` skinning weights -> ``[B, *k, n]``."""
        return torch.mm(per_joint.reshape(-1, NUM_JOINTS), weights_t).view(*per_joint.shape[:-1], -1)

    @staticmethod
    def _transform(M: torch.Tensor, v: torch.Tensor) -> torch.Tensor:
        """Per-point ``M [B, 3, 3, n] @ v [B or 1, 3, n]`` -> ``[B, 3, n]`` (a product and a sum:
        a matmul here would be B x n tiny 3 x 3 products)."""
        return (M * v[:, None]).sum(2)

    def _pose_features(self, local: torch.Tensor) -> torch.Tensor:
        """``[B, 22, 3, 3]`` relative rotations -> ``[B, F]`` the used pose-corrective features."""
        return local.reshape(local.shape[0], -1).index_select(1, self.pose_entries) - self.pose_identity

    def _shape_solve(self, Xs: torch.Tensor, Gp: torch.Tensor, Ms: torch.Tensor, offsets: torch.Tensor,
                     rest: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """The shape and translation, least squares at the shape points with the rotations fixed.

        Model at point ``i``: ``x_i = M_i (r_i + D_i beta) + m_i(beta) + transl`` with
        ``M_i = sum_j w_ij G_j`` the blended rotation (``Ms [B, 3, 3, n]``; ``Gp [B, 3, 3, 24]``
        the parts'), ``r_i`` the template plus the pose correctives (``rest [B, 3, n]``, rest
        frame), ``D_i [3, S]`` the shape directions and ``m_i = sum_j w_ij (o_0j + O_j beta)``
        the blended joint motion (``offsets [B, S+1, 3, 24]``: template, then per coefficient).
        The design rows ``a_s,i = sum_j w_ij o_sj + M_i D_i[:, s]`` are never formed (``[B, S, 3,
        n]``, what the fit's time went to): their Gram matrix and products with the residual
        expand into the per-frame factors ``o_sj``, ``G_j`` (``G_j^T G_k`` for the joint pairs
        that share points) and ``M_i`` contracted with point sums of the weights and directions
        built once (:meth:`_shape_sums`), each term one small GEMM. Centring on the means over
        the points (the translation) is the means' outer product taken off; the residual is
        centred before its products (it holds the body's distance from the origin, metres).

        Args:
            Xs: ``[B, 3, n]`` the surfaces at the shape points.

        Returns:
            ``betas [B, S]`` and ``transl [B, 3]``.
        """
        B, n = Xs.shape[0], Xs.shape[-1]
        S = self.num_betas
        o = offsets[:, 1:].reshape(B, S, 3 * NUM_JOINTS)                                  # [B, S, (r, j)]
        res = Xs - self._transform(Ms, rest) - self._blend(offsets[:, 0], self.shape_weights_t)
        res_mean = res.mean(-1)                                                           # [B, 3]
        res = res - res_mean[..., None]
        # The design rows' means over the points ([B, S, 3]), for the translation and the centring.
        a_mean = torch.addmm(torch.mm(Gp.view(B, -1), self.shape_mean_rot), o.view(B, -1), self.shape_mean_motion).view(B, S, 3)
        # a y: the joint motion's rows against the weight-summed residual, the rotated directions'
        # against M_i^T y_i. (Directions times points, not the transpose: with 10 columns that
        # GEMM's result for a frame depends on its row in the batch, and a masked view must leave
        # the others' bit-exact.)
        rhs = torch.bmm(o, torch.mm(res.view(B * 3, n), self.shape_weights).view(B, -1, 1))[..., 0]
        rhs = rhs + torch.mm(self.shape_sd_rows, (Ms * res[:, :, None]).sum(1).view(B, 3 * n).T).T
        # a a^T = Z + Z^T: motion x motion (the weights' Gram matrix, half in each), motion x rotated
        # directions; plus the rotated directions x themselves (through the parts' G_j^T G_k),
        # less the means' outer product, plus the prior.
        K = torch.mm(Gp.view(B * 3, -1), self.shape_wwsd).view(B, -1, S)               # [B, (r, j), S]
        oww = torch.mm(offsets.view(-1, NUM_JOINTS), self.shape_ww).view(B, S + 1, -1)[:, 1:]   # (the template's row too: no copy of o)
        Z = torch.bmm(o, K.add(oww.transpose(1, 2), alpha=0.5))
        P = self.shape_pairs.shape[0] // 2
        # (On rows: along the last of four dims the same gather is about 10x slower.)
        Gjk = gather_columns(Gp.view(B * 9, -1), self.shape_pairs).view(B, 3, 3, 2 * P)  # [B, 3, 3, 2P]
        GtG = (Gjk[..., None, :P] * Gjk[..., None, :, P:]).sum(1).view(B, -1)             # [B, (a, b, pair)]
        H = torch.baddbmm(torch.addmm(self.shape_prior_eye.view(1, -1), GtG, self.shape_sdsd).view(B, S, S) + Z
                          + Z.transpose(1, 2), a_mean, a_mean.transpose(1, 2), alpha=-n)
        betas = solve_spd(H, rhs)
        return betas, res_mean - (betas[..., None] * a_mean).sum(1)

    def forward(self, points: torch.Tensor) -> SurfaceFitResult:
        """Fit ``(*, N, 3)`` surfaces (metres, any frame): the body in that frame, leading dims kept."""
        check_shape(points, ["*", self.num_points, 3], "points")
        lead = points.shape[:-2]
        X = points.reshape(-1, *points.shape[-2:]).to(self.pinv_t.dtype).transpose(1, 2).contiguous()  # [B, 3, N]
        B, _, N = X.shape
        S = self.num_betas
        Xs = X[:, :, ::self.shape_stride]                                                 # [B, 3, n], a view
        T = torch.mm(X.view(B * 3, N), self.pinv_t).view(B, 3, -1)                        # [B, 3, 22 * 3]
        for r in range(self.rounds):
            G = self._rotations(T)                                                        # [B, 22, 3, 3]
            local = local_from_part_rotations(G)
            G24 = with_hands(G)
            Gp = G24.permute(0, 2, 3, 1).contiguous()                                     # [B, 3, 3, 24]
            # Joints for the template and each shape direction, then each part's translation
            # rest->posed (A_j = [G_j | p_j - G_j J_j]), coordinates before joints ([B, S+1, 3, 24]):
            # the chain's sums are then one product, and the blend below another.
            rotated = torch.einsum("bjrc,sjc->bsrj", G24.index_select(1, self.bone_parent), self.bones)
            # Every chain starts with the root's bone J_0, which is not rotated: the rotated one
            # replaced in all 24 sums at once (no in-place writes: a traced graph makes them
            # scatters over generated indices, 6 % of its batched time).
            posed = torch.mm(rotated.reshape(-1, NUM_JOINTS), self.chain_t).view(rotated.shape) + (
                self.rest_joints_t[..., :1] - rotated[..., :1])
            offsets = posed - torch.einsum("bjrc,sjc->bsrj", G24, self.rest_joints)
            # The shape solve reads the blended rotations and correctives only at its points.
            Ms = self._blend(Gp, self.shape_weights_t)                                    # [B, 3, 3, n]
            feat = self._pose_features(local)
            rest_s = torch.addmm(self.shape_template, feat, self.pose_cols_sel).view(B, 3, -1)   # template + correctives
            betas, transl = self._shape_solve(Xs, Gp, Ms, offsets, rest_s)
            if r < self.rounds - 1:
                # Next round's target: the surfaces less the blended rotations of this round's
                # rest offsets, x_i - M_i (D_i beta + P_i feat), taken straight to its transforms:
                # sum_j G_j (sum_i w_ij [D_i | P_i] pinv_i) [beta; feat].
                # (Transposed: [B, 3, 72] x [B, 72, 66] batched products differ with a frame's place
                # in the batch, see _shape_solve.)
                per_joint = torch.mm(torch.cat([betas, feat], dim=1), self.refit_rows).view(B, T.shape[-1], -1)
                T = T - torch.bmm(per_joint, Gp.view(B, 3, -1).transpose(1, 2)).transpose(1, 2)
        # x = LBS(rotations, betas) + transl: the least-squares offset is the body model's translation.
        return SurfaceFitResult(G.reshape(*lead, POSED_PARTS, 3, 3), local[:, 1:].reshape(*lead, NUM_BODY_JOINTS, 3, 3),
                                betas.reshape(*lead, S), transl.reshape(*lead, 3))


__all__ = ["SurfaceFit", "SurfaceFitResult", "POSED_PARTS", "local_from_part_rotations", "part_rotations_from_local",
           "with_hands"]
