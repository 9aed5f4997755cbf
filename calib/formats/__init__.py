"""Rig file formats: one module per format, each a :class:`RigFormat`.

Every reader returns a :class:`calib.rig.Rig` in mvfuse's conventions (``cam_from_world``
rotation matrices, metres); every writer converts back to the format's own conventions
(Rodrigues vectors, camera-to-world poses, millimetres, key order). ``calib.io`` picks a
format by name, by extension or by sniffing the content.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

from calib.rig import Rig


class RigFormatError(ValueError):
    """A rig file is malformed or cannot hold the rig; the message names the file and key."""


@dataclass(frozen=True)
class RigFormat:
    """One rig file format.

    Attributes:
        name: short name used by ``--from`` / ``--to`` (``"pose2sim"``).
        description: one line for ``mvfuse rig convert --help``.
        layout: ``"file"`` (one file) or ``"dir"`` (a directory of files).
        suffixes: file name endings written by default (``(".toml",)``); informative for dirs.
        read: ``read(path) -> Rig``.
        write: ``write(rig, path) -> None``; creates parent directories.
        sniff: ``sniff(path) -> bool``: whether ``path`` looks like this format (cheap, no errors).
    """

    name: str
    description: str
    layout: str
    suffixes: tuple[str, ...]
    read: Callable[[Path], Rig]
    write: Callable[[Rig, Path], None]
    sniff: Callable[[Path], bool]
