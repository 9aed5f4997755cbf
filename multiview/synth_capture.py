"""Synthetic captures with known truth (``mvfuse synth capture``, the demo, tests, benchmarks).

A capture made here is written in the capture format exactly as a real recording would be
(:func:`multiview.capture.write_capture`; stand-in topology, ``topology = "body"``), and its
ground truth lies beside it in ``ground_truth/truth.npz``, named by ``capture.toml``'s
``[ground_truth]`` table (``path``, ``format = "mvfuse-result"``): a
:class:`~multiview.result.Result` of the true motion (world frame, true timestamps,
``valid`` everywhere, ``view_weights`` zero) that :func:`multiview.result.load_result` reads.

What is simulated, reusing ``fusion_model.synth``:

* motion: 3-second clips of the procedural motion library
  (:func:`fusion_model.synth.motions.make_motion`), blended at the seams, travelling clips
  turned back towards each person's home spot so that long captures stay in view; feet on
  the floor; ``scenario="spread"`` puts the people's homes side by side,
  ``"crossing"`` makes two people walk past each other (0.5 m apart at the crossing);
  with ``motion`` (an imported motion file, :func:`fusion_model.motion.load_motion_clip`), person 0
  plays that file's frames in order instead, with its translation and its shape (betas);
* rig: :func:`fusion_model.synth.rigs.random_rig` around the people;
* per camera and frame, a SAM 3D Body-like monocular prediction from the error model
  (:func:`fusion_model.synth.errors.apply_errors`: depth along the ray, rotation, per-joint pose,
  shape and surface noise, leg swaps, missed views; independent from frame to frame, or
  persisting over ``errors.correlation_s`` seconds), with 2D keypoints and a box projected
  through the true camera, in a random person order (the estimator's list order is no identity);
* clocks: each camera's timestamps can be shifted (``clock_offsets``: seconds its clock is
  ahead, so ``sync`` should find ``-offset``), jittered, and frames dropped.
"""

from __future__ import annotations

import shutil
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np
import torch

from calib import Camera, Rig
from fusion_model.body import BodyModel, load_body_model
from fusion_model.frames import WORLD_FROM_SMPL_NP
from fusion_model.rotations import axis_angle_to_matrix, matrix_to_axis_angle
from fusion_model.synth.errors import DEFAULT_ERRORS, ErrorModel, apply_errors
from fusion_model.synth.motions import make_motion
from fusion_model.synth.rigs import random_rig
from multiview.capture import CameraTrack, write_capture
from multiview.result import Result
from multiview.sync import nearest

SCENARIOS = ("spread", "crossing")
KINDS = ("walk", "wave", "squat", "reach", "arm_raise", "lunge", "bend", "wide_stance")
TRUTH_PATH = "ground_truth/truth.npz"
CHUNK = 256  # frames posed per body-model call (bounded memory on long captures)
CLIP = 90  # frames per motion clip of a long capture
BLEND = 10  # frames over which consecutive clips' poses are blended
MAX_TRAVEL = 1.5  # metres a clip may travel


