"""Offline reconstruction throughput and peak memory (same code as ``mvfuse bench reconstruct``).

Usage: python benchmarks/bench_reconstruct.py --json
"""

import sys

from multiview.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "reconstruct", *sys.argv[1:]]))
