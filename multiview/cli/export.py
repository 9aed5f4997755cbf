"""``mvfuse export``: a result file to AMASS npz, BVH, CSV/JSON joints or an animated GLB."""

from __future__ import annotations

import argparse

from multiview.cli import add_subcommand


def register(sub: argparse._SubParsersAction) -> None:
    from multiview.export import FORMATS

    p = add_subcommand(
        sub, "export", "export a reconstruction result for other tools (AMASS npz, BVH, CSV/JSON joints, GLB)",
        "mvfuse export demo/result.npz --to bvh -o demo/motion.bvh",
    )
    p.add_argument("result", help="result .npz from 'mvfuse reconstruct'")
    p.add_argument("--to", required=True, choices=sorted(FORMATS), help="format (see docs/reconstruction.md)")
    p.add_argument("-o", "--out", required=True,
                   help="output file; several people (or runs) get _person<ID>[_part<K>] before the suffix")
    p.add_argument("--body", help="body model the result was made with (default: the stand-in, when it was)")
    p.add_argument("--frame", choices=("z-up", "y-up"),
                   help="amass (default z-up, AMASS's own) and bvh (default y-up): the frame written")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from multiview.export import NEEDS_BODY, export_result
    from multiview.result import load_result

    result = load_result(args.result)
    body = None
    if args.to in NEEDS_BODY:
        from fusion_model.body import load_body_model

        if args.body is None and result.body_model != "mvfuse-standin":
            raise ValueError(f"{args.result} was made with body model '{result.body_model}': pass --body with its file")
        body = load_body_model(args.body or "standin")
    for path in export_result(result, args.to, args.out, body, frame=args.frame):
        print(f"wrote {path}")
    return 0
