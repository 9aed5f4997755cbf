"""Random SMPL-sized body-model arrays, for benchmarks and tests when no real model is at hand.

Not a body shape: a point cloud grouped around a random 24-joint skeleton with
SMPL's tree, sizes and sparsity pattern (each vertex skinned by its joint and
that joint's parent), so timings and skinning locality match a real model.
"""

from __future__ import annotations

import numpy as np

from fusion_model.body.arrays import NUM_POSE_BASIS, BodyArrays
from fusion_model.skeleton import NUM_JOINTS, PARENTS

__all__ = ["random_body_arrays"]


def random_body_arrays(
    num_vertices: int = 6890,
    num_faces: int = 13776,
    num_betas: int = 10,
    seed: int = 0,
    pose_corrective_density: float = 1.0,
) -> BodyArrays:
    """Random arrays with SMPL's sizes (defaults: 6890 vertices, 13776 faces, 10 betas); ``kind="random"``.

    ``pose_corrective_density`` is the share of non-zero ``posedirs`` entries
    (SMPL's are dense: 1.0).
    """
    rng = np.random.default_rng(seed)
    V = num_vertices
    joints = np.zeros((NUM_JOINTS, 3))
    for j in range(1, NUM_JOINTS):
        joints[j] = joints[PARENTS[j]] + rng.normal(scale=0.12, size=3)
    owner = np.arange(V) % NUM_JOINTS  # every joint owns vertices
    v_template = joints[owner] + rng.normal(scale=0.04, size=(V, 3))
    weights = np.zeros((V, NUM_JOINTS))
    share = rng.uniform(0.5, 1.0, size=V)
    parent = np.array([max(PARENTS[j], 0) for j in owner])
    weights[np.arange(V), owner] = share
    weights[np.arange(V), parent] += 1.0 - share
    J_regressor = np.zeros((NUM_JOINTS, V))
    J_regressor[owner, np.arange(V)] = 1.0
    J_regressor /= J_regressor.sum(axis=1, keepdims=True)
    posedirs = rng.normal(scale=0.002, size=(V, 3, NUM_POSE_BASIS))
    if pose_corrective_density < 1.0:
        posedirs *= rng.random(posedirs.shape) < pose_corrective_density
    return BodyArrays(
        v_template=v_template,
        faces=rng.integers(0, V, size=(num_faces, 3)).astype(np.int64),
        J_regressor=J_regressor,
        weights=weights,
        shapedirs=rng.normal(scale=0.01, size=(V, 3, num_betas)),
        posedirs=posedirs,
        parents=PARENTS,
        kind="random",
        source=f"random_body_arrays(seed={seed})",
        description="random SMPL-sized arrays for benchmarks and tests; not a body",
    )
