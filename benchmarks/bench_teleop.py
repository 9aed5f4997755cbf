"""Latency the live teleop runtime adds per frame, and its sustained throughput (same code as
``mvfuse bench teleop``).

Usage: python benchmarks/bench_teleop.py --duration 60 --json
"""

import sys

from multiview.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "teleop", *sys.argv[1:]]))
