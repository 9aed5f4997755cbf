"""``mvfuse bench NAME``: run one of the benchmarks in ``multiview.bench``.

Each benchmark module in ``multiview/bench/`` defines ``register(subparsers)``;
its numbers are measured side by side in one run and printed as a table or,
with ``--json``, as one JSON object.
"""

from __future__ import annotations

import argparse
import importlib

from multiview.cli import add_subcommand

_BENCHMARKS: tuple[str, ...] = (
    "body",
    "bridge",
    "calib",
    "teleop",
    "publish",
    "fusion",
    "reconstruct",
)


_SUMMARY = ("bench", "run a benchmark and print its timings", "mvfuse bench body --json")


def register_summary(sub: argparse._SubParsersAction) -> None:
    """Name and help only, for ``mvfuse --help`` and other commands (see ``build_parser``)."""
    add_subcommand(sub, *_SUMMARY)


def register(sub: argparse._SubParsersAction) -> None:
    p = add_subcommand(sub, *_SUMMARY)
    bsub = p.add_subparsers(dest="benchmark", metavar="BENCHMARK")
    for name in _BENCHMARKS:
        importlib.import_module(f"multiview.bench.{name}").register(bsub)
