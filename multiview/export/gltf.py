"""Animated glTF 2.0 (``.glb``) of the body mesh: one skinned mesh per person.

What is written (with :mod:`pygltflib`):

* Frame: glTF's own, **y up** (metres), i.e. SMPL's canonical frame; the world (z up) is
  taken there by ``fusion_model.frames`` (``x_gltf = WORLD_FROM_SMPL^T x_world``).
* Per person: the body model's rest mesh for the person's shape (mean betas over its valid
  frames), skinned to a 24-node joint hierarchy with SMPL's tree. Each joint node's rest
  ``translation`` is its offset from the parent; the root node's translation is animated
  with the root joint position, every joint's ``rotation`` with its local rotation
  (quaternions, glTF's xyzw order). glTF skinning is linear blend skinning with at most four
  influences per vertex: the body model's four largest weights per vertex, renormalised.
  SMPL's pose correctives are not representable and are left out, so vertices can differ
  from the body model's by those correctives; the joints are exact.
* Frames where a person was not estimated: the root node's ``scale`` is 0 (step
  interpolation), hiding that person; its pose holds the last estimated frame.
* One animation, ``"mvfuse"``, keyframed at the result's timestamps (starting at 0 s).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pygltflib as gl
import torch

from fusion_model.body import BodyModel
from fusion_model.rotations import axis_angle_to_matrix, matrix_to_quat_wxyz
from fusion_model.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS
from multiview.export._common import frame_from_world, reframe_root, rest_joints, segments
from multiview.result import Result

INFLUENCES = 4


class _Builder:
    """Accumulates binary views and accessors of one GLB buffer."""

    def __init__(self) -> None:
        self.blob = bytearray()
        self.views: list[gl.BufferView] = []
        self.accessors: list[gl.Accessor] = []

    def add(self, data: np.ndarray, kind: str, component: int, target: int | None = None,
            minmax: bool = False) -> int:
        raw = np.ascontiguousarray(data).tobytes()
        while len(self.blob) % 4:
            self.blob.append(0)
        self.views.append(gl.BufferView(buffer=0, byteOffset=len(self.blob), byteLength=len(raw), target=target))
        self.blob.extend(raw)
        count = int(data.shape[0])
        acc = gl.Accessor(bufferView=len(self.views) - 1, componentType=component, count=count, type=kind)
        if minmax:
            flat = data.reshape(count, -1)
            acc.min, acc.max = flat.min(axis=0).tolist(), flat.max(axis=0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def _hold(x: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill invalid frames of ``[T, ...]`` with the last valid one (the first valid for leading ones)."""
    idx = np.where(valid, np.arange(len(valid)), -1)
    idx = np.maximum.accumulate(idx)
    first = int(np.argmax(valid))
    idx[idx < 0] = first
    return x[idx]


