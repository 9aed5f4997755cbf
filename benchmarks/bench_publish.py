"""The interpolating and the predicting publisher side by side: added latency, error against the
truth at send time, jerk (same code as ``mvfuse bench publish``).

Usage: python benchmarks/bench_publish.py --delays 0,30+5,60+10 --json
"""

import sys

from multiview.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "publish", *sys.argv[1:]]))
