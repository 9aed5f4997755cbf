"""Time rig calibration on synthetic observations (same code as ``mvfuse bench calib``).

Usage: python benchmarks/bench_calib.py --cameras 4 --frames 100 --json
"""

import sys

from multiview.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "calib", *sys.argv[1:]]))
