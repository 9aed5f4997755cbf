"""Single frames of the per-frame fusion compiled ahead of time to C++ by AOTInductor.

At batch 1 the torch path's time is its op count: about 1,400 small ops, each dispatched from
Python. ``torch.export`` traces the same :class:`~fusion_model.graph_runtime.FusionGraph` the
ONNX export uses, AOTInductor fuses it into C++ kernels in one shared library, and a frame then
runs with no Python between the kernels: the whole per-frame stage 1.6-1.7 ms p50 against
7.6-8.4 ms in eager torch on one thread of this project's 2-core machine (``mvfuse bench fusion
--runtime all``; the package's own call 1.2 ms). Batches gain little
(66 against 77 ms for 256 frames, 2 threads: their time is arithmetic), so :class:`AotiFusion`
runs them in torch and compiles one package per view count for single frames, the live path.

Compiling takes about 1.5 minutes per view count (a C++ compiler is needed, ``g++`` or what
``$CXX`` names), once: the package is cached beside the ONNX exports
(``~/.cache/mvfuse/aoti``, named by weights and code, :func:`fusion_model.graph_runtime.cache_file`)
and loads in milliseconds afterwards. The compiled code targets the CPU it was built on: do not
copy the cache to another kind of machine. CUDA is not used here (the package is built for the
CPU; no GPU to test on).
"""

from __future__ import annotations

import logging
import os
import shutil
import time
import warnings
from pathlib import Path

import torch

from fusion_model.graph_runtime import (FusionGraph, GraphFusion, cache_file, example_inputs, read_sidecar,
                                        sidecar_path, write_sidecar)

FORMAT = "mvfuse-fusion-aoti/1"
log = logging.getLogger(__name__)


def _check_compiler() -> None:
    """``RuntimeError`` naming what to install when there is no C++ compiler to build with."""
    cxx = os.environ.get("CXX") or "g++"
    if shutil.which(cxx) is None and shutil.which("c++") is None:
        raise RuntimeError(f"runtime 'aoti' compiles C++ on first use and found no compiler ({cxx!r} or 'c++' on PATH): "
                           "install one (Debian: apt install g++) or use --runtime torch / onnxruntime")


def compile_frame_package(model, path: str | Path, views: int) -> Path:
    """Compile ``model``'s fusion of one frame of ``views`` cameras to ``path`` (``.pt2``, an
    AOTInductor package) and its sidecar ``path.json`` (``fixed_shape [1, views]``).

    Args:
        model: a :class:`~fusion_model.FusionModel` with the fit network, float32, on the CPU.
        path: output file; ``.pt2`` is added when missing.
        views: the camera count the package takes (masked views allowed).

    Returns:
        The ``.pt2`` path written.
    """
    _check_compiler()
    path = Path(path)
    if path.suffix != ".pt2":
        path = path.with_name(path.name + ".pt2")
    path.parent.mkdir(parents=True, exist_ok=True)
    graph = FusionGraph(model.eval()).eval()
    started = time.perf_counter()
    log.warning("compiling the fusion for %d views with AOTInductor (about 1.5 minutes, once; cached as %s)", views, path)
    with warnings.catch_warnings(), torch.inference_mode(False), torch.no_grad():
        warnings.simplefilter("ignore")
        program = torch.export.export(graph, example_inputs(model, 1, views))
        # Write beside and rename: a reader never sees half a package.
        partial = path.with_name(path.stem + ".partial.pt2")
        torch._inductor.aoti_compile_and_package(program, package_path=str(partial))
        # The compiler's worker processes outlive the compile and slowed this process's frames:
        # a live frame set took 4.0 ms right after a compile, 3.0 with them shut down.
        from torch._inductor.async_compile import shutdown_compile_workers

        shutdown_compile_workers()
    partial.replace(path)
    write_sidecar(path, model, FORMAT, [1, int(views)], compile_s=round(time.perf_counter() - started, 1))
    return path


def cached_package(model, views: int, cache_dir: str | Path | None = None) -> Path:
    """The compiled single-frame package of ``model`` for ``views`` cameras in the cache,
    compiled on first use (:func:`compile_frame_package`)."""
    path = cache_file(model, "aoti", ".pt2", cache_dir, frame_views=views)
    if not (path.exists() and sidecar_path(path).exists()):
        compile_frame_package(model, path, views)
    return path


class AotiFusion(GraphFusion):
    """A :class:`~fusion_model.FusionModel` whose single frames (``B == 1``) run a compiled
    AOTInductor package for their view count (:func:`cached_package`: compiled on first use or
    by :meth:`prepare`); batches run the torch model itself, same outputs.

    Args:
        model: the torch model (the packages are checked against its digest).
        cache_dir: where the packages live (default: the cache, :func:`cached_package`).
    """

    runtime = "aoti"
    batches_in_torch = True

    def __init__(self, model, *, cache_dir: str | Path | None = None) -> None:
        device = next(model.buffers()).device
        if device.type != "cpu":
            raise ValueError(f"runtime 'aoti' compiles the fusion for the CPU; the model is on {device}: use --runtime torch there")
        super().__init__(model)
        self._cache_dir = cache_dir
        self._frames: dict[int, object] = {}

    def prepare(self, views: int) -> None:
        """Load (compiling on first use, about 1.5 minutes) the package for single frames of
        ``views`` cameras now, so that the first live frame does not wait for it."""
        if views not in self._frames:
            path = cached_package(self.model, views, self._cache_dir)
            read_sidecar(path, self.model, FORMAT, "a cleared cache (it compiles again)")
            try:
                self._frames[views] = torch._inductor.aoti_load_package(str(path))
            except Exception as exc:  # noqa: BLE001 - any loader failure: name the file and the fix
                raise RuntimeError(f"{path}: the compiled package does not load ({type(exc).__name__}: "
                                   f"{str(exc)[:200]}); delete it and its .json to compile it again") from exc

    def _run(self, points: torch.Tensor, cam_R: torch.Tensor, cam_t: torch.Tensor,
             mask: torch.Tensor) -> list[torch.Tensor]:
        V = points.shape[1]
        self.prepare(V)
        with torch.inference_mode():
            return list(self._frames[V](points, cam_R, cam_t, mask))


__all__ = ["AotiFusion", "FORMAT", "cached_package", "compile_frame_package"]
