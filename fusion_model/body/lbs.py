"""Linear blend skinning and forward kinematics for SMPL-format bodies, as pure functions.

:func:`lbs` takes every array explicitly and returns ``(vertices, joints)``
like smplx's ``lbs.py`` (same maths: shape blend, joints regressed from the
shaped mesh, pose correctives on ``R - I`` of joints 1..23, rotations about
each joint's rest position, root included; no translation). The core is
exact but organised for speed:

* forward kinematics runs **level by level** over the tree (SMPL: 9 levels),
  one batched 4x4 product per level instead of 24 sequential ones;
* each joint's transform is chained directly as the rest->posed map
  ``A_i = A_parent @ [R_i | (I - R_i) j_i]`` (``j_i`` the rest joint), so the
  rest pose gives exactly the identity and exactly ``v_template``;
* skinning blends the ``3x4`` transforms with one ``[12, 24] x [24, V]``
  product per body and applies them with fused multiply-adds over contiguous
  vertices (points held coordinates-first, ``[3, V]``), a few bodies at a time.

:class:`fusion_model.body.BodyModel` feeds the same core with precomputed
blend matrices (and a joints-only path that never touches the vertices).
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import torch

__all__ = ["KinematicTree", "forward_kinematics", "lbs"]

def _as_selector(ids: Sequence[int]) -> slice | tuple[int, ...]:
    """A slice when ``ids`` is a contiguous run (a view, no gather) or one repeated id (broadcasts)."""
    first = ids[0]
    if list(ids) == list(range(first, first + len(ids))):
        return slice(first, first + len(ids))
    if all(i == first for i in ids):
        return slice(first, first + 1)
    return tuple(ids)


@dataclass(frozen=True)
class KinematicTree:
    """A joint tree grouped into levels of equal depth, for level-by-level kinematics.

    Attributes:
        parents: parent id per joint, ``-1`` for the root.
        levels: per depth ``>= 1``: (selector of the level's joints, selector of
            their parents within the previous level's results); a selector is a
            slice or a tuple of indices.
        order: joint ids in the order the levels produce them.
    """

    parents: tuple[int, ...]
    levels: tuple[tuple[slice | tuple[int, ...], slice | tuple[int, ...]], ...]
    order: tuple[int, ...]

    @staticmethod
    @functools.lru_cache(maxsize=16)
    def from_parents(parents: tuple[int, ...]) -> KinematicTree:
        """Build the levels of ``parents`` (one root, no cycles) or raise ``ValueError``."""
        n = len(parents)
        roots = [i for i, p in enumerate(parents) if p < 0]
        if roots != [0]:
            raise ValueError(f"parents: expected joint 0 to be the only root, got roots {roots}")
        depth = [-1] * n
        depth[0] = 0
        for _ in range(n):
            for i, p in enumerate(parents):
                if depth[i] < 0 and 0 <= p < n and depth[p] >= 0:
                    depth[i] = depth[p] + 1
        if min(depth) < 0:
            raise ValueError(f"parents: joints {[i for i, d in enumerate(depth) if d < 0]} do not reach the root")
        by_depth = [[i for i in range(n) if depth[i] == d] for d in range(max(depth) + 1)]
        levels = []
        for prev, ids in zip(by_depth, by_depth[1:]):
            positions = [prev.index(parents[i]) for i in ids]
            levels.append((_as_selector(ids), _as_selector(positions)))
        return KinematicTree(tuple(parents), tuple(levels), tuple(i for ids in by_depth for i in ids))


@functools.lru_cache(maxsize=32)
def _constants(dtype: torch.dtype, device: torch.device) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """``eye(3)``, the homogeneous row ``[0, 0, 0, 1]`` and ``[I | 0]`` (normal tensors even under inference mode)."""
    with torch.inference_mode(False):
        eye = torch.eye(3, dtype=dtype, device=device)
        row = torch.tensor([0.0, 0.0, 0.0, 1.0], dtype=dtype, device=device).view(1, 1, 1, 4)
        identity_3x4 = torch.eye(3, 4, dtype=dtype, device=device)
    return eye, row, identity_3x4


@functools.lru_cache(maxsize=64)
def _index(ids: tuple[int, ...], device: torch.device) -> torch.Tensor:
    with torch.inference_mode(False):
        return torch.tensor(ids, dtype=torch.long, device=device)


def _select(x: torch.Tensor, sel: slice | tuple[int, ...]) -> torch.Tensor:
    if isinstance(sel, slice):
        return x[:, sel]
    return x.index_select(1, _index(sel, x.device))


def _rigid_transforms(
    rot_mats: torch.Tensor, eye_minus_rot: torch.Tensor, rest_joints_h: torch.Tensor, tree: KinematicTree
) -> tuple[torch.Tensor, torch.Tensor]:
    """Rest->posed transforms ``[B, J, 3, 4]`` and posed joints ``[B, J, 3]`` (see module doc).

    ``eye_minus_rot`` is ``I - rot_mats`` (shared with the pose correctives);
    ``rest_joints_h`` is ``[B or 1, J, 4]``, rest joints with a 4th coordinate of 1.
    """
    B, J = rot_mats.shape[:2]
    _, row, _ = _constants(rot_mats.dtype, rot_mats.device)
    rest_joints_h = rest_joints_h.expand(B, J, 4)
    # Local transform about the joint's rest position: x -> R x + (I - R) j.
    t_local = torch.matmul(eye_minus_rot, rest_joints_h[..., :3, None])
    local = torch.cat([torch.cat([rot_mats, t_local], dim=-1), row.expand(B, J, 1, 4)], dim=-2)
    chain = [local[:, 0:1, :3]]
    for joints, parents in tree.levels:
        chain.append(torch.matmul(_select(chain[-1], parents), _select(local, joints)))
    transforms = torch.cat(chain, dim=1)
    if tree.order != tuple(range(J)):
        inverse = tuple(sorted(range(J), key=tree.order.__getitem__))
        transforms = _select(transforms, inverse)
    posed_joints = torch.matmul(transforms, rest_joints_h[..., None])[..., 0]
    return transforms, posed_joints


_CHUNK_BYTES = 16 << 20
"""Skin this many bytes of blended transforms per thread at a time, so big batches stay
in cache instead of streaming a [B, 12, V] tensor (340 MB for 1024 SMPL bodies) through
memory; measured flat from 4 to 64 MB on one thread, and fewer chunks mean fewer
parallel regions to synchronise on several."""


def _skin(
    transforms: torch.Tensor,
    points_t: Callable[[int, int], torch.Tensor],
    weights_t: torch.Tensor,
    offset: torch.Tensor | None = None,
) -> torch.Tensor:
    """Skin the rest-posed points of ``B`` bodies with their ``[B, J, 3, 4]`` transforms: ``[B, V, 3]``.

    ``points_t(start, stop)`` returns bodies ``start:stop``'s points before
    skinning, ``[stop - start, 3, V]``, and ``weights_t`` is ``[J, V]``: both
    *coordinates first* (the transpose of SMPL's ``[V, 3]``) so that every
    elementwise step runs over contiguous vertices; taking the points per
    chunk lets the caller build them chunk by chunk in cache. Blends each
    transform's difference from the identity and adds it to the point:
    ``v + sum_j w_j (A_j - [I|0]) v``, equal to ``sum_j w_j A_j v`` for rows of
    weights summing to 1 (SMPL's) and exactly ``v`` at rest, even where float
    rounding leaves a row's sum a hair off 1. ``offset [B, 3, 1]`` (the
    translation) is added to the result.
    """
    B, J = transforms.shape[:2]
    V = weights_t.shape[1]
    identity_3x4 = _constants(transforms.dtype, transforms.device)[2]
    deviation = (transforms - identity_3x4).reshape(B, J, 12).transpose(1, 2)  # [B, 12, J]
    out = None
    chunks = []
    for s in range(0, B, _chunk_size(V, transforms)):
        v = points_t(s, min(B, s + _chunk_size(V, transforms)))
        n = v.shape[0]
        blended = torch.matmul(deviation[s:s + n].reshape(n * 12, J), weights_t).view(n, 3, 4, V)
        res = torch.add(v, blended[:, :, 3])
        res.addcmul_(blended[:, :, 0], v[:, 0:1])
        res.addcmul_(blended[:, :, 1], v[:, 1:2])
        res.addcmul_(blended[:, :, 2], v[:, 2:3])
        if offset is not None:
            res.add_(offset[s:s + n])
        if s == 0 and n < B and not (torch.is_grad_enabled() and res.requires_grad):
            out = torch.empty(B, V, 3, dtype=res.dtype, device=res.device)
        if out is None:
            chunks.append(res.transpose(1, 2))
        else:
            out[s:s + n].copy_(res.transpose(1, 2))
    if out is not None:
        return out
    return chunks[0].contiguous() if len(chunks) == 1 else torch.cat(chunks)


def _chunk_size(num_vertices: int, like: torch.Tensor) -> int:
    """Bodies per skinning chunk: about :data:`_CHUNK_BYTES` of blended transforms per thread."""
    return max(1, _CHUNK_BYTES * torch.get_num_threads() // (num_vertices * 12 * like.element_size()))


def _tree(parents: torch.Tensor | Sequence[int]) -> KinematicTree:
    if isinstance(parents, torch.Tensor):
        parents = parents.tolist()
    return KinematicTree.from_parents(tuple(int(p) for p in parents))


def forward_kinematics(
    rot_mats: torch.Tensor, rest_joints: torch.Tensor, parents: torch.Tensor | Sequence[int]
) -> tuple[torch.Tensor, torch.Tensor]:
    """Pose a joint tree: rest->posed transforms and posed joint positions.

    Args:
        rot_mats: ``[B, J, 3, 3]`` rotation of each joint relative to its parent
            (joint 0: the global orientation), acting on column vectors.
        rest_joints: ``[B, J, 3]`` rest-pose joint positions, metres.
        parents: ``[J]`` parent ids, -1 for the root (joint 0).

    Returns:
        ``transforms [B, J, 3, 4]`` mapping rest-pose points to posed points for
        each joint (what skinning blends; smplx's ``A`` without its last row) and
        ``joints [B, J, 3]``, the posed joints (rotation about the root's rest
        position; no translation), in the rest pose's frame.
    """
    eye = _constants(rot_mats.dtype, rot_mats.device)[0]
    ones = rest_joints.new_ones(rest_joints.shape[:-1] + (1,))
    return _rigid_transforms(rot_mats, eye - rot_mats, torch.cat([rest_joints, ones], dim=-1), _tree(parents))


def lbs(
    betas: torch.Tensor,
    rot_mats: torch.Tensor,
    v_template: torch.Tensor,
    shapedirs: torch.Tensor,
    posedirs: torch.Tensor,
    J_regressor: torch.Tensor,
    parents: torch.Tensor | Sequence[int],
    weights: torch.Tensor,
    *,
    pose_correctives: bool = True,
) -> tuple[torch.Tensor, torch.Tensor]:
    """SMPL linear blend skinning with every array explicit (smplx's ``lbs`` semantics).

    Args:
        betas: ``[B, S']`` shape coefficients, ``S' <= S`` (missing ones are zero).
        rot_mats: ``[B, 24, 3, 3]`` joint rotations relative to the parent
            (joint 0: global orientation about the root joint).
        v_template: ``[V, 3]`` rest vertices, metres, the model's canonical frame.
        shapedirs: ``[V, 3, S]`` shape directions (SMPL's layout).
        posedirs: ``[V, 3, 207]`` pose correctives (SMPL's layout; smplx's
            ``[207, V*3]`` buffer is ``posedirs.reshape(V*3, 207).T``).
        J_regressor: ``[24, V]`` joint regressor (dense).
        parents: ``[24]`` parent ids, -1 for the root.
        weights: ``[V, 24]`` skinning weights.
        pose_correctives: add the pose blend shapes (``posedirs``).

    Returns:
        ``vertices [B, V, 3]`` and ``joints [B, 24, 3]``, metres, in the
        model's canonical frame rotated by ``rot_mats[:, 0]`` about the root
        joint; add the translation afterwards.
    """
    B = rot_mats.shape[0]
    S = betas.shape[-1]
    v_shaped = v_template + torch.einsum("bs,vks->bvk", betas, shapedirs[..., :S])
    rest_joints = torch.einsum("jv,bvk->bjk", J_regressor, v_shaped)
    eye = _constants(rot_mats.dtype, rot_mats.device)[0]
    eye_minus_rot = eye - rot_mats
    if pose_correctives:
        # posedirs multiply R - I = -(I - R).
        v_shaped = v_shaped - torch.einsum("bp,vkp->bvk", eye_minus_rot[:, 1:].reshape(B, -1), posedirs)
    ones = rest_joints.new_ones(rest_joints.shape[:-1] + (1,))
    transforms, joints = _rigid_transforms(
        rot_mats, eye_minus_rot, torch.cat([rest_joints, ones], dim=-1), _tree(parents)
    )
    v_shaped_t = v_shaped.expand(B, -1, -1).transpose(1, 2)
    return _skin(transforms, lambda start, stop: v_shaped_t[start:stop], weights.T), joints
