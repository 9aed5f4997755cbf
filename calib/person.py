"""Rig calibration from people: camera poses from monocular 3D bodies and their 2D keypoints, no board.

Every monocular body prediction (SAM 3D Body) is a metric 3D body in its camera's frame whose 2D
keypoints are consistent with it, so a person moving through the space is a calibration object
that every camera sees at once. Pipeline (intrinsics given; poses ``cam_from_world``,
``x_cam = R x_world + t``; the world is fixed at the end):

1. **Pairwise first estimate.** For every camera pair and every synchronised frame, each pair of
   detections (person p in camera a, person q in camera b) gives a candidate ``b_from_a`` by rigid
   alignment (Kabsch) of the two monocular bodies' keypoints. The correct candidates agree over
   frames; left/right swaps, badly predicted frames and wrong person pairs do not. The consensus is
   the medoid of the candidates, then the inliers around it are averaged (chordal rotation mean,
   median translation) and, per frame, detections are matched one-to-one (Hungarian) among the
   inliers: that is the cross-view association, so every person is used, not only the first.
2. **Camera graph.** A maximum spanning tree over the pairs (weight: frames that agree) gives the
   first poses (``calib.extrinsics.spanning_tree``, the board calibration's own); cameras that never
   see a person at the same time as the main group are reported with the reason.
3. **Adjustment** (:func:`adjust_with_bodies`, Cauchy loss) over the 2D keypoints and the
   monocular bodies' shape: one 3D point per keypoint per person per frame, all camera poses free
   but the reference, intrinsics fixed; two passes, the second with each keypoint's noise level
   re-measured at the first's optimum (``refine="colmap"``: pycolmap's 2D-only adjustment).
4. **Scale** from the predictions' own depth (median ratio of monocular to triangulated depth), or
   from a known standing height: the person's height in the rig's units from the triangulated bone
   lengths and the predictions' own height-to-bones ratio (``calib.person_height``).
5. **World frame** from the body (``calib.person_world``): z up from the floor plane through the
   soles' contact points over time (the lowest surface point of the lower foot, from the
   monocular surfaces; for a walk along a line: the floor's tilt along the walk, across it the tilt
   that puts the mean pelvis over the mean of the feet; the torso's axis when the feet do not
   span a plane), floor at z = 0 (lowest surface point under the
   feet when surface points are given), origin under the person's mean position, x toward camera 0
   in the floor plane (``world_origin = "floor"``).

This module knows no body model: keypoints are plain arrays, and the few body parts it needs
(feet, head, torso) are index tuples whose defaults are SMPL's 24-joint order.
"""

from __future__ import annotations

import time
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment

from calib.camera import CalibrationError, Camera
from calib.extrinsics import Edge, Pose, _cam_from_ref, _inv, chordal_mean, rotation_angle_deg, spanning_tree
from calib.person_height import CHAIN_KEYPOINTS, chain_length, standing_height_from_bones
from calib.person_world import world_up
from calib.rig import Rig
from calib.triangulate import triangulate

# SMPL 24-joint order (fusion_model.skeleton.JOINT_NAMES); repeated here because calib does not
# import fusion_model.
SMPL_FEET = (7, 8, 10, 11)   # ankles, feet
SMPL_SOLES = (10, 11)  # the feet joints (toe bases): the lowest keypoints of a standing foot
SMPL_HEAD = 15
SMPL_PELVIS = 0
SMPL_NECK = 12


class PersonCalibrationError(CalibrationError):
    """People cannot calibrate the rig (no camera pair sees a person at the same time, ...)."""


def _check(arr: np.ndarray, shape: Sequence[int | None], what: str) -> np.ndarray:
    a = np.asarray(arr)
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape)):
        want = ["*" if s is None else s for s in shape]
        raise PersonCalibrationError(f"{what}: expected shape {want}, got {list(a.shape)}")
    return a


@dataclass(frozen=True)
class PersonDetections:
    """One camera's monocular people over a synchronised timeline of T frames.

    Frame ``t`` of every camera is the same instant (synchronise first, e.g. ``multiview.sync``).
    Person slots are the detector's list order (not identities).

    Attributes:
        points_cam: ``(T, P, K, 3)`` monocular 3D keypoints, camera frame (OpenCV axes), metres.
        keypoints_px: ``(T, P, K, 2)`` 2D keypoints, distorted pixels, same keypoint order.
        valid: ``(T, P)`` bool, a person is present in that slot.
        surface_cam: optional ``(T, P, M, 3)`` points of the monocular surface (mesh vertices,
            camera frame, metres) used to find the floor under the feet and the top of the head.
        keypoint_valid: optional ``(T, P, K)`` bool, keypoints to use (default all).
        standing_height_m: optional ``(T, P)`` each prediction's own standing height (sole to top
            of head at rest, metres, from its body shape; NaN where unknown): with ``--height`` it
            converts the person's triangulated bone lengths into a standing height
            (:mod:`calib.person_height`).
    """

    points_cam: np.ndarray
    keypoints_px: np.ndarray
    valid: np.ndarray
    surface_cam: np.ndarray | None = None
    keypoint_valid: np.ndarray | None = None
    standing_height_m: np.ndarray | None = None

    def __post_init__(self) -> None:
        p = _check(np.asarray(self.points_cam, np.float64), (None, None, None, 3), "points_cam")
        T, P, K, _ = p.shape
        object.__setattr__(self, "points_cam", p)
        object.__setattr__(self, "keypoints_px",
                           _check(np.asarray(self.keypoints_px, np.float64), (T, P, K, 2), "keypoints_px"))
        object.__setattr__(self, "valid", _check(np.asarray(self.valid, bool), (T, P), "valid"))
        if self.surface_cam is not None:
            object.__setattr__(self, "surface_cam",
                               _check(np.asarray(self.surface_cam, np.float64), (T, P, None, 3), "surface_cam"))
        kv = np.ones((T, P, K), bool) if self.keypoint_valid is None else _check(
            np.asarray(self.keypoint_valid, bool), (T, P, K), "keypoint_valid")
        if self.standing_height_m is not None:
            object.__setattr__(self, "standing_height_m",
                               _check(np.asarray(self.standing_height_m, np.float64), (T, P), "standing_height_m"))
        good = np.isfinite(p).all(-1) & np.isfinite(self.keypoints_px).all(-1)
        object.__setattr__(self, "keypoint_valid", kv & good & self.valid[..., None])

    @property
    def num_frames(self) -> int:
        return int(self.valid.shape[0])

    @property
    def num_keypoints(self) -> int:
        return int(self.points_cam.shape[2])


