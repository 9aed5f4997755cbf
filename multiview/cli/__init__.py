"""The ``mvfuse`` command line: one entry point, one module per subcommand.

Each module named in ``_COMMANDS`` lives beside this file and defines
``register(subparsers)``, which adds its subparser and sets ``func`` (a callable
taking the parsed ``argparse.Namespace`` and returning an exit code).
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

_COMMANDS: tuple[str, ...] = (
    # the three uses, and the demo that shows them
    "demo",
    "reconstruct",
    "export",
    "teleop",
    "listen",
    "view",
    # calibration and inputs
    "calibrate",
    "rig",
    "capture",
    "synth",
    "motion",
    # models
    "convert",
    "train",
    "eval",
    "body",
    "model",
    "bench",
)

EPILOG = """examples:
  mvfuse demo                                   # synthetic two-camera capture -> fused bodies -> viewer
  mvfuse reconstruct demo/capture -o demo/result.npz   # a multi-camera capture -> world-frame motion
  mvfuse teleop --source synthetic:10 --stats   # live fusion streamed over ZMQ at 50 Hz
  mvfuse view demo/result.npz --capture demo/capture   # inspect it in the Viser web viewer
  mvfuse body standin -o standin.npz --preview standin.png   # the license-free stand-in body (not SMPL)
  mvfuse motion import clip.npz -o poses.npz    # a motion file (AMP, BVH, AMASS) as body-model poses
run 'mvfuse COMMAND --help' for each command's options and an example."""


def build_parser(command: str | None = None) -> argparse.ArgumentParser:
    """The whole parser; with ``command`` (the subcommand being run), the other subcommands whose
    modules offer ``register_summary`` add only their name and one-line help (``bench``: its
    benchmark modules import torch, OpenCV and the body model just to declare their flags)."""
    parser = argparse.ArgumentParser(
        prog="mvfuse",
        description="Fuse per-camera SAM 3D Body predictions into one calibrated, world-frame body per person.",
        epilog=EPILOG,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in _COMMANDS:
        module = importlib.import_module(f"{__name__}.{name}")
        if command is not None and command != name and hasattr(module, "register_summary"):
            module.register_summary(sub)
        else:
            module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    command = next((a for a in argv if not a.startswith("-")), "")
    parser = build_parser(command)
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        (getattr(args, "_parser", None) or parser).print_help()
        return 2
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except (FileNotFoundError, ValueError) as exc:
        # Bad input from the user: a clear message, not a traceback.
        print(f"mvfuse {args.command}: error: {exc}", file=sys.stderr)
        return 1


def add_runtime_argument(p: argparse.ArgumentParser) -> None:
    """``--runtime torch|onnxruntime|aoti``: the engine of the per-frame fusion (``fusion_model.runtimes``)."""
    from fusion_model.runtimes import RUNTIMES

    p.add_argument("--runtime", choices=RUNTIMES, default="torch",
                   help="fusion engine: torch eager (default); the exported ONNX graph on ONNX Runtime "
                        "(pip install 'mvfuse[onnx]'; exported to ~/.cache/mvfuse/onnx on first use); or "
                        "aoti, single frames compiled to C++ by AOTInductor, batches in torch (needs g++; "
                        "compiled once per camera count, about 1.5 min, into ~/.cache/mvfuse/aoti)")


def add_subcommand(sub: argparse._SubParsersAction, name: str, help: str, example: str) -> argparse.ArgumentParser:
    """Add a subparser whose ``--help`` ends with an example, keeping its own help for sub-subcommands."""
    p = sub.add_parser(
        name, help=help, description=help, epilog=f"example:\n  {example}",
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.set_defaults(_parser=p, func=None)
    return p


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
