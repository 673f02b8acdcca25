"""Input paths: the one check every reader makes before opening a file."""

from __future__ import annotations

import os
from pathlib import Path

from ..errors import VCPPError

MESH_SUFFIXES = (".stl", ".ply", ".obj", ".vtk", ".vtp")


def require_file(path: str | os.PathLike) -> Path:
    """``path`` as a Path, or a :class:`VCPPError` saying it is missing or not a file."""
    p = Path(path)
    if not p.exists():
        raise VCPPError(f"input file {p} does not exist: check the path")
    if not p.is_file():
        raise VCPPError(f"input {p} is not a file")
    return p


def file_suffix(path: Path) -> str:
    """The format suffix of a file name (``.seg.nrrd`` and ``.nii.gz`` whole), lower case."""
    name = path.name.lower()
    for s in (".seg.nrrd", ".nii.gz") + MESH_SUFFIXES + (".nrrd", ".nhdr", ".nii"):
        if name.endswith(s):
            return s
    return path.suffix.lower()
