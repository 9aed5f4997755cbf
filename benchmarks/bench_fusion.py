"""Fusion latency/throughput vs iterative fitting; same code as ``mvfuse bench fusion --json``."""

import json
import sys

from multiview.bench.fusion import run

if __name__ == "__main__":
    print(json.dumps(run(sys.argv[1] if len(sys.argv) > 1 else "default")))
