"""Time the MHR -> body topology bridge (same code as ``mvfuse bench bridge``).

Usage: python benchmarks/bench_bridge.py --mhr-mapping ../shared/mhr/mhr2smpl_mapping.npz \
           --mhr-mesh ../shared/mhr/mhr_face_mask.ply --json
"""

import sys

from multiview.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", "bridge", *sys.argv[1:]]))
