"""Lazy package exports (PEP 562): public names imported on first use, not at package import."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any


def lazy_exports(package: str, exports: Mapping[str, str]) -> Callable[[str], Any]:
    """A module ``__getattr__`` resolving ``name`` from module ``exports[name]`` when first asked.

    Used by ``fusion_model``, ``multiview``, ``multiview.teleop`` and ``multiview.export``, so
    that importing a light submodule (or ``mvfuse --help``) does not pay for torch and the body
    model.
    """
    def __getattr__(name: str) -> Any:
        if name in exports:
            return getattr(importlib.import_module(exports[name]), name)
        raise AttributeError(f"module '{package}' has no attribute '{name}'")

    return __getattr__
