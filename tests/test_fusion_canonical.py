"""Canonical frame: invariant to rotating the whole scene about z and to translating it."""

import numpy as np
import pytest
import torch
from _fusion_helpers import synth_batch, untrained_model

from fusion_model.canonical import canonicalize, yaw_rotation


def _moved(points, R, t, yaw, shift):
    """The same scene rotated by ``yaw`` about world z and shifted: bodies and cameras together."""
    Q = yaw_rotation(torch.tensor(yaw, dtype=points.dtype))
    s = torch.as_tensor(shift, dtype=points.dtype)
    pts = points @ Q.T + s
    # Cameras: x_cam = R x + t = R Q^T (x' - s) + t, so R' = R Q^T, t' = t - R' s.
    R2 = R @ Q.T
    t2 = t - torch.einsum("bvij,j->bvi", R2, s)
    return pts, R2, t2


@pytest.mark.parametrize("yaw,shift", [(0.7, (1.0, -2.0, 0.0)), (-2.5, (0.0, 0.0, 0.3)), (np.pi, (3.0, 3.0, 0.0))])
def test_network_input_invariant_to_scene_yaw_and_translation(yaw, shift):
    m = untrained_model()
    b = synth_batch(8)
    reg = m.regressor[1:3]
    a = canonicalize(b.points, b.mask, reg)
    pts2, R2, t2 = _moved(b.points, b.R, b.t, yaw, shift)
    c = canonicalize(pts2, b.mask, reg)
    torch.testing.assert_close(c.points, a.points, atol=2e-5, rtol=0)
    # ... and so the fused body is the same body, moved with the scene.
    with torch.no_grad():
        f1 = m.fuse_world(b.points, b.R, b.t, b.mask)
        f2 = m.fuse_world(pts2, R2, t2, b.mask)
    Q = yaw_rotation(torch.tensor(yaw))
    torch.testing.assert_close(f2.joints, f1.joints @ Q.T + torch.tensor(shift), atol=1e-4, rtol=0)
    torch.testing.assert_close(f2.global_orient, Q @ f1.global_orient, atol=1e-4, rtol=0)


def test_canonical_frame_puts_hip_axis_on_x_and_centroids_at_origin():
    m = untrained_model()
    b = synth_batch(8, views=3)
    can = canonicalize(b.points, b.mask, m.regressor[1:3])
    torch.testing.assert_close(can.points.mean(2), torch.zeros(8, 3, 3), atol=1e-5, rtol=0)
    hips = torch.einsum("jn,bvnc->bvjc", m.regressor[1:3], can.points)
    axis = (hips[:, :, 0] - hips[:, :, 1]).sum(1)
    assert torch.all(axis[:, 0] > 0)
    torch.testing.assert_close(axis[:, 1], torch.zeros(8), atol=1e-5, rtol=0)
    # The rotation is about z only: gravity stays along -z.
    torch.testing.assert_close(can.canon_from_world[:, 2], torch.tensor([0.0, 0, 1]).expand(8, 3))


def test_masked_views_do_not_change_the_frame():
    m = untrained_model()
    b = synth_batch(4, views=2)
    mask = torch.tensor([[True, False]] * 4)
    garbage = b.points.clone()
    garbage[:, 1] = 1e3
    a = canonicalize(b.points, mask, m.regressor[1:3])
    c = canonicalize(garbage, mask, m.regressor[1:3])
    torch.testing.assert_close(a.points, c.points)
    assert torch.all(c.points[:, 1] == 0)


def test_camera_mode_uses_each_views_camera_axes():
    m = untrained_model()
    b = synth_batch(4, views=2)
    can = canonicalize(b.points, b.mask, m.regressor[1:3], frame="camera", cam_R=b.R)
    centred = b.points - b.points.mean(2, keepdim=True)
    want = torch.einsum("bvij,bvnj->bvni", b.R, centred)
    torch.testing.assert_close(can.points, want)
    torch.testing.assert_close(can.canon_from_world, b.R[:, 0])
    with pytest.raises(ValueError, match="cam_R"):
        canonicalize(b.points, b.mask, m.regressor[1:3], frame="camera")
