"""Extrinsic calibration of N cameras from synchronised board observations.

Pipeline (intrinsics given; every pose named by frames, ``x_cam = R x_world + t``):
    1. per camera and frame, the board pose ``cam_from_board`` by PnP (IPPE, both planar
       solutions tried, then Levenberg-Marquardt refinement);
    2. per camera pair, ``b_from_a`` from every frame both saw, averaged robustly (chordal
       rotation mean after rejecting frames far from the medoid);
    3. a maximum spanning tree over the camera graph (edge weight: frames co-seen) gives
       initial poses; cameras outside the main connected group are reported with the reason;
    4. one global bundle adjustment over all camera poses and board poses (intrinsics fixed,
       or refined on request) with ``scipy.optimize.least_squares``, a Huber loss in pixels,
       and an analytic sparse Jacobian from OpenCV's ``projectPoints``/``composeRT``;
       observations far off after the first pass are dropped and the adjustment re-run.

World frame of the result: the reference camera's frame (``world_origin="camera0"``); move it
to a floor board or gravity with ``calib.world``.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import cv2
import numpy as np
from scipy.optimize import least_squares
from scipy.sparse import csr_matrix, diags
from scipy.sparse.linalg import spsolve

from calib.camera import Camera
from calib.detect import Detection
from calib.intrinsics import outlier_threshold
from calib.rig import Rig


class ExtrinsicsError(ValueError):
    """Observations cannot calibrate the rig (no camera pair co-sees the board, ...)."""


Pose = tuple[np.ndarray, np.ndarray]  # (R (3, 3), t (3,)): x_to = R x_from + t


def _inv(p: Pose) -> Pose:
    return p[0].T, -p[0].T @ p[1]


def _mul(a: Pose, b: Pose) -> Pose:
    """``a o b``: first b, then a."""
    return a[0] @ b[0], a[0] @ b[1] + a[1]


def _rvec(R: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.ascontiguousarray(R))[0].reshape(3)


def _rmat(r: np.ndarray) -> np.ndarray:
    return cv2.Rodrigues(np.asarray(r, float).reshape(3))[0]


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle of a rotation matrix, degrees."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1) / 2, -1.0, 1.0))))


# -- 1. board poses ---------------------------------------------------------------------------
@dataclass(frozen=True)
class BoardView:
    """One camera's view of the board in one frame: ``cam_from_board`` and its PnP error."""

    frame: int
    R: np.ndarray  # (3, 3) cam_from_board
    t: np.ndarray  # (3,) metres
    rms_px: float
    detection: Detection


def board_pose(camera: Camera, det: Detection) -> tuple[Pose, float]:
    """``cam_from_board`` of one detection by PnP and its RMS reprojection error (pixels)."""
    xy = camera.undistort_points(det.image_points)
    obj = np.ascontiguousarray(det.object_points, dtype=np.float64)
    planar = np.ptp(obj[:, 2]) < 1e-9
    eye = np.eye(3)
    if planar and len(det) >= 4:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, xy, eye, None, flags=cv2.SOLVEPNP_IPPE)
    else:
        n, rvecs, tvecs, _ = cv2.solvePnPGeneric(obj, xy, eye, None, flags=cv2.SOLVEPNP_ITERATIVE)
    best: tuple[Pose, float] | None = None
    for r, t in zip(rvecs[:n], tvecs[:n]):
        r, t = cv2.solvePnPRefineLM(obj, xy, eye, None, r.copy(), t.copy())
        R, tt = _rmat(r), np.asarray(t, float).reshape(3)
        pts = obj @ R.T + tt
        if not np.all(np.isfinite(pts)) or np.any(pts[:, 2] <= 0):
            continue
        rms = float(np.sqrt(np.mean(np.sum((camera.project_cam(pts) - det.image_points) ** 2, axis=1))))
        if best is None or rms < best[1]:
            best = ((R, tt), rms)
    if best is None:
        return (np.eye(3), np.zeros(3)), float("inf")
    return best


