"""``mvfuse rig``: convert rig calibration files between formats and show what a rig holds."""

from __future__ import annotations

import argparse
import json
import warnings
from pathlib import Path

from multiview.cli import add_subcommand


def rig_summary(rig) -> dict[str, object]:  # noqa: ANN001 - calib.Rig, imported lazily
    """JSON-ready summary: world origin, metadata and per camera size, intrinsics, centre (m, world)
    and viewing direction (unit, world)."""
    cams = []
    for c in rig.cameras:
        cams.append({
            "name": c.name, "width": c.width, "height": c.height, "model": c.model,
            "fx": float(c.K[0, 0]), "fy": float(c.K[1, 1]), "cx": float(c.K[0, 2]), "cy": float(c.K[1, 2]),
            "dist": c.dist.tolist(),
            "centre_m": [round(float(v), 6) for v in c.center],
            "viewing_direction": [round(float(v), 6) for v in c.viewing_direction],
            "serial": c.serial,
            "gravity_cam": None if c.gravity_cam is None else c.gravity_cam.tolist(),
        })
    return {"world_origin": rig.world_origin, "metadata": dict(rig.metadata), "cameras": cams}


def _table(summary: dict[str, object]) -> str:
    head = ("camera", "size", "fx", "fy", "cx", "cy", "centre (m)", "viewing direction")
    rows = [head]
    for c in summary["cameras"]:  # type: ignore[union-attr]
        rows.append((
            c["name"], f"{c['width']}x{c['height']}", f"{c['fx']:.2f}", f"{c['fy']:.2f}", f"{c['cx']:.2f}", f"{c['cy']:.2f}",
            "({:+.3f}, {:+.3f}, {:+.3f})".format(*c["centre_m"]),
            "({:+.3f}, {:+.3f}, {:+.3f})".format(*c["viewing_direction"]),
        ))
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    lines = ["  ".join(v.ljust(w) if i == 0 else v.rjust(w) for i, (v, w) in enumerate(zip(r, widths))) for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines)


def _show(args: argparse.Namespace) -> int:
    from calib.io import detect_format, load_rig

    rig = load_rig(args.rig, args.fmt)
    summary = rig_summary(rig)
    if args.json:
        print(json.dumps(summary, indent=2))
        return 0
    # The format this file was read as, not the one it was first converted from (metadata).
    fmt = args.fmt or detect_format(args.rig).name
    print(f"{args.rig}: {len(rig)} cameras, world origin '{rig.world_origin}', read as {fmt}")
    print(_table(summary))
    return 0


def _convert(args: argparse.Namespace) -> int:
    from calib.io import load_rig, save_rig

    rig = load_rig(args.input, args.from_fmt)
    out = Path(args.output)
    if out.exists() and not args.force and (out.is_file() or any(out.iterdir())):
        raise ValueError(f"{out}: already exists (pass --force to overwrite)")
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        fmt = save_rig(rig, out, args.to_fmt)
    for w in caught:
        print(f"warning: {w.message}")
    print(f"{args.input} ({rig.metadata.get('source_format', 'mvfuse')}) -> {out} ({fmt.name}): {len(rig)} cameras")
    return 0


def _formats(args: argparse.Namespace) -> int:
    from calib.io import list_formats

    fmts = list_formats()
    if args.json:
        print(json.dumps([{"name": f.name, "layout": f.layout, "description": f.description} for f in fmts], indent=2))
        return 0
    width = max(len(f.name) for f in fmts)
    for f in fmts:
        print(f"{f.name.ljust(width)}  {f.layout:4}  {f.description}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "rig", "convert rig calibration files between formats, show a rig",
                       "mvfuse rig convert Calib.toml rig.toml && mvfuse rig show rig.toml")
    rsub = p.add_subparsers(dest="rig_command", metavar="SUBCOMMAND")

    c = add_subcommand(rsub, "convert", "convert a rig file or directory to another format",
                       "mvfuse rig convert Calib_qualisys.toml colmap_model/ --to colmap")
    c.add_argument("input", help="rig file or directory (format detected from its content unless --from)")
    c.add_argument("output", help="output file or directory")
    c.add_argument("--from", dest="from_fmt", metavar="FMT", help="input format (see 'mvfuse rig formats')")
    c.add_argument("--to", dest="to_fmt", metavar="FMT",
                   help="output format; default from the output name (.toml -> mvfuse, Calib*.toml -> pose2sim, "
                        "calibration.toml -> anipose, camera_array.toml -> caliscope)")
    c.add_argument("--force", action="store_true", help="overwrite an existing output")
    c.set_defaults(func=_convert)

    s = add_subcommand(rsub, "show", "print a rig's cameras: size, intrinsics, centre and viewing direction",
                       "mvfuse rig show Calib_qualisys.toml --json")
    s.add_argument("rig", help="rig file or directory")
    s.add_argument("--from", dest="fmt", metavar="FMT", help="input format (default: detected)")
    s.add_argument("--json", action="store_true", help="print a JSON object instead of a table")
    s.set_defaults(func=_show)

    f = add_subcommand(rsub, "formats", "list the rig formats mvfuse reads and writes", "mvfuse rig formats")
    f.add_argument("--json", action="store_true", help="print JSON")
    f.set_defaults(func=_formats)
