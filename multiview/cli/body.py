"""``mvfuse body``: write the license-free stand-in body model, or summarise a body-model file."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from multiview.cli import add_subcommand


def body_summary(source: str | Path) -> dict[str, object]:
    """Summary of an SMPL-format model (a ``.pkl``/``.npz`` path, or ``"standin"``).

    Keys: ``source``, ``kind``, ``vertices``, ``faces``, ``joints``, ``betas``,
    ``height_m`` (rest pose, betas = 0: highest minus lowest vertex along y), ``description``.
    """
    from fusion_model.body import load_body_arrays

    arrays = load_body_arrays(source)
    y = arrays.v_template[:, 1]
    return {
        "source": arrays.source,
        "kind": arrays.kind,
        "vertices": arrays.num_vertices,
        "faces": int(arrays.faces.shape[0]),
        "joints": int(arrays.J_regressor.shape[0]),
        "betas": arrays.num_betas,
        "height_m": round(float(y.max() - y.min()), 4),
        "description": arrays.description,
    }


def _print_summary(summary: dict[str, object], as_json: bool) -> None:
    if as_json:
        print(json.dumps(summary, indent=2))
        return
    print(f"{summary['source']}: {summary['kind']}, {summary['vertices']} vertices, {summary['faces']} faces, "
          f"{summary['joints']} joints, {summary['betas']} betas, rest height {summary['height_m']:.3f} m")
    first_line = str(summary["description"]).splitlines()[0] if summary["description"] else ""
    if first_line:
        print(f"  {first_line}")


def _standin(args: argparse.Namespace) -> int:
    from fusion_model.standin import cache_path, standin_arrays, write_standin_npz

    out = Path(args.output)
    if out.suffix.lower() != ".npz":
        raise ValueError(f"{out}: the stand-in is written as an .npz file; give a name ending in .npz")
    if out.exists() and not args.force:
        raise ValueError(f"{out}: already exists (pass --force to overwrite)")
    write_standin_npz(out)
    summary = body_summary(out)
    summary["cache"] = str(cache_path())
    if args.preview:
        from fusion_model.standin.preview import render_preview

        arrays = standin_arrays()
        joints = arrays["J_regressor"] @ arrays["v_template"]
        summary["preview"] = str(render_preview(args.preview, [("rest", arrays["v_template"], joints)],
                                                arrays["f"]))
    _print_summary(summary, args.json)
    if not args.json:
        print(f"  wrote {out.resolve()}" + (f" and {summary['preview']}" if args.preview else ""))
    return 0


def _info(args: argparse.Namespace) -> int:
    _print_summary(body_summary(args.model), args.json)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, "body", "body models: write the stand-in, summarise a model file",
                       "mvfuse body standin -o standin.npz --preview standin.png")
    bsub = p.add_subparsers(dest="body_command", metavar="SUBCOMMAND")

    s = add_subcommand(bsub, "standin",
                       "write the license-free procedural stand-in body (SMPL file format, not SMPL) to an .npz",
                       "mvfuse body standin -o standin.npz --preview standin.png")
    s.add_argument("-o", "--output", required=True, help="output .npz path")
    s.add_argument("--preview", metavar="PNG", help="also render the rest mesh (front and side) to this PNG")
    s.add_argument("--force", action="store_true", help="overwrite an existing output file")
    s.add_argument("--json", action="store_true", help="print the summary as JSON")
    s.set_defaults(func=_standin)

    i = add_subcommand(bsub, "info", "summarise a body model (.pkl, .npz, or 'standin')",
                       "mvfuse body info standin.npz --json")
    i.add_argument("model", help="a .pkl or .npz SMPL-format file, or 'standin'")
    i.add_argument("--json", action="store_true", help="print the summary as JSON")
    i.set_defaults(func=_info)
