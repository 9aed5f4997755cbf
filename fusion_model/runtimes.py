"""The names of the per-frame fusion's engines (torch-free: the command line and configurations
check them before anything heavy is imported; :func:`fusion_model.graph_runtime.with_runtime`
runs them)."""

from __future__ import annotations

RUNTIMES = ("torch", "onnxruntime", "aoti")
"""``torch``: eager; ``onnxruntime``: the exported ONNX graph (:mod:`fusion_model.onnx_graph`,
``pip install 'mvfuse[onnx]'``); ``aoti``: single frames compiled to C++ by AOTInductor, batches
in torch (:mod:`fusion_model.aoti_graph`, a C++ compiler on first use)."""


def check_runtime(runtime: str, where: str = "runtime") -> str:
    """``runtime`` itself, or ``ValueError`` naming ``where`` and the choices."""
    if runtime not in RUNTIMES:
        raise ValueError(f"{where}: expected one of {', '.join(map(repr, RUNTIMES))}, got {runtime!r}")
    return runtime


__all__ = ["RUNTIMES", "check_runtime"]