def board_views(camera: Camera, detections: Sequence[Detection], min_corners: int = 6,
                max_rms_px: float = 4.0) -> tuple[dict[int, BoardView], int]:
    """Per frame index, the camera's ``BoardView``; also how many detections PnP rejected."""
    out: dict[int, BoardView] = {}
    rejected = 0
    for det in detections:
        if len(det) < min_corners or not det.spans_area:
            continue
        if det.frame_index is None:
            raise ExtrinsicsError(f"camera '{camera.name}': detection '{det.source}' has no frame index to match on")
        (R, t), rms = board_pose(camera, det)
        if not rms <= max_rms_px:  # also catches NaN from a degenerate PnP
            rejected += 1
            continue
        prev = out.get(det.frame_index)
        if prev is None or rms < prev.rms_px:
            out[det.frame_index] = BoardView(det.frame_index, R, t, rms, det)
    return out, rejected


# -- 2. pairwise relative poses -----------------------------------------------------------------
def chordal_mean(Rs: np.ndarray) -> np.ndarray:
    """``(N, 3, 3)`` rotations -> their chordal L2 mean (projection of the sum onto SO(3))."""
    U, _, Vt = np.linalg.svd(Rs.sum(axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


@dataclass(frozen=True)
class Edge:
    """Averaged relative pose of camera ``b`` from camera ``a`` over the frames both saw."""

    a: str
    b: str
    R: np.ndarray  # (3, 3) b_from_a
    t: np.ndarray  # (3,) metres
    n_frames: int  # frames used (inliers)
    n_common: int  # frames both cameras saw
    spread_deg: float  # median rotation deviation of the inliers from the mean


def relative_pose(a: str, b: str, views_a: Mapping[int, BoardView], views_b: Mapping[int, BoardView],
                  max_deg: float = 2.0) -> Edge | None:
    """Robust average of ``b_from_a = b_from_board o board_from_a`` over common frames (``None`` if none)."""
    common = sorted(set(views_a) & set(views_b))
    if not common:
        return None
    Rs = np.stack([views_b[f].R @ views_a[f].R.T for f in common])
    ts = np.stack([views_b[f].t - Rs[i] @ views_a[f].t for i, f in enumerate(common)])
    # Medoid first (robust to up to half bad frames), then inliers around it.
    cos = (np.einsum("aij,bij->ab", Rs, Rs) - 1) / 2
    dev = np.degrees(np.arccos(np.clip(cos, -1, 1)))
    medoid = int(np.argmin(np.median(dev, axis=1)))
    d_rot = dev[medoid]
    d_t = np.linalg.norm(ts - ts[medoid], axis=1)
    rot_thr = max(3.0 * float(np.median(d_rot)), max_deg)
    t_thr = max(3.0 * float(np.median(d_t)), 0.02 * float(np.linalg.norm(ts[medoid])) + 1e-3)
    inl = (d_rot <= rot_thr) & (d_t <= t_thr)
    R = chordal_mean(Rs[inl])
    t = np.median(ts[inl], axis=0) if inl.sum() > 2 else ts[inl].mean(axis=0)
    spread = float(np.median([rotation_angle_deg(R.T @ Ri) for Ri in Rs[inl]]))
    return Edge(a, b, R, t, int(inl.sum()), len(common), spread)


# -- 3. camera graph ----------------------------------------------------------------------------
def spanning_tree(names: Sequence[str], edges: Sequence[Edge]) -> tuple[list[str], dict[str, tuple[str, Edge]]]:
    """Largest connected group of cameras and its maximum spanning tree (Prim's).

    Returns ``(group, parent)``: ``group`` in the given camera order (the first is the
    reference), ``parent[child] = (parent_name, edge)``. Weight: frames used per edge.
    """
    adj: dict[str, list[Edge]] = {n: [] for n in names}
    for e in edges:
        adj[e.a].append(e)
        adj[e.b].append(e)
    seen: set[str] = set()
    groups = []
    for n in names:
        if n in seen:
            continue
        stack, comp = [n], set()
        while stack:
            m = stack.pop()
            if m in comp:
                continue
            comp.add(m)
            stack += [e.b if e.a == m else e.a for e in adj[m]]
        seen |= comp
        groups.append([x for x in names if x in comp])
    group = max(groups, key=len)  # ties: the earliest camera's group (max keeps the first)
    ref = group[0]
    parent: dict[str, tuple[str, Edge]] = {}
    inside = {ref}
    while len(inside) < len(group):
        best = max((e for m in inside for e in adj[m] if (e.b if e.a == m else e.a) not in inside),
                   key=lambda e: (e.n_frames, -e.spread_deg))
        child, par = (best.b, best.a) if best.a in inside else (best.a, best.b)
        parent[child] = (par, best)
        inside.add(child)
    return group, parent


def _cam_from_ref(group: Sequence[str], parent: Mapping[str, tuple[str, Edge]]) -> dict[str, Pose]:
    poses: dict[str, Pose] = {group[0]: (np.eye(3), np.zeros(3))}

    def pose(n: str) -> Pose:
        if n not in poses:
            par, e = parent[n]
            child_from_par = (e.R, e.t) if e.b == n else _inv((e.R, e.t))
            poses[n] = _mul(child_from_par, pose(par))
        return poses[n]

    for n in group:
        pose(n)
    return poses


# -- 4. bundle adjustment ------------------------------------------------------------------------
@dataclass
class _Problem:
    cams: list[Camera]
    ref: int
    frames: list[int]
    groups: list[tuple[int, int, np.ndarray, np.ndarray]]  # (cam idx, frame idx, obj (n,3), uv (n,2))
    refine_intrinsics: bool
    intr_cols: list[np.ndarray] = field(default_factory=list)  # per camera, indices into OpenCV's f,c,dist

    def __post_init__(self) -> None:
        nc = len(self.cams)
        self.cam_slot = {}
        k = 0
        for i in range(nc):
            if i != self.ref:
                self.cam_slot[i] = k
                k += 6
        self.intr_slot = {}
        if self.refine_intrinsics:
            for i, c in enumerate(self.cams):
                n_d = c.dist.size
                # fx, fy, cx, cy and the distortion terms that were fitted (non-zero ones).
                keep = [0, 1, 2, 3] + [4 + j for j in range(n_d) if c.dist[j] != 0.0]
                self.intr_cols.append(np.array(keep))
                self.intr_slot[i] = k
                k += len(keep)
        self.board_slot0 = k
        self.n_params = k + 6 * len(self.frames)
        self.n_res = 2 * sum(len(g[2]) for g in self.groups)
        rows, cols = [], []
        r0 = 0
        for ci, fi, obj, _ in self.groups:
            n2 = 2 * len(obj)
            pcols = list(range(self.board_slot0 + 6 * fi, self.board_slot0 + 6 * fi + 6))
            if ci in self.cam_slot:
                pcols += list(range(self.cam_slot[ci], self.cam_slot[ci] + 6))
            if ci in self.intr_slot:
                pcols += list(range(self.intr_slot[ci], self.intr_slot[ci] + len(self.intr_cols[ci])))
            rr, cc = np.meshgrid(np.arange(r0, r0 + n2), pcols, indexing="ij")
            rows.append(rr.ravel())
            cols.append(cc.ravel())
            r0 += n2
        self.rows, self.cols = np.concatenate(rows), np.concatenate(cols)

    def pack(self, cam_poses: Sequence[Pose], board_poses: Sequence[Pose]) -> np.ndarray:
        x = np.zeros(self.n_params)
        for i, s in self.cam_slot.items():
            x[s:s + 3], x[s + 3:s + 6] = _rvec(cam_poses[i][0]), cam_poses[i][1]
        for i, s in self.intr_slot.items():
            c = self.cams[i]
            full = np.concatenate([[c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]], c.dist])
            x[s:s + len(self.intr_cols[i])] = full[self.intr_cols[i]]
        for f, (R, t) in enumerate(board_poses):
            s = self.board_slot0 + 6 * f
            x[s:s + 3], x[s + 3:s + 6] = _rvec(R), t
        return x

    def camera(self, x: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
        """``(K, dist)`` of camera ``i`` at parameters ``x``."""
        c = self.cams[i]
        if i not in self.intr_slot:
            return c.K, c.dist
        full = np.concatenate([[c.K[0, 0], c.K[1, 1], c.K[0, 2], c.K[1, 2]], c.dist])
        s = self.intr_slot[i]
        full[self.intr_cols[i]] = x[s:s + len(self.intr_cols[i])]
        K = np.array([[full[0], 0, full[2]], [0, full[1], full[3]], [0, 0, 1.0]])
        return K, full[4:]

    def cam_pose(self, x: np.ndarray, i: int) -> tuple[np.ndarray, np.ndarray]:
        if i not in self.cam_slot:
            return np.zeros(3), np.zeros(3)
        s = self.cam_slot[i]
        return x[s:s + 3], x[s + 3:s + 6]

    def board_pose(self, x: np.ndarray, f: int) -> tuple[np.ndarray, np.ndarray]:
        s = self.board_slot0 + 6 * f
        return x[s:s + 3], x[s + 3:s + 6]

    def _project(self, x: np.ndarray, g: tuple, jac: bool):
        ci, fi, obj, uv = g
        rb, tb = self.board_pose(x, fi)
        rc, tc = self.cam_pose(x, ci)
        r3, t3, dr3dr1, dr3dt1, dr3dr2, dr3dt2, dt3dr1, dt3dt1, dt3dr2, dt3dt2 = cv2.composeRT(rb, tb, rc, tc)
        K, dist = self.camera(x, ci)
        if self.cams[ci].model == "fisheye":
            proj, J = cv2.fisheye.projectPoints(obj.reshape(-1, 1, 3), r3, t3, K, dist)
            cols_rt, cols_intr = np.r_[8:11, 11:14], np.r_[0:4, 4:8]
        else:
            proj, J = cv2.projectPoints(obj, r3, t3, K, dist)
            cols_rt, cols_intr = np.r_[0:6], np.r_[6:10 + dist.size]
        res = (proj.reshape(-1, 2) - uv).ravel()
        if not jac:
            return res, None
        Jrt = J[:, cols_rt]
        blocks = [Jrt @ np.block([[dr3dr1, dr3dt1], [dt3dr1, dt3dt1]])]
        if ci in self.cam_slot:
            blocks.append(Jrt @ np.block([[dr3dr2, dr3dt2], [dt3dr2, dt3dt2]]))
        if ci in self.intr_slot:
            blocks.append(J[:, cols_intr][:, self.intr_cols[ci]])
        return res, np.hstack(blocks)

    def residuals(self, x: np.ndarray) -> np.ndarray:
        return np.concatenate([self._project(x, g, False)[0] for g in self.groups])

    def jacobian(self, x: np.ndarray) -> csr_matrix:
        data = np.concatenate([self._project(x, g, True)[1].ravel() for g in self.groups])
        return csr_matrix((data, (self.rows, self.cols)), shape=(self.n_res, self.n_params))


def _huber(res: np.ndarray, k: float) -> tuple[float, np.ndarray]:
    """Huber cost of per-point pixel errors and the IRLS weight per residual (x and y alike)."""
    e = np.sqrt(np.sum(res.reshape(-1, 2) ** 2, axis=1))
    cost = float(np.sum(np.where(e <= k, e**2, 2 * k * e - k * k)))
    w = np.where(e <= k, 1.0, k / np.maximum(e, 1e-12))
    return cost, np.repeat(w, 2)


def levenberg_marquardt(fun, jac, x0: np.ndarray, huber_px: float, max_iter: int = 100, rtol: float = 1e-10,
                        verbose: bool = False) -> tuple[np.ndarray, int]:
    """Minimise the Huber cost of ``fun(x)`` (pixel residuals, x/y interleaved) from ``x0``.

    Levenberg-Marquardt on the sparse normal equations (iteratively reweighted for the Huber
    loss), solved exactly with SuperLU: the camera/board block structure keeps them sparse.
    scipy's ``least_squares`` (trust region + LSMR) needed ~10x more evaluations here to
    creep to the same optimum. Returns the solution and the number of iterations.
    """
    x = x0.copy()
    r = fun(x)
    cost, w = _huber(r, huber_px)
    lam = 1e-4
    J = jac(x)
    it = 0
    for it in range(1, max_iter + 1):
        JW = diags(w) @ J
        A = (J.T @ JW).tocsc()
        g = JW.T @ r
        d = A.diagonal()
        improved = False
        while lam < 1e12:
            step = spsolve(A + diags(lam * np.maximum(d, 1e-9)), -g)
            x_new = x + step
            r_new = fun(x_new)
            cost_new, w_new = _huber(r_new, huber_px)
            if cost_new < cost:
                improved = True
                break
            lam *= 10.0
        if verbose:
            print(f"LM {it:3d}: cost {cost:.6e} -> {cost_new:.6e}, lambda {lam:.1e}")
        if not improved:
            break
        done = (cost - cost_new) <= rtol * cost or np.linalg.norm(step) <= rtol * (np.linalg.norm(x) + rtol)
        x, r, cost, w = x_new, r_new, cost_new, w_new
        lam = max(lam / 10.0, 1e-12)
        if done:
            break
        J = jac(x)
    return x, it


# -- result ----------------------------------------------------------------------------------------
@dataclass(frozen=True)
class RigCalibration:
    """Outcome of ``calibrate_rig``.

    Attributes:
        rig: the connected cameras with their ``cam_from_world`` poses; world = the reference
            camera's frame (``world_origin="camera0"``), metres.
        reference: name of the reference camera.
        rms_px: overall RMS reprojection error after bundle adjustment, pixels.
        camera_rms_px: per camera, RMS reprojection error, pixels.
        camera_observations: per camera, corners used in the adjustment.
        camera_frames: per camera, frames used in the adjustment.
        frame_rms_px: per camera, ``{frame index: RMS px}``.
        world_from_board: per frame index, the board pose in the world frame ``(R, t)``.
        unconnected: cameras left out, with the reason.
        edges: the pairwise relative poses (camera graph), spanning-tree edges flagged in ``tree``.
        tree: ``(parent, child)`` names of the spanning-tree edges.
        dropped: ``(camera, frame)`` observations dropped as outliers after the first pass.
        initial_rms_px: RMS error of the spanning-tree initialisation, pixels.
        ba_seconds: wall time of the bundle adjustment (all passes), seconds.
        ba_iterations: iterations (LM) or function evaluations (trf) of the last pass.
        refine_intrinsics: whether K and distortion were refined.
    """

    rig: Rig
    reference: str
    rms_px: float
    camera_rms_px: dict[str, float]
    camera_observations: dict[str, int]
    camera_frames: dict[str, int]
    frame_rms_px: dict[str, dict[int, float]]
    world_from_board: dict[int, Pose]
    unconnected: dict[str, str]
    edges: list[Edge]
    tree: list[tuple[str, str]]
    dropped: list[tuple[str, int]]
    initial_rms_px: float
    ba_seconds: float
    ba_iterations: int
    refine_intrinsics: bool

    def in_world(self, rig: Rig) -> "RigCalibration":
        """This result with the same cameras in another world frame (``rig``, e.g. from
        ``calib.world``): board poses are carried over to it."""
        old, new = self.rig[self.reference], rig[self.reference]
        A = new.R.T @ old.R  # x_new = A x_old + b
        b = new.R.T @ (old.t - new.t)
        boards = {f: (A @ R, A @ t + b) for f, (R, t) in self.world_from_board.items()}
        return replace(self, rig=rig, world_from_board=boards)

    @property
    def n_observations(self) -> int:
        """Corners used in the adjustment, all cameras."""
        return int(sum(self.camera_observations.values()))


def _unconnected_reasons(names: Sequence[str], group: Sequence[str], views: Mapping[str, Mapping[int, BoardView]],
                         edges: Sequence[Edge], n_detected: Mapping[str, int], n_rejected: Mapping[str, int]
                         ) -> dict[str, str]:
    out = {}
    main = set(group)
    for n in names:
        if n in main:
            continue
        if not views[n]:
            out[n] = (f"no usable board view: the board was found in {n_detected[n]} frame(s) with enough corners"
                      + (f", {n_rejected[n]} rejected by PnP (reprojection error too high)" if n_rejected[n] else ""))
            continue
        partners = sorted({e.b if e.a == n else e.a for e in edges if n in (e.a, e.b)})
        if not partners:
            out[n] = (f"sees the board in {len(views[n])} frame(s), but never in the same frame as another "
                      f"camera (main group: {', '.join(group)})")
        else:
            out[n] = (f"co-sees the board only with {', '.join(partners)}, a group never in the same frame as "
                      f"the main group ({', '.join(group)})")
    return out


def calibrate_rig(cameras: Sequence[Camera], observations: Mapping[str, Sequence[Detection]], *,
                  refine_intrinsics: bool = False, min_corners: int = 6, max_pnp_rms_px: float = 4.0,
                  huber_px: float = 1.0, drop_outliers: bool = True, require_all: bool = False,
                  solver: str = "lm", verbose: bool = False) -> RigCalibration:
    """Calibrate the poses of ``cameras`` from board detections matched by ``Detection.frame_index``.

    Args:
        cameras: intrinsics per camera (their poses are ignored); the first camera of the
            largest connected group becomes the world frame.
        observations: per camera name, its detections; detections of different cameras with
            the same ``frame_index`` are the same instant (see ``calib.sync`` to match by time).
        refine_intrinsics: also refine fx, fy, cx, cy and the non-zero distortion terms.
        min_corners: detections with fewer corners are ignored.
        max_pnp_rms_px: board views whose PnP reprojection error exceeds this are ignored.
        huber_px: Huber loss scale of the adjustment, pixels.
        drop_outliers: after the first pass, drop camera-frame observations whose RMS error
            exceeds ``calib.intrinsics.outlier_threshold`` (floor 1 px) and re-run once.
        require_all: raise ``ExtrinsicsError`` if any camera cannot be connected.
        solver: ``"lm"`` (``levenberg_marquardt``, exact sparse steps) or ``"trf"``
            (``scipy.optimize.least_squares``, trust region with LSMR; slower, kept as a
            second implementation to check against).

    Returns:
        ``RigCalibration`` (errors in pixels, poses ``cam_from_world`` in metres).
    """
    if solver not in ("lm", "trf"):
        raise ValueError(f"solver must be 'lm' or 'trf', got '{solver}'")
    names = [c.name for c in cameras]
    missing = sorted(set(names) - set(observations))
    if missing:
        raise ExtrinsicsError(f"no observations for camera(s) {missing}; got {sorted(observations)}")
    by_name = {c.name: c for c in cameras}
    views, n_rej, n_det = {}, {}, {}
    for n in names:
        views[n], n_rej[n] = board_views(by_name[n], observations[n], min_corners, max_pnp_rms_px)
        n_det[n] = sum(1 for d in observations[n] if len(d) >= min_corners and d.spans_area)
    edges = [e for i, a in enumerate(names) for b in names[i + 1:]
             if (e := relative_pose(a, b, views[a], views[b])) is not None]
    group, parent = spanning_tree(names, edges)
    unconnected = _unconnected_reasons(names, group, views, edges, n_det, n_rej)
    if len(group) < 2:
        raise ExtrinsicsError("no two cameras saw the board in the same frame: "
                              + "; ".join(f"{n}: {r}" for n, r in unconnected.items()))
    if require_all and unconnected:
        raise ExtrinsicsError("cameras not connected to the rig: " + "; ".join(f"{n}: {r}" for n, r in unconnected.items()))
    cam_from_ref = _cam_from_ref(group, parent)

    # Board poses: from the camera with the lowest PnP error in each frame seen by 2+ cameras
    # (a frame seen once only constrains that camera's intrinsics).
    frame_cams: dict[int, list[str]] = {}
    for n in group:
        for f in views[n]:
            frame_cams.setdefault(f, []).append(n)
    least = 1 if refine_intrinsics else 2
    frames = sorted(f for f, cs in frame_cams.items() if len(cs) >= least)
    board_init = []
    for f in frames:
        best = min(frame_cams[f], key=lambda n: views[n][f].rms_px)
        v = views[best]
        board_init.append(_mul(_inv(cam_from_ref[best]), (v[f].R, v[f].t)))
    cams = [by_name[n] for n in group]
    fidx = {f: i for i, f in enumerate(frames)}
    obs = [(ci, f) for ci, n in enumerate(group) for f in frames if f in views[n]]
    x0_poses = [cam_from_ref[n] for n in group]

    t0 = time.perf_counter()
    dropped: list[tuple[str, int]] = []
    for attempt in range(2):
        groups = [(ci, fidx[f], views[group[ci]][f].detection.object_points,
                   views[group[ci]][f].detection.image_points) for ci, f in obs]
        prob = _Problem(cams, 0, frames, groups, refine_intrinsics)
        x0 = prob.pack(x0_poses, board_init)
        r0 = prob.residuals(x0)
        if solver == "lm":
            x, n_iter = levenberg_marquardt(prob.residuals, prob.jacobian, x0, huber_px, verbose=verbose)
        else:
            sol = least_squares(prob.residuals, x0, jac=prob.jacobian, method="trf", tr_solver="lsmr",
                                x_scale="jac", loss="huber", f_scale=huber_px, max_nfev=500,
                                tr_options={"atol": 1e-12, "btol": 1e-12, "maxiter": 2000},
                                verbose=2 if verbose else 0)
            x, n_iter = sol.x, int(sol.nfev)
        if attempt == 0:
            initial_rms = float(np.sqrt(np.mean(r0**2) * 2))
        res = prob.residuals(x).reshape(-1, 2)
        sizes = [len(g[2]) for g in groups]
        group_rms = np.array([np.sqrt(np.mean(np.sum(r**2, axis=1))) for r in np.split(res, np.cumsum(sizes)[:-1])])
        bad = group_rms > outlier_threshold(group_rms, floor_px=1.0)
        for ci in range(len(cams)):  # never drop all of a camera's views: it would lose its pose
            mine = np.array([o[0] == ci for o in obs])
            if bad[mine].all():
                bad[mine] = False
        if attempt or not drop_outliers or not bad.any():
            break
        dropped = [(group[obs[i][0]], obs[i][1]) for i in np.flatnonzero(bad)]
        obs = [o for o, b in zip(obs, bad) if not b]
        # Restart from the first pass's solution.
        x0_poses = [(_rmat(prob.cam_pose(x, i)[0]), prob.cam_pose(x, i)[1]) for i in range(len(cams))]
        board_init = [(_rmat(prob.board_pose(x, f)[0]), prob.board_pose(x, f)[1]) for f in range(len(frames))]
    ba_seconds = time.perf_counter() - t0

    out_cams = []
    for i, c in enumerate(cams):
        K, dist = prob.camera(x, i)
        r, t = prob.cam_pose(x, i)
        out_cams.append(Camera(c.name, c.width, c.height, K, dist, _rmat(r), t, c.model, c.serial, c.gravity_cam))
    cam_rms, cam_obs, cam_frames, frame_rms = {}, {}, {}, {}
    for ci, n in enumerate(group):
        sel = [k for k, o in enumerate(obs) if o[0] == ci]
        frame_rms[n] = {obs[k][1]: float(group_rms[k]) for k in sel}
        sq = [np.sum(r**2, axis=1) for k, r in enumerate(np.split(res, np.cumsum(sizes)[:-1])) if k in set(sel)]
        all_sq = np.concatenate(sq) if sq else np.zeros(0)
        cam_rms[n] = float(np.sqrt(all_sq.mean())) if all_sq.size else float("nan")
        cam_obs[n], cam_frames[n] = int(all_sq.size), len(sel)
    world_from_board = {f: (_rmat(prob.board_pose(x, i)[0]), prob.board_pose(x, i)[1].copy())
                        for i, f in enumerate(frames)}
    meta = {"calibration": "mvfuse calibrate rig", "rms_px": f"{np.sqrt(np.mean(np.sum(res**2, axis=1))):.4f}",
            "reference_camera": group[0]}
    return RigCalibration(
        rig=Rig(tuple(out_cams), "camera0", meta),
        reference=group[0],
        rms_px=float(np.sqrt(np.mean(np.sum(res**2, axis=1)))),
        camera_rms_px=cam_rms,
        camera_observations=cam_obs,
        camera_frames=cam_frames,
        frame_rms_px=frame_rms,
        world_from_board=world_from_board,
        unconnected=unconnected,
        edges=edges,
        tree=[(p, c) for c, (p, _) in parent.items()],
        dropped=dropped,
        initial_rms_px=initial_rms,
        ba_seconds=ba_seconds,
        ba_iterations=n_iter,
        refine_intrinsics=refine_intrinsics,
    )
