"""``mvfuse demo``: the whole offline path on a synthetic capture whose truth is known.

1. Synthesise a short two-camera capture of the stand-in body (``multiview.synth_capture``)
   and write it in the capture format exactly as a real recording is written.
2. Reconstruct it with the shipped fusion weights (``multiview.reconstruct``).
3. Measure the result against the known truth, next to the single-view baselines: each
   camera's own monocular input meshes, and each camera alone through the same pipeline.
4. Write the result and every export (AMASS npz, BVH, CSV, JSON, GLB).
5. Serve the Viser view (``multiview.viewer``) unless ``view=False``.
"""

from __future__ import annotations

import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

from multiview.export import FORMATS, export_result
from multiview.reconstruct import ReconstructConfig, reconstruct
from multiview.synth_capture import (
    Accuracy,
    SynthCaptureConfig,
    input_accuracy,
    result_accuracy,
    synth_capture,
)

DEMO_CONFIG = SynthCaptureConfig(cameras=2, people=1, frames=90, fps=30.0, seed=7, drop_prob=0.02)


@dataclass
class DemoReport:
    """Where the demo's files are and how accurate the reconstruction is (millimetres, degrees)."""

    out: Path
    capture: Path
    result: Path
    exports: dict[str, list[Path]]
    fused: Accuracy
    single_view: dict[str, Accuracy]
    inputs: dict[str, Accuracy]
    seconds: float
    problems: list[str] = field(default_factory=list)
    viewer_url: str | None = None

    def as_dict(self) -> dict[str, object]:
        return {
            "out": str(self.out), "capture": str(self.capture), "result": str(self.result),
            "exports": {k: [str(p) for p in v] for k, v in self.exports.items()},
            "accuracy": {"fused": self.fused.as_dict(),
                         "single_view": {k: v.as_dict() for k, v in self.single_view.items()},
                         "input_monocular": {k: v.as_dict() for k, v in self.inputs.items()}},
            "seconds": round(self.seconds, 2), "problems": self.problems, "viewer_url": self.viewer_url,
        }


def run_demo(out: str | Path | None = None, *, config: SynthCaptureConfig = DEMO_CONFIG, model: str = "default",
             body: str = "standin", progress: bool = False) -> DemoReport:
    """Synthesise, reconstruct, evaluate and export (steps 1-4 of the module doc).

    ``model`` and ``body`` pick the fusion weights and the body model file they were trained
    for (default: the shipped weights and the stand-in).
    """
    from fusion_model.body import load_body_model

    t0 = time.perf_counter()
    out = Path(out) if out is not None else Path(tempfile.mkdtemp(prefix="mvfuse-demo-"))
    body_model = load_body_model(body)
    sc = synth_capture(out / "capture", config, body_model, progress=progress)
    result_path = out / "result.npz"
    body_arg = None if body == "standin" else body
    rep = reconstruct(sc.root, result_path, model=model, body=body_arg, progress=progress)
    fused = result_accuracy(rep.result, sc.truth)
    single = {}
    for name in sc.rig.names:
        one = reconstruct(sc.root, out / "single_view" / f"{name}.npz", model=model, body=body_arg, progress=False,
                          config=ReconstructConfig(cameras=(name,)))
        single[name] = result_accuracy(one.result, sc.truth)
    inputs = input_accuracy(sc.root, sc.truth, body_model)
    exports = {fmt: export_result(rep.result, fmt, out / "exports" / f"motion{suffix}", body_model)
               for fmt, suffix in FORMATS.items()}
    return DemoReport(out, sc.root, result_path, exports, fused, single, inputs, time.perf_counter() - t0,
                      rep.problems)


def print_report(report: DemoReport) -> None:
    """The accuracy table (fused next to single-view) and where the files are."""
    from rich.console import Console
    from rich.table import Table

    console = Console()
    table = Table(title="accuracy vs the known truth (synthetic; stand-in body, not SMPL)")
    for col in ("estimate", "MPJPE mm", "PA-MPJPE mm", "root mm", "orient °", "frames"):
        table.add_column(col, justify="left" if col == "estimate" else "right", no_wrap=col == "estimate")

    def row(label: str, a: Accuracy, style: str | None = None) -> None:
        f = lambda v: "-" if v != v else f"{v:.1f}"  # noqa: E731  (NaN -> '-')
        table.add_row(label, f(a.mpjpe_mm), f(a.pa_mpjpe_mm), f(a.root_mm), f(a.orient_deg), str(a.frames), style=style)

    n = len(report.single_view)
    row(f"fused, {n} cameras", report.fused, "bold green")
    for name, a in report.single_view.items():
        row(f"{name} alone, same pipeline", a)
    for name, a in report.inputs.items():
        row(f"{name} input (monocular)", a)
    console.print(table)
    for line in report.problems:
        console.print(f"[yellow]problem:[/yellow] {line}")
    console.print(f"files in {report.out}:")
    console.print(f"  capture  {report.capture}  (rig.toml, ground_truth/truth.npz inside)")
    console.print(f"  result   {report.result}")
    for fmt, paths in report.exports.items():
        console.print(f"  {fmt:<8} {', '.join(str(p) for p in paths)}")
    console.print(f"took {report.seconds:.1f} s")


def serve_view(report: DemoReport, port: int = 8080) -> None:
    """Serve the Viser view of the demo's result (with the per-view inputs and the truth) until Ctrl-C."""
    from multiview.viewer import InspectionApp, serve
    from multiview.viewer.loading import content_from_paths

    content = content_from_paths(report.result, capture=report.capture)
    app = InspectionApp(content, port=port)
    report.viewer_url = app.url
    print(f"viewer at {app.url} (Ctrl-C to stop)")
    serve(app)