@dataclass(frozen=True)
class SynthCaptureConfig:
    """What to simulate (see module doc).

    Attributes:
        cameras: number of cameras (1-8). people: number of people. frames: frames per camera.
        fps: frame rate. seed: random seed (the same seed gives the same capture).
        error_seed: seed of the monocular errors' draws alone; ``None``: derived from ``seed``. A
            different one keeps the rig, the motion and the person and draws the errors anew (the
            spread of an accuracy over error draws).
        scenario: ``"spread"`` or ``"crossing"`` (two people walking past each other).
        errors: the monocular error model (``fusion_model.synth.errors``).
        clock_offsets: camera index -> seconds its clock is ahead of the true time.
        drop_prob: probability that a camera drops a frame (no timestamp, no file).
        jitter_s: std of timestamp jitter, seconds.
        layout: capture layout written (``per_frame``, ``per_person``, ``packed``).
        file_format: prediction files of the file layouts (``pkl``, ``json``, ``npz``).
        distance, height: camera placement ranges, metres.
        motion: an imported motion file (``mvfuse motion import``; any AMASS-format ``.npz`` of this
            body) that person 0 plays from its first frame, with its translation and betas;
            ``None``: the procedural motion. ``frames`` must not exceed the file's.
    """

    cameras: int = 2
    people: int = 1
    frames: int = 90
    fps: float = 30.0
    seed: int = 0
    error_seed: int | None = None
    scenario: str = "spread"
    errors: ErrorModel = DEFAULT_ERRORS
    clock_offsets: dict[int, float] = field(default_factory=dict)
    drop_prob: float = 0.0
    jitter_s: float = 0.0
    layout: str = "per_frame"
    file_format: str = "pkl"
    distance: tuple[float, float] = (3.0, 4.5)
    height: tuple[float, float] = (1.2, 2.2)
    motion: str | None = None

    def __post_init__(self) -> None:
        if self.scenario not in SCENARIOS:
            raise ValueError(f"scenario must be one of {SCENARIOS}, got '{self.scenario}'")
        if self.scenario == "crossing" and self.people != 2:
            raise ValueError(f"scenario 'crossing' needs 2 people, got {self.people}")
        if self.scenario == "crossing" and self.motion is not None:
            raise ValueError("scenario 'crossing' makes its own motion; a motion file needs scenario 'spread'")
        if not 1 <= self.cameras <= 8 or self.people < 1 or self.frames < 2 or not self.fps > 0:
            raise ValueError(f"need 1-8 cameras, >= 1 person, >= 2 frames, fps > 0; got {self.cameras}, "
                             f"{self.people}, {self.frames}, {self.fps}")


@dataclass(frozen=True)
class SynthCapture:
    """What :func:`synth_capture` wrote: the capture folder, its rig and its truth."""

    root: Path
    rig: Rig
    truth: Result