# -- 1. pairwise ---------------------------------------------------------------------------------
def kabsch(A: np.ndarray, B: np.ndarray, w: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Batched rigid fit ``B ~ R A + t`` (no scale).

    Written here rather than calling ``pycolmap.estimate_rigid3d`` per pair: it runs on thousands of
    candidate pairs at once (one batched SVD) and needs no RANSAC (the outliers are whole frames).

    Args:
        A, B: ``(*, K, 3)`` corresponding points. w: ``(*, K)`` weights (0 = unused), default 1.

    Returns:
        ``R (*, 3, 3)``, ``t (*, 3)`` and the weighted RMS residual ``(*,)`` in the points' unit.
    """
    w = np.ones(A.shape[:-1]) if w is None else w.astype(np.float64)
    ws = np.maximum(w.sum(-1, keepdims=True), 1e-12)
    ca = (A * w[..., None]).sum(-2) / ws
    cb = (B * w[..., None]).sum(-2) / ws
    A0, B0 = A - ca[..., None, :], B - cb[..., None, :]
    H = np.einsum("...ki,...kj->...ij", A0 * w[..., None], B0)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1
    D[..., 1, 1] = 1
    D[..., 2, 2] = d
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    t = cb - np.einsum("...ij,...j->...i", R, ca)
    res = B - (np.einsum("...ij,...kj->...ki", R, A) + t[..., None, :])
    rms = np.sqrt((np.sum(res**2, -1) * w).sum(-1) / ws[..., 0])
    return R, t, rms


@dataclass(frozen=True)
class PairEstimate:
    """Consensus ``b_from_a`` of one camera pair and the per-frame person matches behind it.

    Attributes:
        edge: the relative pose as a ``calib.extrinsics.Edge`` (``n_frames``: frames that agree).
        matches: ``(M, 3)`` int ``(frame, person slot in a, person slot in b)`` of the inliers.
        candidates: person pairs tried (all frames).
        rejected: candidates that disagreed with the consensus (swaps, bad frames, wrong people).
    """

    edge: Edge
    matches: np.ndarray
    candidates: int
    rejected: int


def pair_estimate(a: str, b: str, da: PersonDetections, db: PersonDetections, *, max_align_m: float = 0.15,
                  max_deg: float = 12.0, max_m: float = 0.4, min_keypoints: int = 6) -> PairEstimate | None:
    """Robust ``b_from_a`` from the frames where both cameras see people (``None``: no common frame).

    Args:
        max_align_m: candidates whose own rigid fit leaves more RMS than this are not the same person.
        max_deg, max_m: floors of the inlier thresholds around the medoid (rotation, translation);
            3x the median deviation is used when larger.
    """
    T = min(da.num_frames, db.num_frames)
    ts, ps, qs = [], [], []
    for t in range(T):
        for p in np.flatnonzero(da.valid[t]):
            for q in np.flatnonzero(db.valid[t]):
                ts.append(t)
                ps.append(p)
                qs.append(q)
    if not ts:
        return None
    ts, ps, qs = np.array(ts), np.array(ps), np.array(qs)
    w = da.keypoint_valid[ts, ps] & db.keypoint_valid[ts, qs]
    ok = w.sum(-1) >= min_keypoints
    R, t, rms = kabsch(da.points_cam[ts, ps], db.points_cam[ts, qs], w)
    ok &= rms <= max_align_m
    idx = np.flatnonzero(ok)
    if idx.size == 0:
        return None
    Rs, tt = R[idx], t[idx]
    # Medoid on at most 600 candidates (O(N^2)), then deviations of all from it.
    sub = idx if idx.size <= 600 else np.random.default_rng(0).choice(idx, 600, replace=False)
    Rsub = R[sub]
    cos = (np.einsum("aij,bij->ab", Rsub, Rsub) - 1) / 2
    dev = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    dt = np.linalg.norm(t[sub][:, None] - t[sub][None], axis=-1)
    score = np.median(dev / max_deg + dt / max_m, axis=1)
    m = sub[int(np.argmin(score))]
    d_rot = np.degrees(np.arccos(np.clip((np.einsum("aij,ij->a", Rs, R[m]) - 1) / 2, -1, 1)))
    d_t = np.linalg.norm(tt - t[m], axis=1)
    inl = (d_rot <= max(3 * np.median(d_rot), max_deg)) & (d_t <= max(3 * np.median(d_t), max_m))
    # One match per person per frame: Hungarian on the deviation among the inliers.
    keep = []
    cand = idx[inl]
    cost_all = d_rot[inl] / max_deg + d_t[inl] / max_m
    for f in np.unique(ts[cand]):
        sel = np.flatnonzero(ts[cand] == f)
        if sel.size == 1:
            keep.append(sel[0])
            continue
        pa, pb = np.unique(ps[cand][sel]), np.unique(qs[cand][sel])
        C = np.full((pa.size, pb.size), 1e9)
        for s in sel:
            C[np.searchsorted(pa, ps[cand][s]), np.searchsorted(pb, qs[cand][s])] = cost_all[s]
        r, c = linear_sum_assignment(C)
        for i, j in zip(r, c):
            if C[i, j] < 1e9:
                keep.append(next(s for s in sel if ps[cand][s] == pa[i] and qs[cand][s] == pb[j]))
    keep = cand[np.array(keep, dtype=np.int64)]
    Rm = chordal_mean(R[keep])
    # Translation with the mean rotation: centroid of b minus rotated centroid of a, per frame.
    wk = w[keep].astype(np.float64)
    ca = (da.points_cam[ts[keep], ps[keep]] * wk[..., None]).sum(1) / wk.sum(1, keepdims=True)
    cb = (db.points_cam[ts[keep], qs[keep]] * wk[..., None]).sum(1) / wk.sum(1, keepdims=True)
    tm = np.median(cb - ca @ Rm.T, axis=0)
    spread = float(np.median([rotation_angle_deg(Rm.T @ Ri) for Ri in R[keep]]))
    n_common = int(np.unique(ts).size)
    edge = Edge(a, b, Rm, tm, int(np.unique(ts[keep]).size), n_common, spread)
    return PairEstimate(edge, np.stack([ts[keep], ps[keep], qs[keep]], 1), int(ts.size), int(ts.size - keep.size))


# -- 3. bundle adjustment (pycolmap) ----------------------------------------------------------------
def _colmap_camera(c: Camera, camera_id: int):
    import pycolmap

    fx, fy, cx, cy = c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]
    if c.model == "fisheye":
        d = np.zeros(4)
        d[:c.dist.size] = c.dist
        return pycolmap.Camera(model="OPENCV_FISHEYE", width=c.width, height=c.height,
                               params=[fx, fy, cx, cy, *d], camera_id=camera_id)
    if c.dist.size == 0 or not np.any(c.dist):
        return pycolmap.Camera(model="PINHOLE", width=c.width, height=c.height, params=[fx, fy, cx, cy],
                               camera_id=camera_id)
    if c.dist.size > 8:
        raise PersonCalibrationError(f"camera '{c.name}': thin-prism/tilt distortion terms are not supported here")
    d = np.zeros(8)
    d[:c.dist.size] = c.dist
    return pycolmap.Camera(model="FULL_OPENCV", width=c.width, height=c.height, params=[fx, fy, cx, cy, *d],
                           camera_id=camera_id)


def bundle_adjust_points(cams: Sequence[Camera], poses: Sequence[Pose], points: np.ndarray,
                         obs: Sequence[tuple[int, int, np.ndarray]], *, loss_px: float = 3.0,
                         max_iterations: int = 100) -> tuple[list[Pose], np.ndarray]:
    """Refine camera poses and 3D points on 2D observations with pycolmap's bundle adjuster.

    The principal points and the observations are both passed in OpenCV's pixel convention
    (COLMAP's puts pixel centres at +0.5, but the same shift on both leaves the poses unchanged).

    Args:
        cams: intrinsics per camera (held fixed). poses: first ``cam_from_world`` per camera; camera 0
            is held fixed (the gauge; the scale stays free and is set afterwards).
        points: ``(N, 3)`` first 3D points, world frame.
        obs: ``(camera index, point index, uv (2,))`` per observation, OpenCV pixels.
        loss_px: Cauchy loss scale, pixels.

    Returns:
        Refined poses and points.
    """
    import pycolmap

    rec = pycolmap.Reconstruction()
    per_cam: list[list[tuple[int, np.ndarray]]] = [[] for _ in cams]
    for ci, pi, uv in obs:
        per_cam[ci].append((pi, uv))
    for i, c in enumerate(cams):
        rec.add_camera_with_trivial_rig(_colmap_camera(c, i + 1))
        pts2d = pycolmap.Point2DList([pycolmap.Point2D(xy=np.asarray(uv, float)) for _, uv in per_cam[i]])
        img = pycolmap.Image(name=c.name, points2D=pts2d, camera_id=i + 1, image_id=i + 1)
        rec.add_image_with_trivial_frame(img, pycolmap.Rigid3d(pycolmap.Rotation3d(poses[i][0]), poses[i][1]))
    pids = [rec.add_point3D(p, pycolmap.Track()) for p in points]
    for i in range(len(cams)):
        for j, (pi, _) in enumerate(per_cam[i]):
            rec.add_observation(pids[pi], pycolmap.TrackElement(i + 1, j))
    opts = pycolmap.BundleAdjustmentOptions()
    opts.refine_focal_length = opts.refine_principal_point = opts.refine_extra_params = False
    opts.print_summary = False
    opts.ceres.loss_function_type = pycolmap.LossFunctionType.CAUCHY
    opts.ceres.loss_function_scale = float(loss_px)
    opts.ceres.solver_options.max_num_iterations = int(max_iterations)
    opts.ceres.solver_options.num_threads = 1
    cfg = pycolmap.BundleAdjustmentConfig()
    for i in range(len(cams)):
        cfg.add_image(i + 1)
        cfg.set_constant_cam_intrinsics(i + 1)
    # Gauge: camera 0's pose and the scale (pycolmap holds two cameras' relative distance); the
    # scale is set afterwards from depth or height.
    cfg.fix_gauge(pycolmap.BundleAdjustmentGauge.TWO_CAMS_FROM_WORLD)
    pycolmap.create_default_bundle_adjuster(opts, cfg, rec).solve()
    out_poses = []
    for i in range(len(cams)):
        T = rec.image(i + 1).cam_from_world()
        out_poses.append((T.rotation.matrix(), np.asarray(T.translation, float)))
    return out_poses, np.array([rec.points3D[p].xyz for p in pids])


def _rv(R: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.Rodrigues(np.ascontiguousarray(R))[0].reshape(3)


def _rodrigues_batch(r: np.ndarray) -> np.ndarray:
    """``(N, 3)`` rotation vectors -> ``(N, 3, 3)`` matrices (Rodrigues' formula)."""
    th = np.linalg.norm(r, axis=1)
    k = r / np.maximum(th, 1e-12)[:, None]
    Kx = np.zeros((len(r), 3, 3))
    Kx[:, 0, 1], Kx[:, 0, 2], Kx[:, 1, 2] = -k[:, 2], k[:, 1], -k[:, 0]
    Kx = Kx - np.swapaxes(Kx, 1, 2)
    s, c = np.sin(th)[:, None, None], np.cos(th)[:, None, None]
    return np.eye(3) + s * Kx + (1 - c) * Kx @ Kx


def adjust_with_bodies(cams: Sequence[Camera], poses: Sequence[Pose], points: np.ndarray,
                       obs_cam: np.ndarray, obs_point: np.ndarray, obs_uv: np.ndarray, sigma_px: np.ndarray,
                       body_cam: np.ndarray, body_group: np.ndarray, body_points: np.ndarray, body_mask: np.ndarray,
                       sigma_m: np.ndarray, *, max_nfev: int = 40) -> tuple[list[Pose], np.ndarray]:
    """Bundle adjustment over 2D keypoints *and* the monocular bodies' shape, Cauchy loss.

    Residuals (each divided by its keypoint's noise level, so both kinds are unitless):

    * reprojection of every 3D point into every camera that saw it, pixels / ``sigma_px[k]``;
    * per camera and detection, the monocular body rotated into the world,
      ``(X_k - mean X) - R_c^T (m_k - mean m)``, metres / ``sigma_m[k]`` (its translation, i.e. the
      monocular depth, is left free).

    Why not pycolmap's adjuster alone: it has reprojection terms only, and the 2D keypoints of a
    monocular estimator are projections of its own 3D body, so they carry its rotation errors (10-20
    px on ankles and wrists); on a person walking in a 1-2 m area the 2D-only optimum lay 1.4-4.7 deg
    from the true relative rotation even when started from the truth (measured on synthetic
    captures, two cameras). The body term keeps the structure metric and well conditioned.
    Solved with ``scipy.optimize.least_squares`` (trust region, LSMR) on an analytic sparse Jacobian
    (OpenCV's ``projectPoints`` and ``Rodrigues`` derivatives). Camera 0 is held fixed; the scale is the bodies' (set afterwards).

    Args:
        cams: intrinsics per camera. poses: first ``cam_from_world`` per camera. points: ``(N, 3)``.
        obs_cam, obs_point, obs_uv: per 2D observation its camera, point index and pixel ``(2,)``.
        sigma_px: ``(n_obs,)`` noise of each observation, pixels.
        body_cam, body_group: ``(B,)`` camera and person-frame of each monocular detection.
        body_points: ``(B, K, 3)`` its keypoints, camera frame; body_mask ``(B, K)`` the ones used;
            person-frame ``g``'s keypoint ``k`` is point ``g * K + k``.
        sigma_m: ``(K,)`` noise of the body term per keypoint, metres.
    """
    from scipy.optimize import least_squares

    C = len(cams)
    B, K = body_mask.shape
    nc = 6 * (C - 1)
    x0 = np.concatenate([np.concatenate([_rv(poses[i][0]), poses[i][1]]) for i in range(1, C)] + [points.ravel()])
    ocs = [np.flatnonzero(obs_cam == c) for c in range(C)]
    wb = body_mask.astype(np.float64)
    nb = np.maximum(wb.sum(1), 1)
    mb = (body_points * wb[..., None]).sum(1) / nb[:, None]
    body_rel = (body_points - mb[:, None]) * wb[..., None]
    bsel = np.nonzero(body_mask)

    def unpack(x):
        rv = np.concatenate([np.zeros((1, 3)), x[:nc].reshape(-1, 6)[:, :3]])
        tt = np.concatenate([np.zeros((1, 3)), x[:nc].reshape(-1, 6)[:, 3:]])
        R = _rodrigues_batch(rv)
        R[0], tt[0] = poses[0][0], poses[0][1]
        return R, tt, x[nc:].reshape(-1, 3)

    def fun(x):
        R, tt, X = unpack(x)
        r1 = np.zeros((len(obs_cam), 2))
        for c in range(C):
            i = ocs[c]
            if i.size:
                r1[i] = cams[c].with_pose(R[c], tt[c]).project(X[obs_point[i]]) - obs_uv[i]
        r1 /= sigma_px[:, None]
        Xg = X.reshape(-1, K, 3)[body_group]  # (B, K, 3)
        mx = (Xg * wb[..., None]).sum(1) / nb[:, None]
        pred = np.einsum("bji,bkj->bki", R[body_cam], body_rel)  # R_c^T (m - mean m)
        r2 = ((Xg - mx[:, None]) - pred)[bsel] / sigma_m[bsel[1]][:, None]
        return np.concatenate([r1.ravel(), r2.ravel()])

    # Analytic sparse Jacobian. Reprojection rows: OpenCV's projectPoints derivatives (rvec, tvec;
    # the point through tvec: d/dX = d/dt R). Body rows: constant in the points, R_c^T's derivative
    # from cv2.Rodrigues for the camera.
    import cv2
    from scipy.sparse import csr_matrix

    n1 = 2 * len(obs_cam)
    nbr = len(bsel[0])
    shape = (n1 + 3 * nbr, x0.size)
    bm, bk = bsel
    # Body rows x points: constant.
    jj = np.broadcast_to(np.arange(K), (nbr, K))
    vmask = body_mask[bm]  # (M, K) the detection's valid keypoints j
    val = ((jj == bk[:, None]).astype(float) - 1.0 / nb[bm][:, None]) / sigma_m[bk][:, None]
    mm, jv = np.nonzero(vmask)
    aa = np.arange(3)
    body_rows = (n1 + 3 * mm[:, None] + aa).ravel()
    body_cols = (nc + 3 * (body_group[bm][mm] * K + jv)[:, None] + aa).ravel()
    body_vals = np.repeat(val[mm, jv], 3)
    bc = body_cam[bm]

    def jac(x):
        R, tt, X = unpack(x)
        rows, cols, vals = [body_rows], [body_cols], [body_vals]
        for c in range(C):
            i = ocs[c]
            cam = cams[c]
            rv = _rv(R[c])
            if i.size:
                pts = np.ascontiguousarray(X[obs_point[i]].reshape(-1, 1, 3))
                if cam.model == "fisheye":
                    _, J = cv2.fisheye.projectPoints(pts, rv, tt[c], cam.K, cam._dist4())
                    Jr, Jt = J[:, 8:11], J[:, 11:14]
                else:
                    _, J = cv2.projectPoints(pts, rv, tt[c], cam.K, cam.dist)
                    Jr, Jt = J[:, 0:3], J[:, 3:6]
                w = 1.0 / np.repeat(sigma_px[i], 2)[:, None]
                r2 = (2 * i[:, None] + np.arange(2)).ravel()
                dX = (Jt @ R[c]) * w
                rows.append(np.repeat(r2, 3))
                cols.append((nc + 3 * np.repeat(obs_point[i], 2)[:, None] + aa).ravel())
                vals.append(dX.ravel())
                if c > 0:
                    rows.append(np.repeat(r2, 6))
                    cols.append(np.tile(6 * (c - 1) + np.arange(6), r2.size))
                    vals.append((np.hstack([Jr, Jt]) * w).ravel())
            sel = np.flatnonzero(bc == c)
            if c > 0 and sel.size:
                Jrod = cv2.Rodrigues(rv)[1].reshape(3, 3, 3)  # [i, b, a] = d R[b, a] / d rv_i
                u = body_rel[bm[sel], bk[sel]]  # (S, 3)
                D = -np.einsum("iba,sb->sai", Jrod, u) / sigma_m[bk[sel]][:, None, None]  # (S, 3 rows a, 3 rv)
                rows.append(np.repeat((n1 + 3 * sel[:, None] + aa).ravel(), 3))
                cols.append(np.tile(6 * (c - 1) + aa, 3 * sel.size))
                vals.append(D.ravel())
        return csr_matrix((np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=shape)

    sol = least_squares(fun, x0, jac=jac, method="trf", loss="cauchy", f_scale=2.0, x_scale="jac",
                        tr_solver="lsmr", max_nfev=max_nfev, xtol=1e-10, ftol=1e-10)
    R, tt, X = unpack(sol.x)
    return [(R[c].copy(), tt[c].copy()) for c in range(C)], X.copy()


# -- result --------------------------------------------------------------------------------------------
@dataclass(frozen=True)
class PersonCalibration:
    """Outcome of :func:`calibrate_from_people`.

    Attributes:
        rig: the connected cameras with ``cam_from_world`` poses in the body's world frame (z up,
            floor at z = 0 when ``world_origin == "floor"``), metres.
        reference: the camera held fixed in the adjustment (the first connected one).
        rms_px: RMS reprojection error over the kept observations, pixels.
        camera_rms_px: per camera, RMS reprojection error, pixels.
        camera_observations: per camera, keypoint observations kept in the adjustment.
        camera_frames: per camera, frames with at least one kept observation.
        frames_used: frames with a person seen by 2+ connected cameras.
        points: keypoint 3D points triangulated (one per keypoint, person and frame).
        people_per_frame: most people matched across views in one frame.
        scale_source: ``"height"`` or ``"depth"``; scale: the factor applied to the adjusted rig.
        estimated_height_m: the person's standing height measured on the result (NaN if unknown).
        height_source: how it was measured: ``"bone lengths"`` (``calib.person_height``) or
            ``"head top"`` (a percentile of the head top's height above the floor).
        frame_heights_m: ``(F,)`` per person-frame, the head top's height above the floor, metres
            (before any ``height_m`` rescaling).
        up_source: ``"floor plane"`` (the feet over time), ``"floor along the walk, pelvis over the
            feet across it"`` (a walk along a line) or ``"body axis"`` (the torso).
        trajectory: ``(F, 3)`` world positions of the first keypoint (the pelvis) per used frame and person.
        motion_extent_m: ``(3,)`` spread (std) of the pelvis trajectory along its principal axes, metres.
        edges: the pairwise consensus poses; tree: spanning-tree ``(parent, child)`` names.
        pair_rejected: per pair ``"a-b"``, candidates rejected by the consensus (swaps, bad frames).
        dropped: observations dropped after the first adjustment.
        initial_rms_px: RMS error of the first estimate (before the adjustment), pixels.
        unconnected: cameras left out, with the reason.
        warnings: what to check or do (too little motion, ...).
        ba_seconds: wall time of the adjustment, seconds.
    """

    rig: Rig
    reference: str
    rms_px: float
    camera_rms_px: dict[str, float]
    camera_observations: dict[str, int]
    camera_frames: dict[str, int]
    frames_used: int
    points: int
    people_per_frame: int
    scale_source: str
    scale: float
    estimated_height_m: float
    frame_heights_m: np.ndarray
    up_source: str
    trajectory: np.ndarray
    motion_extent_m: np.ndarray
    edges: list[Edge]
    tree: list[tuple[str, str]]
    pair_rejected: dict[str, int]
    dropped: int
    initial_rms_px: float
    unconnected: dict[str, str]
    warnings: list[str] = field(default_factory=list)
    ba_seconds: float = 0.0
    height_source: str = "head top"

    def as_dict(self) -> dict:
        """JSON-ready summary (poses ``cam_from_world``, metres; errors in pixels)."""
        cams = []
        for c in self.rig:
            cams.append({"name": c.name, "width": c.width, "height": c.height, "K": c.K.tolist(),
                         "R_cam_from_world": c.R.tolist(), "t_cam_from_world": c.t.tolist(),
                         "center_world": c.center.tolist(), "rms_px": self.camera_rms_px[c.name],
                         "observations": self.camera_observations[c.name], "frames": self.camera_frames[c.name]})
        return {"world_origin": self.rig.world_origin, "reference_camera": self.reference, "rms_px": self.rms_px,
                "initial_rms_px": self.initial_rms_px, "frames_used": self.frames_used, "points": self.points,
                "people_per_frame": self.people_per_frame, "scale_source": self.scale_source, "scale": self.scale,
                "estimated_height_m": None if not np.isfinite(self.estimated_height_m) else self.estimated_height_m,
                "height_source": self.height_source,
                "up_source": self.up_source, "motion_extent_m": self.motion_extent_m.tolist(),
                "pair_rejected_candidates": self.pair_rejected, "dropped_observations": self.dropped,
                "unconnected": self.unconnected, "tree": [list(e) for e in self.tree], "warnings": self.warnings,
                "bundle_adjustment_s": self.ba_seconds, "cameras": cams}


def _surface_offsets(persons: list[tuple[int, list[tuple[int, int]]]], detections: Sequence[PersonDetections],
                     poses: Sequence[Pose], keypoints: Sequence[int], direction: np.ndarray,
                     radius_m: float = 0.25) -> np.ndarray | None:
    """Per row and keypoint, the vector from the keypoint to its part's surface point farthest along
    ``direction``: the lowest point of a foot (the floor contact), the top of the head.

    Why the soles' surface and not their joints: the foot touches the floor at its lowest surface
    point, and a joint's height above the floor changes with the foot's pitch (on the CMU dance the
    toe joints range over 8 cm); where the pitch goes with the place, a plane through the joints
    tilts (1.1 deg on the dance's error-free capture, 0.8 through the lowest surface points). The
    offset comes from each view's monocular body (the shape of its foot is good, its depth is not
    needed), turned into the reference orientation; the median over the row's views. A part's
    vertices are those nearer its keypoint than the others' in ``keypoints``, within ``radius_m``;
    which one is farthest along ``direction`` hardly depends on a degree of it.

    Returns:
        ``(N, len(keypoints), 3)`` metres, NaN where no view has a surface; ``None`` when no
        detection has one.
    """
    if all(d.surface_cam is None for d in detections):
        return None
    ks = np.asarray(keypoints)
    out = np.full((len(persons), len(ks), 3), np.nan)
    for pi, (t, members) in enumerate(persons):
        per_view = []
        for ci, s in members:
            d = detections[ci]
            if d.surface_cam is None:
                continue
            R = poses[ci][0]
            S, kp = d.surface_cam[t, s], d.points_cam[t, s, ks]
            with np.errstate(invalid="ignore"):
                dist = np.where(d.keypoint_valid[t, s, ks][None], np.linalg.norm(S[:, None] - kp[None], axis=-1),
                                np.inf)  # (V, len(ks)); a missing keypoint owns no vertex
            part, h = np.argmin(dist, axis=1), S @ (R @ direction)
            off = np.full((len(ks), 3), np.nan)
            for j in range(len(ks)):
                mine = np.flatnonzero((part == j) & (dist[:, j] < radius_m))
                if mine.size:
                    off[j] = (S[mine[np.argmax(h[mine])]] - kp[j]) @ R
            per_view.append(off)
        if per_view:
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # a part no view has
                out[pi] = np.nanmedian(np.stack(per_view), axis=0)
    return out


def merge_split_people(persons: list[tuple[int, list[tuple[int, int]]]], detections: Sequence[PersonDetections],
                       cameras: Sequence[Camera], pelvis_keypoint: int, max_m: float = 0.3
                       ) -> list[tuple[int, list[tuple[int, int]]]]:
    """One person per place: a frame's clusters whose cameras differ and whose pelvises meet are merged.

    The pairwise inlier tests reject a match whose monocular relative pose is far from the pair's
    medoid (a large depth or rotation error in one view), so one person's views can fall into two
    clusters of one frame, each consistent on its own. Counted as two people, they turn the
    one-person rules (the height from the bone chain, the lower foot over neighbouring frames) off
    for the whole capture: on the benchmark's 4-camera dance, 2 of 6 error draws had one such frame,
    and their ``--height`` scale came from the head top, 1.7 and 2.3 % off (0.06 and 0.18 %
    merged; ``benchmarks/person_calib.py --error-draws``). Two people's pelvises cannot be closer
    than about their own width, so clusters with disjoint cameras whose pelvises, triangulated
    from the first poses, lie within ``max_m`` are the same person.

    Args:
        persons: per cluster ``(frame, [(camera index, detection slot), ...])``, sorted by frame.
        detections: per camera index, its detections. cameras: per camera index, the first poses.
        pelvis_keypoint: the keypoint triangulated to place each cluster.
        max_m: merge distance, in the first poses' unit (metres).

    Returns:
        The clusters, merged, in the same order.
    """
    px = np.full((len(cameras), len(persons), 2), np.nan)
    for pi, (t, members) in enumerate(persons):
        for ci, s in members:
            if detections[ci].keypoint_valid[t, s, pelvis_keypoint]:
                px[ci, pi] = detections[ci].keypoints_px[t, s, pelvis_keypoint]
    where = triangulate(list(cameras), px).points
    out: list[tuple[int, list[tuple[int, int]]]] = []
    start = 0
    for end in range(1, len(persons) + 1):
        if end < len(persons) and persons[end][0] == persons[start][0]:
            continue
        merged: list[tuple[list[tuple[int, int]], np.ndarray]] = []
        for pi in range(start, end):
            members, X = persons[pi][1], where[pi]
            for m in merged:
                if {c for c, _ in m[0]}.isdisjoint(c for c, _ in members) and np.linalg.norm(m[1] - X) <= max_m:
                    m[0].extend(members)
                    break
            else:
                merged.append((list(members), X))
        out.extend((persons[start][0], sorted(m)) for m, _ in merged)
        start = end
    return out


def _unconnected(names: Sequence[str], group: Sequence[str], dets: Mapping[str, PersonDetections],
                 pairs: Mapping[tuple[str, str], PairEstimate | None]) -> dict[str, str]:
    out = {}
    for n in names:
        if n in group:
            continue
        seen = int(dets[n].valid.any(1).sum())
        if not seen:
            out[n] = "no person detected in any frame"
            continue
        partners = [b if a == n else a for (a, b), e in pairs.items() if e is not None and n in (a, b)]
        if not partners:
            out[n] = (f"sees a person in {seen} frame(s), but never a consistent body at the same time as "
                      f"another camera (main group: {', '.join(group)})")
        else:
            out[n] = (f"agrees only with {', '.join(partners)}, a group never seeing a person at the same time "
                      f"as the main group ({', '.join(group)})")
    return out


def _rms_per(res: np.ndarray, labels: np.ndarray, n: int) -> list[float]:
    return [float(np.sqrt(np.mean(res[labels == i] ** 2))) if np.any(labels == i) else float("nan")
            for i in range(n)]


def calibrate_from_people(cameras: Sequence[Camera], detections: Mapping[str, PersonDetections], *,
                          height_m: float | None = None, foot_keypoints: Sequence[int] = SMPL_FEET,
                          floor_keypoints: Sequence[int] = SMPL_SOLES, min_floor_spread_m: float = 0.1,
                          head_keypoint: int = SMPL_HEAD, pelvis_keypoint: int = SMPL_PELVIS,
                          neck_keypoint: int = SMPL_NECK, loss_px: float = 3.0,
                          min_motion_m: float = 0.25, require_all: bool = False,
                          refine: str = "bodies", use_both_feet: bool = True,
                          height_percentile: float = 90.0, across_walk: str = "auto",
                          min_walk_width_m: float = 0.1) -> PersonCalibration:
    """Camera poses of ``cameras`` from people seen by them (see module doc).

    Args:
        cameras: intrinsics per camera (their poses are ignored); the first connected camera is the
            adjustment's reference.
        detections: per camera name, its :class:`PersonDetections` on one shared timeline.
        height_m: the person's standing height (sole to top of head), metres: sets the scale. With
            one person per frame and detections that carry ``standing_height_m``, the height
            measured in the rig's units is its bone chain's (``calib.person_height``); else (or with
            several people: the tallest is taken to be that height) the ``height_percentile`` of the
            head top above the floor. ``None``: scale from the predictions' depth.
        foot_keypoints, head_keypoint, pelvis_keypoint, neck_keypoint: keypoint indices of those
            parts (defaults: SMPL's 24 joints).
        floor_keypoints: the keypoints nearest the sole; per frame the lower one is taken to stand
            on the floor, and a plane through them over time gives up.
        min_floor_spread_m: the floor plane is used when those points spread at least this much (std,
            metres) along their main axis; else up is the torso's mean axis (warned).
        loss_px: Cauchy loss scale of the 2D-only (``refine="colmap"``) adjustment, pixels.
        min_motion_m: warn when the pelvis trajectory spreads less than this (std along its first
            principal axis, metres): the person hardly moved and the poses are poorly constrained.
        require_all: raise if a camera cannot be connected.
        height_percentile: without bone lengths to go by, the standing height is this percentile
            over frames of the head top's height above the floor (upright frames are the tallest; a
            high percentile also adds the per-frame noise).
        use_both_feet: fit the floor to every sole keypoint near the plane of the lower ones (both
            feet in double support), not only the lower foot per frame.
        across_walk: ``"floor"``: up is the floor plane's normal; ``"pelvis"``: up keeps the floor
            plane's tilt along the walking direction (the pelvis trajectory's main axis) and across
            it tilts so the mean pelvis stands over the mean of the foot keypoints; ``"auto"``: the
            pelvis when the pelvis trajectory is narrower than ``min_walk_width_m`` (std across its
            main axis, metres: a walk along a line), else the floor.
        refine: ``"bodies"`` (default: :func:`adjust_with_bodies`, 2D keypoints and the monocular
            bodies' shape), ``"colmap"`` (pycolmap's 2D-only bundle adjustment, for keypoints from an
            independent 2D detector) or ``"none"`` (the pairwise first estimate).

    Returns:
        :class:`PersonCalibration`.
    """
    if across_walk not in ("auto", "floor", "pelvis"):
        raise ValueError(f"across_walk must be 'auto', 'floor' or 'pelvis', got '{across_walk}'")
    names = [c.name for c in cameras]
    missing = sorted(set(names) - set(detections))
    if missing:
        raise PersonCalibrationError(f"no detections for camera(s) {missing}; got {sorted(detections)}")
    by_name = {c.name: c for c in cameras}
    K = {detections[n].num_keypoints for n in names}
    if len(K) != 1:
        raise PersonCalibrationError(f"cameras have different keypoint counts {sorted(K)}: use one keypoint set")
    pairs: dict[tuple[str, str], PairEstimate | None] = {}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            pairs[(a, b)] = pair_estimate(a, b, detections[a], detections[b])
    edges = [p.edge for p in pairs.values() if p is not None and p.edge.n_frames >= 3]
    group, parent = spanning_tree(names, edges)
    unconnected = _unconnected(names, group, detections, pairs)
    if len(group) < 2:
        raise PersonCalibrationError("no two cameras see a person consistently at the same time: "
                                     + "; ".join(f"{n}: {r}" for n, r in unconnected.items()))
    if require_all and unconnected:
        raise PersonCalibrationError("cameras not connected: " + "; ".join(f"{n}: {r}" for n, r in unconnected.items()))
    cam_from_ref = _cam_from_ref(group, parent)
    gi = {n: i for i, n in enumerate(group)}

    # Cross-view association per frame: union-find over the inlier matches of every pair in the group.
    parent_of: dict[tuple[int, int, int], tuple[int, int, int]] = {}

    def find(x):
        while parent_of.setdefault(x, x) != x:
            parent_of[x] = parent_of[parent_of[x]]
            x = parent_of[x]
        return x

    for (a, b), pe in pairs.items():
        if pe is None or a not in gi or b not in gi:
            continue
        for t, p, q in pe.matches:
            ra, rb = find((int(t), gi[a], int(p))), find((int(t), gi[b], int(q)))
            if ra != rb:
                parent_of[ra] = rb
    clusters: dict[tuple[int, int, int], list[tuple[int, int, int]]] = {}
    for x in list(parent_of):
        clusters.setdefault(find(x), []).append(x)
    persons = []  # (frame, [(cam idx, slot), ...])
    for members in clusters.values():
        cams_in = [m[1] for m in members]
        if len(set(cams_in)) != len(cams_in) or len(members) < 2:
            continue  # two detections of one camera linked: ambiguous, left out
        persons.append((members[0][0], sorted((m[1], m[2]) for m in members)))
    persons.sort()
    if not persons:
        raise PersonCalibrationError("no person matched across cameras")
    Kp = next(iter(K))
    cams = [by_name[n] for n in group]
    poses0 = [cam_from_ref[n] for n in group]
    persons = merge_split_people(persons, [detections[n] for n in group],
                                 [c.with_pose(*p) for c, p in zip(cams, poses0)], pelvis_keypoint)

    # First 3D points: the monocular keypoints of every view in the reference frame, averaged.
    pts0 = np.zeros((len(persons), Kp, 3))
    cnt = np.zeros((len(persons), Kp))
    obs_c, obs_p, obs_uv = [], [], []
    for pi, (t, members) in enumerate(persons):
        for ci, s in members:
            d = detections[group[ci]]
            R, tr = _inv(poses0[ci])
            kv = d.keypoint_valid[t, s]
            pts0[pi, kv] += d.points_cam[t, s, kv] @ R.T + tr
            cnt[pi, kv] += 1
            for k in np.flatnonzero(kv):
                obs_c.append(ci)
                obs_p.append(pi * Kp + k)
                obs_uv.append(d.keypoints_px[t, s, k])
    pts0 = (pts0 / np.maximum(cnt, 1)[..., None]).reshape(-1, 3)
    obs_c, obs_p, obs_uv = np.array(obs_c), np.array(obs_p), np.array(obs_uv)
    # Better first points where two views see them: DLT from the first poses (monocular depth is the
    # least reliable part of a prediction, the 2D keypoints the most).
    px = np.full((len(cams), len(pts0), 2), np.nan)
    px[obs_c, obs_p] = obs_uv
    tri = triangulate([c.with_pose(*p) for c, p in zip(cams, poses0)], px, max_reprojection_error=20.0)
    good = np.isfinite(tri.points).all(-1)
    pts0[good] = tri.points[good]
    # Points seen by one camera only constrain nothing: leave them out.
    n_views = np.bincount(obs_p, minlength=len(pts0))
    keep = n_views[obs_p] >= 2

    def residuals(poses, pts, sel):
        out = np.zeros((sel.sum(), 2))
        idx = np.flatnonzero(sel)
        for ci, c in enumerate(cams):
            m = obs_c[idx] == ci
            if m.any():
                cam = c.with_pose(*poses[ci])
                out[m] = cam.project(pts[obs_p[idx[m]]]) - obs_uv[idx[m]]
        return np.linalg.norm(out, axis=1)

    initial = residuals(poses0, pts0, keep)
    t0 = time.perf_counter()
    # Monocular detections behind each person-frame (the body term of the adjustment).
    body_cam, body_group, body_pts, body_mask = [], [], [], []
    for pi, (t, members) in enumerate(persons):
        for ci, s in members:
            d = detections[group[ci]]
            body_cam.append(ci)
            body_group.append(pi)
            body_pts.append(d.points_cam[t, s])
            body_mask.append(d.keypoint_valid[t, s])
    body_cam, body_group = np.array(body_cam), np.array(body_group)
    body_pts, body_mask = np.array(body_pts), np.array(body_mask)
    kk = obs_p % Kp

    def noise_levels(poses, pts, sel):
        """Per keypoint: median reprojection error (px) and median body-term error (m)."""
        r = residuals(poses, pts, sel)
        spx = np.array([np.median(r[kk[sel] == k]) if np.any(kk[sel] == k) else np.median(r) for k in range(Kp)])
        X = pts.reshape(-1, Kp, 3)[body_group]
        w = body_mask.astype(float)
        mx = (X * w[..., None]).sum(1) / np.maximum(w.sum(1), 1)[:, None]
        mm = (body_pts * w[..., None]).sum(1) / np.maximum(w.sum(1), 1)[:, None]
        Rs = np.stack([p[0] for p in poses])[body_cam]
        e = np.linalg.norm((X - mx[:, None]) - np.einsum("bji,bkj->bki", Rs, body_pts - mm[:, None]), axis=-1)
        sm = np.array([np.median(e[body_mask[:, k], k]) if body_mask[:, k].any() else 0.05 for k in range(Kp)])
        return np.maximum(spx, 0.5), np.maximum(sm, 0.005)

    keep2 = keep.copy()
    dropped = 0
    if refine == "none":
        poses, pts = poses0, pts0
    elif refine == "colmap":
        used = np.flatnonzero(keep)
        poses, pts = bundle_adjust_points(cams, poses0, pts0, [(int(obs_c[i]), int(obs_p[i]), obs_uv[i]) for i in used],
                                          loss_px=loss_px)
    elif refine == "bodies":
        poses, pts = poses0, pts0
        for _ in range(2):  # the second pass re-estimates the noise levels at the first pass's optimum
            spx, sm = noise_levels(poses, pts, keep2)
            used = np.flatnonzero(keep2)
            poses, pts = adjust_with_bodies(cams, poses, pts, obs_c[used], obs_p[used], obs_uv[used],
                                            spx[kk[used]], body_cam, body_group, body_pts, body_mask, sm)
    else:
        raise ValueError(f"refine must be 'bodies', 'colmap' or 'none', got '{refine}'")
    ba_seconds = time.perf_counter() - t0
    final = residuals(poses, pts, keep2)
    point_ok = np.bincount(obs_p[keep2], minlength=len(pts0)) >= 2
    P3 = pts.reshape(len(persons), Kp, 3)
    ok3 = point_ok.reshape(len(persons), Kp)

    # -- scale ------------------------------------------------------------------------------------
    ratios = []
    for pi, (t, members) in enumerate(persons):
        for ci, s in members:
            d = detections[group[ci]]
            kv = ok3[pi] & d.keypoint_valid[t, s]
            if not kv.any():
                continue
            z_tri = (P3[pi, kv] @ poses[ci][0].T + poses[ci][1])[:, 2]
            z_mono = d.points_cam[t, s, kv, 2]
            good = z_tri > 1e-6
            ratios.append(np.median(z_mono[good] / z_tri[good]) if good.any() else np.nan)
    ratios = np.asarray(ratios)
    scale = float(np.nanmedian(ratios))
    if not np.isfinite(scale) or scale <= 0:
        raise PersonCalibrationError("cannot find the scale: triangulated keypoints lie behind the cameras")
    poses = [(R, tr * scale) for R, tr in poses]
    P3 = P3 * scale

    # -- world frame: up from the feet (floor plane) or the torso ---------------------------------
    feet = [k for k in foot_keypoints if k < Kp]
    soles = [k for k in floor_keypoints if k < Kp]
    up_settings = dict(floor_keypoints=soles, foot_keypoints=feet, pelvis_keypoint=pelvis_keypoint,
                       neck_keypoint=neck_keypoint, min_floor_spread_m=min_floor_spread_m, use_both_feet=use_both_feet,
                       across_walk=across_walk, min_walk_width_m=min_walk_width_m,
                       frames=np.array([t for t, _ in persons]))
    try:
        up, up_source = world_up(P3, ok3, **up_settings)
        # Again on the soles' contact points, found below the feet along that first up.
        offsets = _surface_offsets(persons, [detections[n] for n in group], poses, soles, -up)
        if offsets is not None:
            up, up_source = world_up(P3, ok3, **up_settings, sole_offsets=offsets)
    except CalibrationError as exc:
        raise PersonCalibrationError(str(exc)) from exc
    # -- floor height and standing height ------------------------------------------------------------
    # Floor: per row the lower sole's contact point (no surfaces: the lowest foot keypoint), median.
    contact = (P3[:, soles] + offsets) @ up if offsets is not None else np.full((len(P3), len(soles)), np.nan)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # a row without contact points
        floor_h = np.nanmin(contact, axis=1)
    lowest_key = np.where(ok3[:, feet], P3[:, feet] @ up, np.inf).min(1) if feet else np.full(len(P3), np.inf)
    floor_h = np.where(np.isfinite(floor_h), floor_h, lowest_key)
    floor_h = floor_h[np.isfinite(floor_h)]
    head_off = _surface_offsets(persons, [detections[n] for n in group], poses, [head_keypoint], up)
    top_h = P3[:, head_keypoint] @ up + (np.nan_to_num(head_off[:, 0] @ up) if head_off is not None else 0.0)
    top_h = top_h[ok3[:, head_keypoint]]
    floor = float(np.median(floor_h)) if floor_h.size else float(np.min(P3[ok3] @ up))
    frame_heights = top_h - floor if top_h.size and floor_h.size else np.zeros(0)
    est_height = float(np.nanpercentile(frame_heights, height_percentile)) if frame_heights.size else float("nan")
    height_source = "head top"
    one_person = max(np.bincount([p[0] for p in persons])) == 1
    height_ratios = [d.standing_height_m[t, s] / chain_length(d.points_cam[t, s], d.keypoint_valid[t, s])
                     for t, members in persons for ci, s in members
                     if (d := detections[group[ci]]).standing_height_m is not None] if max(CHAIN_KEYPOINTS) < Kp else []
    if one_person and height_ratios:
        views = np.full((len(persons), len(group), Kp, 3), np.nan)  # the monocular bodies, world orientation
        for pi, (t, members) in enumerate(persons):
            for ci, s in members:
                d = detections[group[ci]]
                views[pi, ci] = np.where(d.keypoint_valid[t, s, :, None], d.points_cam[t, s] @ poses[ci][0], np.nan)
        from_bones = standing_height_from_bones(P3, ok3, views, np.array(height_ratios))
        if np.isfinite(from_bones) and from_bones > 0:
            est_height, height_source = from_bones, "bone lengths"
    scale_source = "depth"
    if height_m is not None:
        if not np.isfinite(est_height) or est_height <= 0:
            raise PersonCalibrationError("--height needs foot and head keypoints to measure the person's height")
        f = float(height_m) / est_height
        poses = [(R, tr * f) for R, tr in poses]
        P3, floor, scale = P3 * f, floor * f, scale * f
        est_height = float(height_m)
        scale_source = "height"
    # World: z = up, floor z = 0, origin under the mean pelvis, x toward camera 0 on the floor.
    pel = P3[ok3[:, pelvis_keypoint], pelvis_keypoint] if ok3[:, pelvis_keypoint].any() else P3[ok3]
    origin = pel.mean(0)
    origin = origin - ((origin @ up) - floor) * up
    c0 = -poses[0][0].T @ poses[0][1]
    x = c0 - origin
    x = x - (x @ up) * up
    if np.linalg.norm(x) < 1e-6:  # camera 0 straight above the origin: its image up
        x = -poses[0][0][1] - (-poses[0][0][1] @ up) * up
    x /= np.linalg.norm(x)
    R_wr = np.stack([x, np.cross(up, x), up])  # world from reference
    t_wr = -R_wr @ origin
    out_cams = []
    for c, (R, tr) in zip(cams, poses):
        # x_cam = R x_ref + t,  x_ref = R_wr^T (x_w - t_wr)
        Rn = R @ R_wr.T
        out_cams.append(c.with_pose(Rn, tr - Rn @ t_wr))
    Pw = P3 @ R_wr.T + t_wr
    traj = Pw[ok3[:, pelvis_keypoint], pelvis_keypoint]
    ext = np.sqrt(np.maximum(np.linalg.eigvalsh(np.cov(traj.T)), 0))[::-1] if len(traj) > 3 else np.zeros(3)
    warns = []
    if ext[0] < min_motion_m:
        warns.append(f"the person hardly moved (pelvis trajectory spread {ext[0]:.2f} m std, limit {min_motion_m} m): "
                     "the camera poses are poorly constrained (the 2D keypoints add little to the monocular bodies). "
                     "Record the person walking through the whole capture volume for 10-20 s, turning, or use a board.")
    if up_source == "body axis":
        warns.append("the feet do not span the floor (too little walking): up is the torso's mean axis, which "
                     "leans with the posture (a few degrees); walk around for a levelled floor")
    labels = obs_c[keep2]
    cam_rms = _rms_per(final, labels, len(cams))
    rms = float(np.sqrt(np.mean(final**2)))
    frames_per_cam = {}
    for ci, n in enumerate(group):
        pts_cam = np.unique(obs_p[keep2 & (obs_c == ci)] // Kp)
        frames_per_cam[n] = int(np.unique([persons[p][0] for p in pts_cam]).size)
    meta = {"calibration": "mvfuse calibrate person", "rms_px": f"{rms:.4f}", "scale_source": scale_source,
            "up_source": up_source, **{f"rms_px.{n}": f"{e:.4f}" for n, e in zip(group, cam_rms)}}
    n_frames = int(np.unique([p[0] for p in persons]).size)
    people = int(max(np.bincount([p[0] for p in persons])))
    return PersonCalibration(
        rig=Rig(tuple(out_cams), "floor", meta), reference=group[0], rms_px=rms,
        camera_rms_px=dict(zip(group, cam_rms)),
        camera_observations={n: int(np.sum(labels == i)) for i, n in enumerate(group)},
        camera_frames=frames_per_cam, frames_used=n_frames, points=int(point_ok.sum()), people_per_frame=people,
        scale_source=scale_source, scale=scale, estimated_height_m=est_height, frame_heights_m=frame_heights, up_source=up_source,
        trajectory=traj, motion_extent_m=ext, edges=edges, tree=[(p, c) for c, (p, _) in parent.items()],
        pair_rejected={f"{a}-{b}": (pe.rejected if pe else 0) for (a, b), pe in pairs.items()},
        dropped=dropped, initial_rms_px=float(np.sqrt(np.mean(initial**2))), unconnected=unconnected,
        warnings=warns, ba_seconds=ba_seconds, height_source=height_source)


def align_rig(estimate: Rig, truth: Rig) -> Rig:
    """``estimate`` moved rigidly (rotation and translation, its own scale kept) onto ``truth``'s world.

    The rotation is the chordal mean of the per-camera ``R_true^T R_est`` (true world from estimated
    world); the translation puts the mean camera centre on the true one. For comparing a calibration
    with the truth, e.g. fusing with it in the truth's world frame.
    """
    names = [n for n in estimate.names if n in truth.names]
    A = chordal_mean(np.stack([truth[n].R.T @ estimate[n].R for n in names]))  # true_world_from_est_world
    ce = np.stack([estimate[n].center for n in names]) @ A.T
    b = np.stack([truth[n].center for n in names]).mean(0) - ce.mean(0)
    return estimate.transformed(A, b, truth.world_origin)


def rig_errors(estimate: Rig, truth: Rig) -> dict[str, object]:
    """Errors of an estimated rig against the true one, after the best rigid (or similarity) alignment.

    Returns a dict: ``relative_rotation_deg`` (per pair ``a-b``, the angle between estimated and true
    ``b_from_a``), ``center_m`` (per camera, after aligning the estimated centres to the true ones
    with a rotation and translation, no scale), ``scale`` (estimated / true mean baseline) and
    ``gravity_deg`` (angle between the estimated and true world z, both rigs' world up) and
    ``camera_height_m`` (per camera, the error of its height above the floor, both worlds z up with the
    floor at z = 0).
    """
    names = [n for n in estimate.names if n in truth.names]
    rel = {}
    for i, a in enumerate(names):
        for b in names[i + 1:]:
            Re, _ = estimate.relative_pose(a, b)
            Rt, _ = truth.relative_pose(a, b)
            rel[f"{a}-{b}"] = rotation_angle_deg(Re @ Rt.T)
    ce = np.stack([estimate[n].center for n in names])
    ct = np.stack([truth[n].center for n in names])

    def base(c):
        return np.mean([np.linalg.norm(c[i] - c[j]) for i in range(len(c)) for j in range(i + 1, len(c))])

    A = chordal_mean(np.stack([truth[n].R.T @ estimate[n].R for n in names]))  # true_world_from_est_world
    ce_a = np.stack([align_rig(estimate, truth)[n].center for n in names])
    # Gravity: the estimate's up (world z) expressed in the true world, via the rotation alignment.
    up_est_in_true = A @ np.array([0, 0, 1.0])
    return {
        "relative_rotation_deg": rel,
        "center_m": {n: float(np.linalg.norm(ce_a[i] - ct[i])) for i, n in enumerate(names)},
        "scale": float(base(ce) / base(ct)) if len(names) > 1 else float("nan"),
        "gravity_deg": float(np.degrees(np.arccos(np.clip(up_est_in_true[2], -1, 1)))),
        "camera_height_m": {n: float(abs(estimate[n].center[2] - truth[n].center[2])) for n in names},
    }
