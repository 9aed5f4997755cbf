"""``mvfuse demo``: synthetic two-camera capture -> reconstruction -> accuracy table -> exports -> viewer."""

from __future__ import annotations

import argparse
import json

from multiview.cli import add_subcommand


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(
        sub, "demo", "run the offline pipeline on a synthetic two-camera capture and show how accurate it is",
        "mvfuse demo --no-view --out demo",
    )
    p.add_argument("--out", help="folder for the capture, result and exports (default: a new temporary folder)")
    p.add_argument("--no-view", action="store_true", help="do not serve the Viser viewer afterwards")
    p.add_argument("--port", type=int, default=8080, help="viewer port (default 8080; 0 picks a free one)")
    p.add_argument("--json", action="store_true", help="print one JSON object (implies --no-view)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from multiview.demo import print_report, run_demo, serve_view

    report = run_demo(args.out, progress=False)
    if args.json:
        print(json.dumps(report.as_dict()))
        return 0
    print_report(report)
    if not args.no_view:
        try:
            import multiview.viewer  # noqa: F401
        except ImportError as exc:  # the viewer is optional in a minimal install
            print(f"viewer not available ({exc}); files are written, view them later with 'mvfuse view'")
            return 0
        serve_view(report, port=args.port)
    return 0
