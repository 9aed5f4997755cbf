"""Time body-model FK and skinning, ours and smplx's (same code as ``mvfuse bench body``).

Usage: python benchmarks/bench_body.py --model random --json
"""

import sys

from multiview.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "body", *sys.argv[1:]]))
