"""Accuracy of ``mvfuse calibrate person`` on synthetic captures with a known rig (docs/calibration.md).

Per case (cameras, motion, seed): a synthetic capture (the package's SAM 3D Body error model), the
rig calibrated from the person with the scale from depth and from ``--height`` (the true standing
height: the stand-in body with the person's betas at rest), board calibration of the same rig
(``calib.simulate``: a ChArUco board waved around the person's area, 0.5 px corner noise, 60
frames), and the fused MPJPE with the true and with the self-calibrated rig (moved rigidly onto the
true world so the metric compares the same frame). With ``--error-draws N`` each case is repeated
on new draws of the monocular errors (same rig, motion and person), and a table gives each
accuracy's median and worst over them beside what averaging the bodies' rotations allows at best
(:func:`rotation_averaging_limit`).

Usage: OMP_NUM_THREADS=1 python benchmarks/person_calib.py --out /tmp/person_bench [--error-draws N] [--json]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

MOTIONS = {"procedural-2": ("procedural", 2), "procedural-5": ("procedural", 5), "dance": ("dance", 3)}


def standing_height(truth, body) -> np.ndarray:
    import torch

    betas = torch.as_tensor(truth.betas[:, 0], dtype=body.dtype)
    P = betas.shape[0]
    with torch.no_grad():
        v = body(torch.eye(3, dtype=body.dtype).expand(P, 3, 3), torch.eye(3, dtype=body.dtype).expand(P, 21, 3, 3),
                 betas).vertices.numpy()
    return np.ptp(v[..., 1], axis=1)  # SMPL body frame: y up, rest pose


def board_errors(rig, rng) -> dict:
    from calib.board import parse_board
    from calib.extrinsics import calibrate_rig
    from calib.person import rig_errors
    from calib.simulate import observe, random_board_poses

    board = parse_board("charuco:7x9:0.08:0.06:DICT_6X6_250")
    poses = random_board_poses(rig, board, 60, rng, center=np.array([0.0, 0.0, 1.0]), spread_m=0.6)
    obs = observe(rig, board, poses, 0.5, rng)
    from calib.extrinsics import ExtrinsicsError

    try:
        res = calibrate_rig(list(rig), obs, require_all=True)
    except ExtrinsicsError as exc:  # cameras facing each other never see the board's printed side together
        return {"failed": str(exc)}
    e = rig_errors(res.rig, rig)
    e["gravity_deg"] = None  # a camera-0 world; gravity needs a floor board frame or an IMU
    e.pop("camera_height_m")
    return e


def rotation_averaging_limit(rig, truth, errors, rng: np.random.Generator, draws: int = 2000) -> dict:
    """The rig's worst relative rotation error that averaging the monocular bodies' rotations gives at best.

    Per view the error model turns the body by a random rotation about its pelvis, drawn in camera
    axes (``rot_deg``, times the view's back-facing boost), and projects the 2D keypoints from that
    body, so a view's keypoints are those of the true body seen by the camera turned about the
    pelvis: per frame they say nothing of that turn that its body does not (but the parallax
    across the body's depth, a few % of it). The best any calibration can then do is the weighted
    mean of each camera's per-frame turns (inverse-variance weights, the missed views left out);
    here drawn ``draws`` times on the capture's own rig and motion. The same turns tilt the world
    that ``rig_errors`` compares (its gravity aligns the rigs by the cameras' mean rotation), even
    with a floor found exactly: their mean's tilt is that share of the gravity error.

    Returns:
        Over the draws, the worst camera pair's error (``median_deg``, ``p_over_1deg``) and the
        gravity error's share (``gravity_median_deg``).
    """
    import torch

    from fusion_model.rotations import axis_angle_to_matrix
    from fusion_model.synth.errors import view_difficulty

    go = axis_angle_to_matrix(torch.as_tensor(truth.global_orient[0], dtype=torch.float64))
    centres = torch.as_tensor(rig.centers, dtype=torch.float64).expand(len(go), -1, -1)
    boost = view_difficulty(errors, go, torch.as_tensor(truth.joints[0], dtype=torch.float64), centres)[0].numpy()
    sd = np.deg2rad(errors.rot_deg) * boost[..., None]                          # [T, C, 3] camera axes
    R = rig.R_cam_from_world
    worst, tilt = np.zeros(draws), np.zeros(draws)
    for d in range(draws):
        w = (rng.uniform(size=boost.shape) >= errors.miss_prob)[..., None] / sd**2
        mean = (w * rng.normal(size=sd.shape) * sd).sum(0) / w.sum(0)           # [C, 3]
        worst[d] = max(np.linalg.norm(mean[b] - R[b] @ R[a].T @ mean[a])
                       for a in range(len(R)) for b in range(a + 1, len(R)))
        tilt[d] = np.linalg.norm(np.einsum("cji,cj->i", R, mean)[:2]) / len(R)  # world axes, z up
    worst, tilt = np.degrees(worst), np.degrees(tilt)
    return {"median_deg": round(float(np.median(worst)), 3), "p_over_1deg": round(float(np.mean(worst > 1.0)), 3),
            "gravity_median_deg": round(float(np.median(tilt)), 3)}


def fused(capture: Path, rig_path: Path | None, out: Path) -> dict:
    from multiview.reconstruct import reconstruct
    from multiview.synth_capture import load_truth, result_accuracy

    reconstruct(capture, out, rig=rig_path, progress=False)
    from multiview.result import load_result

    return result_accuracy(load_result(out), load_truth(capture)).as_dict()


def summarise(e: dict) -> dict:
    if "failed" in e:
        return e
    return {"rot_deg_max": round(max(e["relative_rotation_deg"].values()), 3),
            "centre_m_max": round(max(e["center_m"].values()), 4),
            "scale": round(e["scale"], 4),
            "gravity_deg": None if e.get("gravity_deg") is None else round(e["gravity_deg"], 2),
            **({"height_m_max": round(max(e["camera_height_m"].values()), 3)} if "camera_height_m" in e else {})}


def run_case(out: Path, cameras: int, motion: str, frames: int, dance_file: Path | None, do_fuse: bool,
             error_correlation_s: float = 0.0, error_seed: int | None = None) -> dict:
    from calib.io import save_rig
    from calib.person import align_rig, calibrate_from_people, rig_errors
    from calib.person_check import split_half_check
    from fusion_model.body import load_body_model
    from fusion_model.synth.errors import DEFAULT_ERRORS
    from multiview.capture import read_capture
    from multiview.person_inputs import person_inputs
    from multiview.synth_capture import SynthCaptureConfig, synth_capture

    kind, seed = MOTIONS[motion]
    name = f"c{cameras}_{motion}"
    root = out / (name if error_seed is None else f"{name}_e{error_seed}")
    body = load_body_model("standin")
    cfg = SynthCaptureConfig(cameras=cameras, frames=frames, seed=seed, layout="packed",
                             motion=str(dance_file) if kind == "dance" else None,
                             errors=replace(DEFAULT_ERRORS, correlation_s=error_correlation_s), error_seed=error_seed)
    sc = synth_capture(root, cfg, body)
    H = float(standing_height(sc.truth, body)[0])
    cap = read_capture(root, load_rig=False, progress=False)
    cams, dets, _, _ = person_inputs(cap)  # image size from the capture's rig file (sizes only)
    row = {"case": name, "cameras": cameras, "motion": motion, "frames": frames, "fps": cfg.fps if kind != "dance" else 60,
           "true_height_m": round(H, 3), "error_correlation_s": error_correlation_s, "error_seed": error_seed}
    for label, h in (("depth", None), ("height", H)):
        t0 = time.perf_counter()
        res = calibrate_from_people(cams, dets, height_m=h)
        row[f"person_{label}"] = {**summarise(rig_errors(res.rig, sc.rig)), "seconds": round(time.perf_counter() - t0, 1),
                                  "rms_px": round(res.rms_px, 2), "up": res.up_source,
                                  "estimated_height_m": round(res.estimated_height_m, 3), "height_from": res.height_source,
                                  "warnings": len(res.warnings)}
        if label == "height":
            est = res
    # The data's own estimate of the error (calib.person_check), against the depth-scale rig's true one.
    check, _ = split_half_check(cams, dets)
    row["split_half"] = {"rotation_deg": round(check.rotation_deg, 3), "centre_m": round(check.centre_m, 4)}
    # The limit depends on the rig and the motion only, the same for every error draw: the first's.
    row["rotation_limit"] = (rotation_averaging_limit(sc.rig, sc.truth, cfg.errors, np.random.default_rng(seed))
                             if error_seed is None else None)
    row["board"] = summarise(board_errors(sc.rig, np.random.default_rng(seed)))
    if do_fuse:
        aligned = align_rig(est.rig, sc.rig)
        save_rig(aligned, root / "person_rig_aligned.toml")
        row["fused_true_rig"] = fused(root, None, root / "fused_true.npz")
        row["fused_person_rig"] = fused(root, root / "person_rig_aligned.toml", root / "fused_person.npz")
    return row


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--frames", type=int, default=300)
    ap.add_argument("--cameras", type=int, nargs="+", default=[2, 4])
    ap.add_argument("--motions", nargs="+", default=list(MOTIONS))
    ap.add_argument("--dance", type=Path, help="the dance clip imported by 'mvfuse motion import' (for motion 'dance')")
    ap.add_argument("--no-fuse", action="store_true", help="skip the fused-MPJPE comparison (reconstruct twice per case)")
    ap.add_argument("--error-correlation", type=float, default=0.0, metavar="SECONDS",
                    help="time constant of the monocular errors over the frames (default 0: independent per frame)")
    ap.add_argument("--error-draws", type=int, default=1, metavar="N",
                    help="per case, N draws of the monocular errors on the same rig and motion (the first is the "
                         "case's own; error seeds 1..N-1 after it) and a summary of each accuracy over them")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    rows = []
    for c in args.cameras:
        for m in args.motions:
            if MOTIONS[m][0] == "dance" and args.dance is None:
                continue
            for k in range(args.error_draws):
                rows.append(run_case(args.out, c, m, args.frames, args.dance, not args.no_fuse, args.error_correlation,
                                     None if k == 0 else k))
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    if args.error_draws > 1:
        print(over_draws(rows), file=sys.stderr)
    if args.json:
        print(json.dumps(rows, indent=1))
    return 0


SUMMARISED = (("rotation (deg)", "person_depth", "rot_deg_max"),
              ("centres, depth (cm)", "person_depth", "centre_m_max"),
              ("centres, --height (cm)", "person_height", "centre_m_max"),
              ("gravity (deg)", "person_depth", "gravity_deg"))


def over_draws(rows: list[dict]) -> str:
    """A markdown table: per case and accuracy, the median and the worst over the error draws."""
    lines = ["| case | draws | " + " | ".join(f"{t}: median / worst" for t, _, _ in SUMMARISED)
             + " | rotation, averaging limit: median / P(> 1 deg) | gravity, its share: median |",
             "| --- | ---: |" + " ---: |" * (len(SUMMARISED) + 2)]
    for case in dict.fromkeys(r["case"] for r in rows):
        rs = [r for r in rows if r["case"] == case]
        cells = []
        for title, part, key in SUMMARISED:
            v = np.array([r[part][key] for r in rs], float) * (100 if "cm" in title else 1)
            cells.append(f"{np.median(v):.2f} / {v.max():.2f}")
        lim = rs[0]["rotation_limit"]  # the first draw's (error seed None): the rig and motion's
        cells += [f"{lim['median_deg']:.2f} / {lim['p_over_1deg']:.2f}", f"{lim['gravity_median_deg']:.2f}"]
        lines.append(f"| {case} | {len(rs)} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


if __name__ == "__main__":
    sys.exit(main())
