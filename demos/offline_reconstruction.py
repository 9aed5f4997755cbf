"""Offline multi-view reconstruction, end to end, with the Python API.

1. write a synthetic 2-camera capture of two people (the stand-in body, SAM 3D Body-like
   errors) in the capture format, with its ground truth beside it;
2. reconstruct it: one world-frame body per person and frame (``multiview.reconstruct``);
3. compare with the truth and with each camera's monocular input;
4. export the motion as BVH and AMASS ``.npz``.

Run: ``python demos/offline_reconstruction.py [--quick] [--out DIR] [--model WEIGHTS]``.
For a real recording, skip step 1 and point ``reconstruct`` at its capture folder
(``mvfuse reconstruct CAPTURE -o result.npz`` does the same from the shell).
"""

from __future__ import annotations

import argparse
import tempfile
from collections.abc import Sequence
from pathlib import Path


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--quick", action="store_true", help="a short capture (a few seconds of work)")
    parser.add_argument("--out", help="output folder (default: a temporary one)")
    parser.add_argument("--model", default="default", help="fusion weights (default: the shipped ones)")
    args = parser.parse_args(argv)

    from fusion_model.body import load_body_model
    from multiview.export import export_result
    from multiview.reconstruct import reconstruct
    from multiview.synth_capture import SynthCaptureConfig, input_accuracy, result_accuracy, synth_capture

    out = Path(args.out or tempfile.mkdtemp(prefix="mvfuse-offline-"))
    body = load_body_model("standin")
    config = SynthCaptureConfig(cameras=2, people=2, frames=30 if args.quick else 150, seed=1)
    capture = synth_capture(out / "capture", config, body)
    print(f"capture: {capture.root} ({len(capture.rig)} cameras, {config.people} people, {config.frames} frames)")

    report = reconstruct(capture.root, out / "result.npz", model=args.model, progress=not args.quick)
    result = report.result
    print(f"result:  {report.path} ({result.num_people} people, {result.num_frames} frames)")
    for line in report.problems:
        print(f"  problem: {line}")

    fused = result_accuracy(result, capture.truth)
    print(f"fused:   MPJPE {fused.mpjpe_mm:.1f} mm, root {fused.root_mm:.1f} mm, orientation {fused.orient_deg:.1f} deg")
    for name, acc in input_accuracy(capture.root, capture.truth, body).items():
        print(f"{name} input: MPJPE {acc.mpjpe_mm:.1f} mm, root {acc.root_mm:.1f} mm (monocular)")

    for fmt, name in (("bvh", "motion.bvh"), ("amass", "motion.npz")):
        for path in export_result(result, fmt, out / "exports" / name, body):
            print(f"wrote {path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
