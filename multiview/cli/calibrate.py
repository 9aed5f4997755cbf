"""``mvfuse calibrate intrinsics|rig``: calibrate cameras from board images or videos.

``intrinsics``: one camera per ``--images`` pattern or ``--video`` file -> a rig file holding
each camera's K and distortion (identity poses, ``world_origin = "unknown"``).
``rig``: intrinsics from a rig file plus synchronised board views per camera -> the cameras'
``cam_from_world`` poses after one global bundle adjustment, in a floor, gravity or
reference-camera world frame.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from multiview.cli import add_subcommand

_BOARD_HELP = ("board spec: 'chessboard:COLSxROWS:SQUARE_M' (inner corners, e.g. chessboard:9x6:0.025) or "
               "'charuco:SQXxSQY:SQUARE_M:MARKER_M:DICT[:inverted][:legacy]' (squares, e.g. "
               "charuco:5x7:0.04:0.02:DICT_6X6_250); lengths in metres")


def _console():
    from rich.console import Console

    # Tables go to stderr (stdout stays clean for --json); keep them readable when piped.
    return Console(file=sys.stderr, width=None if sys.stderr.isatty() else 140)


def _detector(args: argparse.Namespace):
    from calib.board import parse_board
    from calib.detect import BoardDetector

    board = parse_board(args.board)
    return board, BoardDetector(board, args.chessboard_method)


_HINT_SAMPLE = 8  # views re-detected per alternative board size when the board is found nowhere


def _check_found(args: argparse.Namespace, board, cam: str, kind: str, src: str, dets: list) -> None:
    """A board found in no view: say what the spec means and try the sizes the user may have meant."""
    if any(len(d.ids) for d in dets):
        return
    from calib.detect import BoardDetector, detect_images, detect_video, expand_images
    from calib.sanity import board_not_found_hint

    if kind == "images":
        paths = expand_images(src)
        sample = [paths[i] for i in np.unique(np.linspace(0, len(paths) - 1, _HINT_SAMPLE).astype(int))]

        def found(b) -> int:
            return sum(bool(len(d.ids)) for d in detect_images(b, sample, BoardDetector(b, args.chessboard_method),
                                                              progress=False))
    else:
        every = max(args.every, len(dets) * args.every // _HINT_SAMPLE or 1)

        def found(b) -> int:
            return sum(bool(len(d.ids)) for d in detect_video(b, src, every, BoardDetector(b, args.chessboard_method),
                                                             progress=False))
    raise ValueError(f"camera '{cam}': the board was found in 0 of {len(dets)} views: "
                     f"{board_not_found_hint(board, found)}")


def _print_warnings(con, warnings: list[str]) -> None:
    for w in warnings:
        con.print(f"[yellow]warning: {w}[/yellow]")


def _intrinsics(args: argparse.Namespace) -> int:
    from calib.detect import detect_images, detect_video, expand_images
    from calib.intrinsics import calibrate_intrinsics
    from calib.io import save_rig
    from calib.report import intrinsics_dict, intrinsics_figure, intrinsics_table
    from calib.rig import Rig
    from calib.sanity import board_unit_warnings

    board, det = _detector(args)
    warnings = board_unit_warnings(board)
    sources = [("images", p) for p in args.images or []] + [("video", v) for v in args.video or []]
    if not sources:
        raise ValueError("give one --images pattern or --video file per camera")
    names = args.names or [f"cam{i}" for i in range(len(sources))]
    if len(names) != len(sources):
        raise ValueError(f"--names gives {len(names)} names for {len(sources)} cameras (--images/--video)")
    progress = not args.no_progress
    results = []
    for name, (kind, src) in zip(names, sources):
        if kind == "images":
            dets = detect_images(board, expand_images(src), det, progress=progress, desc=f"{name}: detecting")
        else:
            dets = detect_video(board, src, args.every, det, progress=progress, desc=f"{name}: detecting")
        _check_found(args, board, name, kind, src, dets)
        results.append(calibrate_intrinsics(dets, name, fix_k3=not args.free_k3, fisheye=args.fisheye,
                                            reject_outliers=not args.keep_outliers))
    meta = {"calibration": "mvfuse calibrate intrinsics", "board": board.spec(),
            **{f"rms_px.{r.camera.name}": f"{r.rms_px:.4f}" for r in results}}
    rig = Rig(tuple(r.camera for r in results), "unknown", meta)
    fmt = save_rig(rig, args.output)
    out = intrinsics_dict(results)
    out["output"], out["format"], out["warnings"] = str(args.output), fmt.name, warnings
    if args.figure:
        out["figure"] = str(intrinsics_figure(results, args.figure))
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        con = _console()
        con.print(intrinsics_table(results))
        _print_warnings(con, warnings)
        for r in results:
            for w in r.warnings:
                con.print(f"[yellow]{r.camera.name}: {w}[/yellow]")
        con.print(f"wrote {args.output} ({fmt.name})" + (f" and {args.figure}" if args.figure else ""))
    return 0


def _pairs(values: list[str] | None, flag: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for v in values or []:
        cam, sep, src = v.partition("=")
        if not sep or not cam or not src:
            raise ValueError(f"{flag} expects CAM=SOURCE (a camera name from the intrinsics file), got '{v}'")
        if cam in out:
            raise ValueError(f"{flag}: camera '{cam}' given twice")
        out[cam] = src
    return out


def _image_observations(board, det, cam: str, pattern: str, progress: bool):
    from dataclasses import replace

    from calib.detect import detect_images, expand_images

    dets = detect_images(board, expand_images(pattern), det, progress=progress, desc=f"{cam}: detecting")
    numbers = [d.frame_index for d in dets]
    if None in numbers or len(set(numbers)) != len(numbers):
        # No usable frame number in the names: match cameras by sorted position instead.
        dets = [replace(d, frame_index=i) for i, d in enumerate(dets)]
    return dets


def _rig(args: argparse.Namespace) -> int:
    from calib.detect import detect_video
    from calib.extrinsics import calibrate_rig
    from calib.io import load_rig, save_rig
    from calib.report import rig_dict, rig_figure, rig_table
    from calib.rig import Rig
    from calib.sync import match_by_timestamp, read_timestamps_csv
    from calib.sanity import board_unit_warnings, rig_scale_warnings
    from calib.world import world_from_floor_board, world_from_gravity

    board, det = _detector(args)
    intr = load_rig(args.intrinsics)
    images, videos = _pairs(args.images, "--images"), _pairs(args.video, "--video")
    both = sorted(set(images) & set(videos))
    if both:
        raise ValueError(f"camera(s) {both} given both --images and --video")
    sources = {**images, **videos}
    if len(sources) < 2:
        raise ValueError("give at least two cameras as --images CAM=GLOB or --video CAM=FILE")
    unknown = sorted(set(sources) - set(intr.names))
    if unknown:
        raise ValueError(f"camera(s) {unknown} are not in {args.intrinsics}, which has {intr.names}")
    order = [n for n in intr.names if n in sources]
    progress = not args.no_progress
    obs = {}
    for cam in order:
        if cam in images:
            obs[cam] = _image_observations(board, det, cam, images[cam], progress)
        else:
            obs[cam] = detect_video(board, videos[cam], args.every, det, progress=progress, desc=f"{cam}: detecting")
        _check_found(args, board, cam, "images" if cam in images else "video", sources[cam], obs[cam])
    key = None
    if args.timestamps:
        obs, key = match_by_timestamp(obs, read_timestamps_csv(args.timestamps),
                                      None if args.tolerance_ms is None else args.tolerance_ms / 1e3)
    res = calibrate_rig([intr[n] for n in order], obs, refine_intrinsics=args.refine_intrinsics,
                        require_all=not args.allow_partial)
    rig = res.rig
    if args.floor_frame is not None:
        shared = key.get((order[0], args.floor_frame)) if key is not None else args.floor_frame
        if shared is None or shared not in res.world_from_board:
            raise ValueError(f"--floor-frame {args.floor_frame}: no board pose for that frame (frames with the board "
                             f"seen by 2+ cameras: {sorted(res.world_from_board)[:20]}...)")
        R_wb, t_wb = res.world_from_board[shared]
        ref = rig[res.reference]  # world = reference camera here, so cam_from_board = world_from_board
        rig = world_from_floor_board(rig, ref.name, ref.R @ R_wb, ref.R @ t_wb + ref.t)
    elif any(c.gravity_cam is not None for c in rig):
        rig = world_from_gravity(rig, res.reference)
    res = res.in_world(rig)
    meta = {**rig.metadata, "board": board.spec(), "rms_px": f"{res.rms_px:.4f}",
            **{f"rms_px.{n}": f"{e:.4f}" for n, e in res.camera_rms_px.items()}}
    rig = Rig(rig.cameras, rig.world_origin, meta)
    fmt = save_rig(rig, args.output)
    warnings = board_unit_warnings(board) + rig_scale_warnings(rig, board, res.world_from_board)
    out = rig_dict(res)
    out["output"], out["format"], out["warnings"] = str(args.output), fmt.name, warnings
    if args.figure:
        out["figure"] = str(rig_figure(res, args.figure))
    if args.json:
        print(json.dumps(out, indent=2))
    else:
        con = _console()
        con.print(rig_table(res))
        _print_warnings(con, warnings)
        if res.dropped:
            con.print(f"[yellow]dropped {len(res.dropped)} outlier observation(s): "
                      + ", ".join(f"{c}#{f}" for c, f in res.dropped) + "[/yellow]")
        if rig.world_origin == "camera0":
            con.print(f"[yellow]world frame = camera '{res.reference}' (y down, not z up); pass --floor-frame K "
                      "with a frame where the board lies on the floor for a z-up world[/yellow]")
        con.print(f"bundle adjustment: {res.initial_rms_px:.3f} -> {res.rms_px:.3f} px in {res.ba_seconds:.2f} s; "
                  f"wrote {args.output} ({fmt.name})" + (f" and {args.figure}" if args.figure else ""))
    return 0


def _person(args: argparse.Namespace) -> int:
    from calib.io import load_rig, save_rig
    from calib.person import calibrate_from_people
    from calib.report import person_figure
    from calib.rig import Rig
    from multiview.capture import read_capture
    from multiview.person_inputs import person_inputs

    cap = read_capture(args.capture, load_rig=False, progress=not args.no_progress)
    intr = load_rig(args.intrinsics) if args.intrinsics else None
    sizes = _pairs([s for s in args.image_size or [] if "=" in s], "--image-size")
    plain = [s for s in args.image_size or [] if "=" not in s]
    cams, dets, notes, _ = person_inputs(cap, intrinsics=intr, frames=args.frames, image_sizes=sizes,
                                         image_size=plain[-1] if plain else None)
    settings = {"height_m": args.height, "require_all": not args.allow_partial}   # the check calibrates alike
    res = calibrate_from_people(cams, dets, **settings)
    check, check_error = None, None
    if args.check:
        from calib.person import PersonCalibrationError
        from calib.person_check import split_half_check

        try:
            check = split_half_check(cams, dets, **settings)[0]
        except PersonCalibrationError as exc:      # the rig stands; only the check could not be made
            check_error = f"split-half check not possible: {exc}"
    meta = {**res.rig.metadata, "capture": str(args.capture)}
    rig = Rig(res.rig.cameras, res.rig.world_origin, meta)
    fmt = save_rig(rig, args.output)
    out = res.as_dict()
    out["intrinsics"] = notes
    out["output"], out["format"] = str(args.output), fmt.name
    if args.figure:
        out["figure"] = str(person_figure(res, args.figure))
    if args.check:
        out["split_half_check"] = check.as_dict() if check else {"error": check_error}
    if args.json:
        print(json.dumps(out, indent=2))
        return 0
    from rich.table import Table

    con = _console()
    t = Table(title="rig from the person")
    for col in ("camera", "RMS px", "observations", "frames", "centre (m)"):
        t.add_column(col, justify="left" if col == "camera" else "right")
    for c in rig:
        t.add_row(c.name, f"{res.camera_rms_px[c.name]:.2f}", str(res.camera_observations[c.name]),
                  str(res.camera_frames[c.name]), " ".join(f"{v:+.3f}" for v in c.center))
    con.print(t)
    for n in notes:
        con.print(n)
    height = (f", standing height {res.estimated_height_m:.3f} m (from the {res.height_source})"
              if res.estimated_height_m == res.estimated_height_m else "")
    con.print(f"{res.frames_used} frames, {res.points} keypoints triangulated, up to {res.people_per_frame} "
              f"person(s) per frame; scale from {res.scale_source}{height}; up from the {res.up_source}")
    for n, why in res.unconnected.items():
        con.print(f"[yellow]{n}: not calibrated: {why}[/yellow]")
    for w in res.warnings:
        con.print(f"[yellow]warning: {w}[/yellow]")
    if check is not None:
        con.print(f"split-half check ({check.frames[0]} + {check.frames[1]} frames): the halves' rigs differ by up to "
                  f"{check.rotation_deg:.2f} deg (relative rotation) and {100 * check.centre_m:.1f} cm (centres); the "
                  f"whole walk's rig was off by a quarter to all of that on synthetic walks (docs/calibration.md): "
                  f"if that is more than you can accept, walk longer through the volume or use a board")
    elif check_error:
        con.print(f"[yellow]{check_error}[/yellow]")
    con.print(f"adjustment: {res.initial_rms_px:.2f} -> {res.rms_px:.2f} px in {res.ba_seconds:.1f} s; wrote "
              f"{args.output} ({fmt.name})" + (f" and {args.figure}" if args.figure else ""))
    return 0


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--board", required=True, help=_BOARD_HELP)
    p.add_argument("-o", "--output", required=True, type=Path, help="rig file to write (.toml: mvfuse's format)")
    p.add_argument("--every", type=int, default=1, metavar="N", help="use every N-th video frame (default 1)")
    p.add_argument("--chessboard-method", choices=("classic", "sb"), default="classic",
                   help="chessboard detector: findChessboardCorners+cornerSubPix (classic) or findChessboardCornersSB")
    p.add_argument("--json", action="store_true", help="print per-camera RMS (px), K, distortion and poses as JSON")
    p.add_argument("--figure", type=Path, metavar="PNG", help="save a figure of the errors (and the camera layout)")
    p.add_argument("--no-progress", action="store_true", help="no progress bars")


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "calibrate", "calibrate cameras from board images or videos (intrinsics, then the rig), or from the people in a capture",
                       "mvfuse calibrate intrinsics --board chessboard:9x6:0.025 --images 'left/*.jpg' -o intr.toml")
    csub = p.add_subparsers(dest="calibrate_command", metavar="SUBCOMMAND")

    s = add_subcommand(csub, "intrinsics", "K and distortion per camera (one camera per --images or --video)",
                       "mvfuse calibrate intrinsics --board charuco:5x7:0.04:0.02:DICT_6X6_250 "
                       "--images 'cam0/*.png' --images 'cam1/*.png' --names front side -o intr.toml --figure intr.png")
    _common(s)
    s.add_argument("--images", action="append", metavar="GLOB", help="images of one camera (repeat per camera)")
    s.add_argument("--video", action="append", metavar="FILE", help="video of one camera (repeat per camera)")
    s.add_argument("--names", nargs="+", help="camera names, in the order of --images then --video (default cam0, cam1, ...)")
    s.add_argument("--free-k3", action="store_true", help="also fit k3 (default: held at 0, safer with few views)")
    s.add_argument("--fisheye", action="store_true", help="fisheye model (cv2.fisheye, k1..k4)")
    s.add_argument("--keep-outliers", action="store_true", help="keep views with outlying reprojection error")
    s.set_defaults(func=_intrinsics)

    r = add_subcommand(csub, "rig", "camera poses from synchronised board views, one global bundle adjustment",
                       "mvfuse calibrate rig --board charuco:5x7:0.04:0.02:DICT_6X6_250 --intrinsics intr.toml "
                       "--video front=front.mp4 --video side=side.mp4 --floor-frame 120 -o rig.toml --figure rig.png")
    _common(r)
    r.add_argument("--intrinsics", required=True, type=Path, help="rig file with each camera's intrinsics")
    r.add_argument("--images", action="append", metavar="CAM=GLOB",
                   help="board images of camera CAM; frames match across cameras by the number in the file name "
                        "(else by sorted position)")
    r.add_argument("--video", action="append", metavar="CAM=FILE", help="board video of camera CAM (frames match by index)")
    r.add_argument("--timestamps", type=Path, metavar="CSV",
                   help="match frames by time instead: CSV with columns camera,frame,time_s (one shared clock)")
    r.add_argument("--tolerance-ms", type=float, help="largest time difference within one instant (default: half a frame)")
    r.add_argument("--floor-frame", type=int, metavar="K",
                   help="frame K (of the first camera) shows the board lying on the floor: world z up, floor z = 0")
    r.add_argument("--refine-intrinsics", action="store_true", help="also refine K and distortion in the adjustment")
    r.add_argument("--allow-partial", action="store_true",
                   help="write the connected cameras even if some cannot be connected (default: error)")
    r.set_defaults(func=_rig)

    pp = add_subcommand(csub, "person", "camera poses from the people in a capture (SAM 3D Body predictions), no board",
                        "mvfuse calibrate person CAPTURE -o rig.toml --height 1.78 --figure rig.png")
    pp.add_argument("capture", type=Path, help="capture directory (capture.toml); its own rig file, if any, is ignored")
    pp.add_argument("-o", "--output", required=True, type=Path, help="rig file to write (.toml: mvfuse's format)")
    pp.add_argument("--intrinsics", type=Path, metavar="RIG",
                    help="rig file with each camera's intrinsics (default: the predictions' focal_length and the image centre)")
    pp.add_argument("--height", type=float, metavar="METRES",
                    help="the person's standing height: sets the scale, matched to the height measured from the person's bone lengths (default: the predictions' depth)")
    pp.add_argument("--frames", metavar="START:END", help="timeline frames to use (END exclusive), e.g. 0:300")
    pp.add_argument("--image-size", action="append", metavar="[CAM=]WxH",
                    help="image size when the capture has no media (per camera, or one for all)")
    pp.add_argument("--allow-partial", action="store_true",
                    help="write the connected cameras even if some cannot be connected (default: error)")
    pp.add_argument("--check", action="store_true",
                    help="also calibrate the two halves of the walk apart and report how far their rigs differ: 1-4x "
                         "the whole rig's error on synthetic walks, whatever the estimator's errors (docs/calibration.md; "
                         "doubles the time)")
    pp.add_argument("--json", action="store_true", help="print the result (per-camera RMS, poses, scale, warnings) as JSON")
    pp.add_argument("--figure", type=Path, metavar="PNG", help="save a figure of the rig with the person's trajectory")
    pp.add_argument("--no-progress", action="store_true", help="no progress bars")
    pp.set_defaults(func=_person)
