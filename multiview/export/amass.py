"""AMASS-style ``.npz`` motion files, for retargeting tools that read AMASS.

One file per person and run of valid frames (see :func:`multiview.export._common.segment_paths`):

=====================  ==================  ===================================================
key                    shape               meaning
=====================  ==================  ===================================================
``poses``              [T, 156] or [T, 72]  axis-angle, radians: root (3), joints 1..21 (63), then
                                           zeros for the hands: SMPL-H's 30 finger joints (90,
                                           ``layout="smplh"``, AMASS's own layout) or SMPL's two
                                           hand joints (6, ``layout="smpl"``)
``trans``              [T, 3]              metres, SMPL translation (root joint = J0(betas) + trans)
``betas``              [S]                 the person's shape, the body model's S coefficients
``mocap_framerate``    float               frames per second
``gender``             str                 ``"neutral"`` (mvfuse fits one neutral model)
``mvfuse_frame``       str                 ``"z-up"`` or ``"y-up"``, the frame written (below)
``mvfuse_body_model``  str                 body model kind and fingerprint (``mvfuse-standin:...``)
``mvfuse_person_id``   int                 the result's identity
``mvfuse_start_time``  float               seconds, timestamp of the first frame
=====================  ==================  ===================================================

Frame. AMASS's released motions are **z-up** (their meshes stand along +z; tools that want
SMPL's y-up rotate by -90 degrees about x when loading). mvfuse's world is z up as well, so
the default ``frame="z-up"`` writes the world-frame root unchanged. ``frame="y-up"`` writes
SMPL's canonical frame instead (``fusion_model.frames``: ``x_yup = WORLD_FROM_SMPL^T x_world``)
for tools that take poses in SMPL's own frame. Either way the root orientation and ``trans``
change together so that the body model reproduces the same joints in that frame.

Shape. ``betas`` are the stand-in's or the user's SMPL coefficients, whichever body model the
result was made with (``mvfuse_body_model``); they are not interchangeable.

Reading back: :func:`fusion_model.synth.amass.read_amass`, the loader that also feeds AMASS
poses to the synthetic training data, reads these files (it takes AMASS's z-up convention, so
give it z-up files).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from fusion_model.body import BodyModel
from multiview.export._common import frame_from_world, person_betas, reframe_root, rest_joints, segment_paths
from multiview.result import Result

LAYOUTS = {"smplh": 156, "smpl": 72}


def write_amass(result: Result, out: str | Path, body_model: BodyModel, *, frame: str = "z-up",
                layout: str = "smplh") -> list[Path]:
    """Write every person's valid runs as AMASS-style ``.npz`` files; returns the paths."""
    if layout not in LAYOUTS:
        raise ValueError(f"layout must be one of {sorted(LAYOUTS)}, got '{layout}'")
    M = frame_from_world(frame)
    paths = []
    for p, a, b, path in segment_paths(Path(out), result):
        betas = person_betas(result, p, a, b)
        root = rest_joints(body_model, betas)[0]
        orient, transl = reframe_root(result.global_orient[p, a:b], result.transl[p, a:b], root, M)
        poses = np.zeros((b - a, LAYOUTS[layout]), dtype=np.float64)
        poses[:, :3] = orient
        poses[:, 3:66] = result.body_pose[p, a:b].reshape(b - a, 63)
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez(
            path, poses=poses, trans=transl, betas=betas, mocap_framerate=np.float64(result.fps),
            gender=np.array("neutral"), mvfuse_frame=np.array(frame),
            mvfuse_body_model=np.array(f"{result.body_model}:{result.body_fingerprint}"),
            mvfuse_person_id=np.int64(result.person_ids[p]),
            mvfuse_start_time=np.float64(result.timestamps[a]),
        )
        paths.append(path)
    return paths
