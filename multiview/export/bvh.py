"""BVH motion files with the SMPL skeleton (24 joints, SMPL's names and tree).

One file per person and run of valid frames. Conventions written:

* Frame: ``y-up`` by default (SMPL's canonical frame, what Blender's and most BVH importers
  expect), or ``z-up`` (mvfuse's world). Units: **metres** (import with scale 1 in Blender;
  tools expecting centimetres need a scale of 100).
* Skeleton: the person's rest (T-pose) joints from the body model and the person's shape;
  ``OFFSET`` of a joint = its rest position minus its parent's; the root's ``OFFSET`` is zero
  and its six channels carry the root joint's position. Leaf joints (feet, head, hands) end
  in an ``End Site`` half a bone further along their bone.
* Channels: ``Zrotation Yrotation Xrotation`` in degrees, meaning the local rotation
  ``R = Rz(z) Ry(y) Rx(x)`` (intrinsic Z-Y-X; scipy's ``as_euler("ZYX")``), the same local
  rotation the body model applies to the joint. Hands (22, 23) stay at zero.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from scipy.spatial.transform import Rotation

from fusion_model.body import BodyModel
from fusion_model.rotations import axis_angle_to_matrix
from fusion_model.skeleton import JOINT_NAMES, NUM_JOINTS, PARENTS
from multiview.export._common import frame_from_world, person_betas, reframe_root, rest_joints, segment_paths
from multiview.result import Result

_CHILDREN = {j: [c for c in range(NUM_JOINTS) if PARENTS[c] == j] for j in range(NUM_JOINTS)}


def _hierarchy(offsets: np.ndarray) -> list[str]:
    lines: list[str] = ["HIERARCHY"]

    def emit(j: int, depth: int) -> None:
        pad = "\t" * depth
        head = "ROOT" if j == 0 else "JOINT"
        lines.append(f"{pad}{head} {JOINT_NAMES[j]}")
        lines.append(f"{pad}{{")
        o = offsets[j]
        lines.append(f"{pad}\tOFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}")
        if j == 0:
            lines.append(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition Zrotation Yrotation Xrotation")
        else:
            lines.append(f"{pad}\tCHANNELS 3 Zrotation Yrotation Xrotation")
        if _CHILDREN[j]:
            for c in _CHILDREN[j]:
                emit(c, depth + 1)
        else:
            e = 0.5 * offsets[j]
            lines.extend([f"{pad}\tEnd Site", f"{pad}\t{{", f"{pad}\t\tOFFSET {e[0]:.6f} {e[1]:.6f} {e[2]:.6f}",
                          f"{pad}\t}}"])
        lines.append(f"{pad}}}")

    emit(0, 0)
    return lines


def _order() -> list[int]:
    """Joints in the depth-first order the hierarchy lists them (the order of the channels)."""
    out: list[int] = []

    def walk(j: int) -> None:
        out.append(j)
        for c in _CHILDREN[j]:
            walk(c)

    walk(0)
    return out


def write_bvh(result: Result, out: str | Path, body_model: BodyModel, *, frame: str = "y-up") -> list[Path]:
    """Write every person's valid runs as BVH files (see module doc); returns the paths."""
    M = frame_from_world(frame)
    order = _order()
    paths = []
    for p, a, b, path in segment_paths(Path(out), result):
        betas = person_betas(result, p, a, b)
        rest = rest_joints(body_model, betas)  # canonical (y-up) frame
        # The rest skeleton is posed by the body model in its canonical frame; a z-up file
        # keeps the same skeleton and puts the frame change into the root rotation.
        offsets = np.zeros((NUM_JOINTS, 3))
        for j in range(1, NUM_JOINTS):
            offsets[j] = rest[j] - rest[PARENTS[j]]
        orient, transl = reframe_root(result.global_orient[p, a:b], result.transl[p, a:b], rest[0], M)
        rots = np.zeros((b - a, NUM_JOINTS, 3))
        rots[:, 0] = orient
        rots[:, 1:22] = result.body_pose[p, a:b]
        mats = axis_angle_to_matrix(torch.as_tensor(rots)).numpy()
        euler = Rotation.from_matrix(mats.reshape(-1, 3, 3)).as_euler("ZYX", degrees=True).reshape(b - a, NUM_JOINTS, 3)
        root_pos = rest[0] + transl
        lines = _hierarchy(offsets)
        lines += ["MOTION", f"Frames: {b - a}", f"Frame Time: {1.0 / result.fps if result.fps > 0 else 0.0:.8f}"]
        for t in range(b - a):
            vals = [*root_pos[t]] + [v for j in order for v in euler[t, j]]
            lines.append(" ".join(f"{v:.6f}" for v in vals))
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text("\n".join(lines) + "\n")
        paths.append(path)
    return paths