def write_glb(result: Result, out: str | Path, body_model: BodyModel) -> list[Path]:
    """Write all people of ``result`` into one animated ``.glb`` (see module doc); returns ``[path]``."""
    path = Path(out)
    M = frame_from_world("y-up")
    b = _Builder()
    nodes: list[gl.Node] = []
    meshes, skins, channels, samplers = [], [], [], []
    scene_nodes: list[int] = []
    times = (result.timestamps - result.timestamps[0]).astype(np.float32)
    t_acc = b.add(times, gl.SCALAR, gl.FLOAT, minmax=True)
    faces = np.asarray(body_model.faces, dtype=np.uint32)
    weights_all = body_model.weights.double().numpy()
    top = np.argsort(-weights_all, axis=1)[:, :INFLUENCES]
    w4 = np.take_along_axis(weights_all, top, axis=1)
    w4 = (w4 / w4.sum(axis=1, keepdims=True)).astype(np.float32)
    j_acc = b.add(top.astype(np.uint8), gl.VEC4, gl.UNSIGNED_BYTE, gl.ARRAY_BUFFER)
    w_acc = b.add(w4, gl.VEC4, gl.FLOAT, gl.ARRAY_BUFFER)
    i_acc = b.add(faces.reshape(-1), gl.SCALAR, gl.UNSIGNED_INT, gl.ELEMENT_ARRAY_BUFFER)
    for p in range(result.num_people):
        valid = result.valid[p]
        if not valid.any():
            continue
        pid = int(result.person_ids[p])
        runs = segments(result, p)
        frames = np.concatenate([np.arange(a, c) for a, c in runs])
        betas = result.betas[p, frames].astype(np.float64).mean(axis=0)
        rest = rest_joints(body_model, betas)
        eye = torch.eye(3, dtype=body_model.dtype)
        with torch.no_grad():
            verts = body_model(eye, eye.expand(21, 3, 3), torch.as_tensor(betas, dtype=body_model.dtype)).vertices
        pos_acc = b.add(verts.numpy().astype(np.float32), gl.VEC3, gl.FLOAT, gl.ARRAY_BUFFER, minmax=True)
        meshes.append(gl.Mesh(name=f"person{pid}", primitives=[gl.Primitive(
            attributes=gl.Attributes(POSITION=pos_acc, JOINTS_0=j_acc, WEIGHTS_0=w_acc), indices=i_acc)]))
        base = len(nodes)
        for j in range(NUM_JOINTS):
            trans = rest[j] - (rest[PARENTS[j]] if j else 0.0)
            children = [base + c for c in range(NUM_JOINTS) if PARENTS[c] == j]
            nodes.append(gl.Node(name=f"person{pid}_{JOINT_NAMES[j]}", translation=trans.tolist(),
                                 children=children))
        ibm = np.tile(np.eye(4, dtype=np.float32), (NUM_JOINTS, 1, 1))
        ibm[:, :3, 3] = -rest
        ibm_acc = b.add(ibm.transpose(0, 2, 1).reshape(NUM_JOINTS, 16), gl.MAT4, gl.FLOAT)
        skins.append(gl.Skin(name=f"person{pid}", joints=list(range(base, base + NUM_JOINTS)),
                             inverseBindMatrices=ibm_acc, skeleton=base))
        nodes.append(gl.Node(name=f"person{pid}_mesh", mesh=len(meshes) - 1, skin=len(skins) - 1))
        scene_nodes += [base, len(nodes) - 1]

        orient, transl = reframe_root(result.global_orient[p], result.transl[p], rest[0], M)
        rots = np.zeros((result.num_frames, NUM_JOINTS, 3))
        rots[:, 0] = orient
        rots[:, 1:22] = result.body_pose[p]
        q = matrix_to_quat_wxyz(axis_angle_to_matrix(torch.as_tensor(rots))).numpy()
        q_xyzw = _hold(np.concatenate([q[..., 1:], q[..., :1]], axis=-1), valid).astype(np.float32)
        root_pos = _hold(rest[0] + transl, valid).astype(np.float32)
        scale = np.repeat(valid.astype(np.float32)[:, None], 3, axis=1)
        for target, data, path_name, interp in (
            [(base, root_pos, "translation", "LINEAR"), (base, scale, "scale", "STEP")]
            + [(base + j, q_xyzw[:, j], "rotation", "LINEAR") for j in range(NUM_JOINTS)]
        ):
            kind = gl.VEC4 if data.shape[1] == 4 else gl.VEC3
            samplers.append(gl.AnimationSampler(input=t_acc, output=b.add(data, kind, gl.FLOAT),
                                                interpolation=interp))
            channels.append(gl.AnimationChannel(sampler=len(samplers) - 1,
                                                target=gl.AnimationChannelTarget(node=target, path=path_name)))
    if not meshes:
        raise ValueError(f"{path}: the result has no valid frame of any person; nothing to export")
    doc = gl.GLTF2(
        asset=gl.Asset(generator="mvfuse", version="2.0"),
        scene=0, scenes=[gl.Scene(nodes=scene_nodes)], nodes=nodes, meshes=meshes, skins=skins,
        animations=[gl.Animation(name="mvfuse", samplers=samplers, channels=channels)],
        accessors=b.accessors, bufferViews=b.views, buffers=[gl.Buffer(byteLength=len(b.blob))],
    )
    doc.set_binary_blob(bytes(b.blob))
    path.parent.mkdir(parents=True, exist_ok=True)
    doc.save_binary(str(path))
    return [path]