def _yaw(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    z, o = np.zeros_like(a), np.ones_like(a)
    return np.stack([c, -s, z, s, c, z, z, z, o], -1).reshape(*np.shape(a), 3, 3)


def _clips(T: int, rng: np.random.Generator, fps: float, home: np.ndarray
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """A long motion near ``home`` (floor xy, metres) from clips of :data:`CLIP` frames.

    Each clip is a random kind of the motion library; a clip that travels moves at most
    :data:`MAX_TRAVEL` metres and, when it starts away from ``home``, is turned to head back to
    it, so long captures stay in view; poses are blended over :data:`BLEND` frames at the seams.

    Returns ``body_pose [T, 21, 3]``, ``root_rot [T, 3]`` (axis-angle, SMPL body frame),
    ``yaw [T]`` (radians about world z) and ``xy [T, 2]``.
    """
    bp = np.zeros((T, 21, 3), np.float32)
    rr = np.zeros((T, 3), np.float32)
    yaw = np.zeros(T)
    xy = np.zeros((T, 2))
    psi = rng.uniform(0, 2 * np.pi)
    pos = home.astype(np.float64).copy()
    for a in range(0, T, CLIP):
        n = min(CLIP, T - a)
        m = make_motion(KINDS[rng.integers(len(KINDS))], max(n, 2), rng, fps)
        path = np.stack([m.root_path[:n, 0], -m.root_path[:n, 1]], -1).astype(np.float64)  # SMPL (x, z) -> world (x, -y)
        path -= path[0]
        travel = np.linalg.norm(path[-1])
        if travel > MAX_TRAVEL:  # a stage, not a street: the root slides a little slower than the gait
            path *= MAX_TRAVEL / travel
        disp = path[-1]
        target = home - pos
        if np.linalg.norm(disp) > 0.3 and np.linalg.norm(target) > 0.5:  # away from home: head back
            psi = float(np.arctan2(target[1], target[0]) - np.arctan2(disp[1], disp[0]))
        rot = _yaw(np.array(psi))[:2, :2]
        xy[a:a + n] = pos + path @ rot.T
        yaw[a:a + n] = psi
        bp[a:a + n], rr[a:a + n] = m.body_pose[:n], m.root_rot[:n]
        if a > 0:
            k = min(BLEND, n)
            w = np.linspace(0, 1, k + 2)[1:-1, None]
            bp[a:a + k] = (1 - w[..., None]) * bp[a - 1] + w[..., None] * bp[a:a + k]
            rr[a:a + k] = (1 - w) * rr[a - 1] + w * rr[a:a + k]
        pos = xy[a + n - 1].copy()
    return bp, rr, yaw, xy


def _motions(cfg: SynthCaptureConfig, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """True ``global_orient [P,T,3,3]`` (world), ``body_pose [P,T,21,3]`` axis-angle, floor ``xy [P,T,2]``."""
    P, T = cfg.people, cfg.frames
    go = np.zeros((P, T, 3, 3))
    bp = np.zeros((P, T, 21, 3), np.float32)
    xy = np.zeros((P, T, 2))
    for p in range(P):
        if cfg.scenario == "crossing":
            body_pose = make_motion("walk", T, rng, cfg.fps).body_pose
            # Straight lines towards each other along x, 0.5 m apart in y; face the walking direction.
            heading = 0.0 if p == 0 else np.pi
            start = np.array([-1.6, 0.25]) if p == 0 else np.array([1.6, -0.25])
            xy[p] = start + np.outer(np.linspace(0, 1, T), [3.2 if p == 0 else -3.2, 0.0])
            root_rot = np.zeros((T, 3), np.float32)
            # Identity orientation faces -y; turn to face +x (p=0) or -x (p=1).
            yaw = np.full(T, heading + np.pi / 2)
        else:
            spread = np.array([1.2 * (p - (P - 1) / 2), 0.0])
            body_pose, root_rot, yaw, xy[p] = _clips(T, rng, cfg.fps, spread)
        R_body = axis_angle_to_matrix(torch.as_tensor(root_rot, dtype=torch.float64)).numpy()
        go[p] = _yaw(yaw) @ WORLD_FROM_SMPL_NP @ R_body
        bp[p] = body_pose
    return go, bp, xy


def _pose(body: BodyModel, go: np.ndarray, bp: np.ndarray, betas: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Vertices ``[B, V, 3]`` and joints ``[B, 24, 3]`` (world rotation, no translation), in chunks.

    ``go [B, 3, 3]`` and ``bp [B, 21, 3, 3]`` are rotation matrices.
    """
    vs, js = [], []
    t = lambda a: torch.as_tensor(np.asarray(a), dtype=body.dtype)  # noqa: E731
    for a in range(0, len(go), CHUNK):
        with torch.no_grad():
            out = body(t(go[a:a + CHUNK]), t(bp[a:a + CHUNK]), t(betas[a:a + CHUNK]))
        vs.append(out.vertices.numpy())
        js.append(out.joints.numpy())
    return np.concatenate(vs), np.concatenate(js)


def _use_motion(cfg: SynthCaptureConfig, body: BodyModel, go: np.ndarray, bp: np.ndarray, xy: np.ndarray,
                betas: np.ndarray) -> np.ndarray:
    """Put ``cfg.motion``'s first ``cfg.frames`` frames into person 0 (in place); return its ``transl [T, 3]``."""
    from fusion_model.motion import load_motion_clip

    clip = load_motion_clip(cfg.motion)  # type: ignore[arg-type]
    T = cfg.frames
    if clip.num_frames < T:
        raise ValueError(f"{cfg.motion}: has {clip.num_frames} frames, fewer than the {T} asked for")
    sub = replace(clip, global_orient=clip.global_orient[:T], body_pose=clip.body_pose[:T], transl=clip.transl[:T])
    go[0] = sub.global_orient
    bp[0] = matrix_to_axis_angle(torch.as_tensor(sub.body_pose)).numpy()
    n = min(len(clip.betas), betas.shape[1])
    betas[0] = 0.0
    betas[0, :n] = clip.betas[:n]
    xy[0] = sub.joints(body)[:, 0, :2]
    return sub.transl


def make_rig(cfg: SynthCaptureConfig, rng: np.random.Generator, subject: np.ndarray) -> Rig:
    """A random rig around ``subject`` (world metres) as a :class:`calib.Rig` named ``cam0..``."""
    arr = random_rig(rng, cfg.cameras, subject=subject, distance=cfg.distance, height=cfg.height)
    cams = tuple(Camera(f"cam{i}", int(arr.image_size[i, 0]), int(arr.image_size[i, 1]), arr.K[i], np.zeros(0),
                        arr.R[i], arr.t[i]) for i in range(cfg.cameras))
    return Rig(cams, "floor", {"source": f"mvfuse synth capture (seed {cfg.seed})"})


def clear_out_dir(out: str | Path, *, force: bool = False) -> Path:
    """Make ``out`` a fresh folder for a capture: absent or empty is fine; a non-empty one is
    refused unless ``force``, which empties it first (old prediction files would otherwise stay
    beside the new ones and break the capture).

    Raises:
        ValueError: ``out`` is a file, or a non-empty folder without ``force``, or (with
            ``force``) the current directory or one above it.
    """
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"{out}: exists and is not a folder; choose another capture folder")
    entries = sorted(out.iterdir()) if out.is_dir() else []
    if not entries:
        return out
    if not force:
        raise ValueError(f"{out}: folder exists and is not empty ({len(entries)} entries, e.g. "
                              f"'{entries[0].name}'); pass --force to empty it first, or choose another folder")
    cwd = Path.cwd().resolve()
    if cwd == out.resolve() or out.resolve() in cwd.parents:
        raise ValueError(f"{out}: is the current directory or above it; refusing to empty it")
    for e in entries:
        if e.is_dir() and not e.is_symlink():
            shutil.rmtree(e)
        else:
            e.unlink()
    return out


def synth_capture(out: str | Path, config: SynthCaptureConfig = SynthCaptureConfig(),
                  body: BodyModel | None = None, *, progress: bool = False) -> SynthCapture:
    """Simulate and write a capture with its ground truth (see module doc)."""
    cfg = config
    body = body or load_body_model("standin")
    rng = np.random.default_rng(cfg.seed)
    gen = torch.Generator().manual_seed(cfg.seed + 104729 if cfg.error_seed is None else cfg.error_seed)
    P, T, C, S = cfg.people, cfg.frames, cfg.cameras, body.num_betas
    go, bp, xy = _motions(cfg, rng)
    betas = np.clip(rng.normal(0, 1.0, (P, min(S, 10))), -2.5, 2.5)
    betas = np.concatenate([betas, np.zeros((P, S - betas.shape[1]))], 1).astype(np.float32)
    clip_transl = None
    if cfg.motion is not None:
        clip_transl = _use_motion(cfg, body, go, bp, xy, betas)
    rig = make_rig(cfg, rng, np.array([*xy[:, :, :].reshape(-1, 2).mean(0), 0.9]))
    cam_R = torch.as_tensor(rig.R_cam_from_world, dtype=body.dtype)
    centres = torch.as_tensor(rig.centers, dtype=body.dtype)

    truth_go = np.zeros((P, T, 3), np.float32)
    truth_transl = np.zeros((P, T, 3), np.float32)
    truth_joints = np.zeros((P, T, 24, 3), np.float32)
    # Per camera, per frame, per person slot (random order): the prediction.
    N = body.num_vertices
    verts = np.zeros((C, T, P, N, 3), np.float32)
    cam_t = np.zeros((C, T, P, 3), np.float32)
    kp3 = np.zeros((C, T, P, 24, 3), np.float32)
    kp2 = np.zeros((C, T, P, 24, 2), np.float32)
    bbox = np.zeros((C, T, P, 4), np.float32)
    valid = np.zeros((C, T, P), bool)
    order = np.stack([np.stack([rng.permutation(P) for _ in range(T)]) for _ in range(C)])  # [C, T, P] slot -> person
    slot_of = np.argsort(order, axis=-1)  # [C, T, P] person -> slot
    for p in range(P):
        bp_mat = axis_angle_to_matrix(torch.as_tensor(bp[p], dtype=torch.float64)).numpy()
        v0, j0 = _pose(body, go[p], bp_mat, np.repeat(betas[p:p + 1], T, 0))
        transl = np.zeros((T, 3))
        transl[:, :2] = xy[p] - j0[:, 0, :2]
        transl[:, 2] = -v0[..., 2].min(axis=1)
        if p == 0 and clip_transl is not None:
            transl = clip_transl.astype(np.float64)
        joints = j0 + transl[:, None]
        truth_go[p] = matrix_to_axis_angle(torch.as_tensor(go[p])).numpy()
        truth_transl[p], truth_joints[p] = transl, joints
        tt = lambda a: torch.as_tensor(np.asarray(a), dtype=body.dtype)  # noqa: E731
        err = apply_errors(cfg.errors, tt(go[p]), axis_angle_to_matrix(tt(bp[p])), tt(np.repeat(betas[p:p + 1], T, 0)),
                           tt(joints), cam_R.expand(T, C, 3, 3), centres.expand(T, C, 3), gen, cfg.fps)
        for c in range(C):
            cam = rig[c]
            vv, vj = _pose(body, err.global_orient[:, c].numpy(), err.body_pose[:, c].numpy(), err.betas[:, c].numpy())
            pelvis = joints[:, 0]
            ctr = cam.center
            pred_pelvis = ctr + err.depth_scale[:, c, None].numpy() * (pelvis - ctr) + err.pelvis_offset[:, c].numpy()
            shift = pred_pelvis - vj[:, 0]
            noise = torch.randn(vv.shape, generator=gen, dtype=torch.float64).numpy() * cfg.errors.surface_m
            vw = vv + shift[:, None] + noise
            jw = vj + shift[:, None]
            vc, jc = cam.to_cam(vw), cam.to_cam(jw)  # camera frame
            root_c = jc[:, 0]
            uv = (jc @ cam.K.T)
            uv = uv[..., :2] / np.maximum(uv[..., 2:], 1e-6)
            uvv = (vc @ cam.K.T)
            uvv = uvv[..., :2] / np.maximum(uvv[..., 2:], 1e-6)
            slots = slot_of[c, :, p]
            ok = ~err.missed[:, c].numpy() & (vc[..., 2].min(axis=1) > 0.1)
            ts = np.arange(T)
            verts[c, ts, slots] = vc - root_c[:, None]
            cam_t[c, ts, slots] = root_c
            kp3[c, ts, slots] = jc - root_c[:, None]
            kp2[c, ts, slots] = uv
            bbox[c, ts, slots] = np.concatenate([uvv.min(axis=1), uvv.max(axis=1)], -1)
            valid[c, ts, slots] = ok
    # Person slots are filled in list order: move the valid ones to the front of each frame.
    tracks = []
    true_t = np.arange(T) / cfg.fps
    for c in range(C):
        keep = rng.uniform(size=T) >= cfg.drop_prob
        keep[0] = True
        frames = np.flatnonzero(keep)
        times = true_t[frames] + float(cfg.clock_offsets.get(c, 0.0))
        if cfg.jitter_s > 0:
            times = times + rng.normal(0, cfg.jitter_s, len(frames))
        first = np.argsort(~valid[c][frames], axis=1, kind="stable")  # valid slots first
        take = lambda a: np.take_along_axis(a[frames], first.reshape(first.shape + (1,) * (a.ndim - 2)), axis=1)  # noqa: E731
        n = len(frames)
        tracks.append(CameraTrack(
            name=rig[c].name, frame_ids=frames.astype(np.int64), timestamps=times.astype(np.float64),
            vertices=take(verts[c]), cam_t=take(cam_t[c]), keypoints_3d=take(kp3[c]), keypoints_2d=take(kp2[c]),
            bbox=take(bbox[c]), focal_length=np.full((n, P), rig[c].K[0, 0]), score=np.ones((n, P)),
            valid=take(valid[c]),
        ))
    root = Path(out)
    truth = Result(true_t, tuple(rig.names), np.arange(P, dtype=np.int64), np.ones((P, T), bool),
                   np.zeros((P, T), bool), truth_go, bp.astype(np.float32), np.repeat(betas[:, None], T, 1),
                   truth_transl, truth_joints, np.zeros((P, T, C), np.float32), body.kind, body.fingerprint,
                   float(cfg.fps), {"source": "mvfuse synth capture", "seed": str(cfg.seed),
                                    "scenario": cfg.scenario, **({"motion": str(cfg.motion)} if cfg.motion else {})})
    truth.save(root / TRUTH_PATH)
    write_capture(root, tracks, layout=cfg.layout, file_format=cfg.file_format, fps=cfg.fps, rig=rig,
                  topology="body", ground_truth={"path": TRUTH_PATH, "format": "mvfuse-result"},
                  metadata={"source": "mvfuse synth capture", "seed": str(cfg.seed), "scenario": cfg.scenario,
                            "body_model": f"{body.kind}:{body.fingerprint}",
                            **({"motion": str(cfg.motion)} if cfg.motion else {})}, progress=progress)
    return SynthCapture(root, rig, truth)


def load_truth(capture_dir: str | Path) -> Result:
    """The ground truth of a synthetic capture (``[ground_truth]`` in its ``capture.toml``)."""
    from multiview.capture.layout import read_meta
    from multiview.result import load_result

    root = Path(capture_dir)
    gt = read_meta(root).ground_truth
    if not gt or "path" not in gt:
        raise FileNotFoundError(f"{root / 'capture.toml'}: no [ground_truth] path (not a synthetic capture)")
    return load_result(root / str(gt["path"]))


@dataclass(frozen=True)
class Accuracy:
    """Errors of an estimate against the truth over the person-frames both have.

    Attributes:
        mpjpe_mm: root-aligned mean per-joint position error (24 joints), millimetres.
        pa_mpjpe_mm: Procrustes-aligned MPJPE, millimetres.
        root_mm: world-frame pelvis position error, millimetres.
        orient_deg: global orientation error, degrees (``nan`` when the estimate has none).
        frames: person-frames compared.
    """

    mpjpe_mm: float
    pa_mpjpe_mm: float
    root_mm: float
    orient_deg: float
    frames: int

    def as_dict(self) -> dict[str, float | int | None]:
        return {k: (None if isinstance(v, float) and not np.isfinite(v) else (round(v, 2) if isinstance(v, float) else v))
                for k, v in self.__dict__.items()}


def joint_accuracy(joints: np.ndarray, truth_joints: np.ndarray, orient: np.ndarray | None = None,
                   truth_orient: np.ndarray | None = None) -> Accuracy:
    """:class:`Accuracy` of ``[N, 24, 3]`` world joints (and optional ``[N, 3]`` axis-angle orientations)."""
    from fusion_model.metrics import mpjpe, orientation_error_deg, pa_mpjpe

    if len(joints) == 0:
        nan = float("nan")
        return Accuracy(nan, nan, nan, nan, 0)
    j = torch.as_tensor(np.asarray(joints, np.float64))
    g = torch.as_tensor(np.asarray(truth_joints, np.float64))
    ori = float("nan")
    if orient is not None and truth_orient is not None:
        R = axis_angle_to_matrix(torch.as_tensor(np.asarray(orient, np.float64)))
        Rt = axis_angle_to_matrix(torch.as_tensor(np.asarray(truth_orient, np.float64)))
        ori = float(orientation_error_deg(R, Rt).mean())
    return Accuracy(float(mpjpe(j, g).mean()) * 1e3, float(pa_mpjpe(j, g).mean()) * 1e3,
                    float((j[:, 0] - g[:, 0]).norm(dim=-1).mean()) * 1e3, ori, int(len(joints)))


def match_people(result: Result, truth: Result) -> dict[int, int]:
    """Result person index -> truth person index, by median root distance (Hungarian); unmatched left out."""
    from scipy.optimize import linear_sum_assignment

    times = result.timestamps
    k = nearest(truth.timestamps, times)[0]
    cost = np.full((result.num_people, truth.num_people), 1e6)
    for p in range(result.num_people):
        v = result.valid[p]
        for q in range(truth.num_people):
            if v.any():
                cost[p, q] = float(np.median(np.linalg.norm(result.joints[p, v, 0] - truth.joints[q, k[v], 0], axis=-1)))
    rows, cols = linear_sum_assignment(cost)
    return {int(r): int(c) for r, c in zip(rows, cols) if cost[r, c] < 1.0}


def result_accuracy(result: Result, truth: Result) -> Accuracy:
    """:class:`Accuracy` of a reconstruction against a synthetic capture's truth.

    Frames are matched by timestamp (nearest truth frame); each estimated (not gap-filled)
    person-frame is compared with the true person nearest to its root. Identity errors are
    not accuracy errors here: :func:`match_people` checks identities.
    """
    k = nearest(truth.timestamps, result.timestamps)[0]
    p, t = np.nonzero(result.valid & ~result.filled)
    d = np.linalg.norm(result.joints[p, t, None, 0] - truth.joints[:, k[t], 0].transpose(1, 0, 2), axis=-1)
    q = np.argmin(d, axis=1) if len(p) else np.zeros(0, np.int64)
    return joint_accuracy(result.joints[p, t], truth.joints[q, k[t]], result.global_orient[p, t],
                          truth.global_orient[q, k[t]])


def input_accuracy(capture_dir: str | Path, truth: Result, body: BodyModel) -> dict[str, Accuracy]:
    """Per camera, the accuracy of its monocular input meshes (the single-view baseline).

    Joints are regressed from each prediction's vertices by the body model's joint regressor,
    taken to the world by the rig (which keeps the prediction's monocular depth); each
    detection is compared with the nearest true person. No orientation (a mesh has none).
    """
    from multiview.capture import read_capture

    cap = read_capture(capture_dir, progress=False)
    if cap.meta.topology != "body":
        raise ValueError(f"{capture_dir}: input accuracy needs body-topology predictions (synthetic captures)")
    reg = body.J_regressor.double().numpy()
    out = {}
    for name in cap.camera_names:
        tr, cam = cap.tracks[name], cap.rig[name]
        k = np.clip(np.asarray(tr.frame_ids), 0, truth.num_frames - 1)  # synthetic frame ids are true frames
        js, gs = [], []
        for t, p in zip(*np.nonzero(np.asarray(tr.valid))):
            pts = np.asarray(tr.vertices[t, p], np.float64) + np.asarray(tr.cam_t[t, p], np.float64)
            j = cam.to_world(reg @ pts)
            q = int(np.argmin(np.linalg.norm(truth.joints[:, k[t], 0] - j[0], axis=-1)))
            js.append(j)
            gs.append(truth.joints[q, k[t]])
        out[name] = joint_accuracy(np.array(js).reshape(-1, 24, 3), np.array(gs).reshape(-1, 24, 3))
    return out
