"""Closed surface meshes (``.stl .ply .obj .vtk .vtp``): reading them (LPS as Slicer exports them,
unless the file says ``SPACE=RAS``), their volume, and voxelizing them onto a grid."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..errors import VCPPError
from .grid import VoxelGrid
from .paths import file_suffix, require_file


def mesh_file_space(path: Path) -> str:
    """'RAS' or 'LPS' from the comment Slicer writes in the file's first bytes (default LPS)."""
    head = path.open("rb").read(4096).decode("latin-1", errors="replace").upper()
    if "SPACE=RAS" in head:
        return "RAS"
    return "LPS"


def read_mesh(path: str | os.PathLike, space: str = "auto"):
    """A closed surface as ``(vertices_ras (n,3), faces (m,3))``.

    ``space``: ``"auto"`` (the file's ``SPACE=`` comment, else LPS as Slicer
    exports), ``"LPS"`` or ``"RAS"``.
    """
    import trimesh

    p = require_file(path)
    try:
        loaded = trimesh.load(str(p), force="mesh", process=True) if file_suffix(p) not in (".vtk", ".vtp") else None
    except Exception as exc:
        raise VCPPError(f"{p} is not a readable surface mesh ({exc})") from None
    if loaded is None:
        verts, faces = _read_vtk_mesh(p)
    else:
        verts, faces = np.asarray(loaded.vertices, float), np.asarray(loaded.faces, np.int64)
    if len(faces) == 0:
        raise VCPPError(f"{p} holds no triangles: give a closed surface mesh")
    sp = mesh_file_space(p) if space == "auto" else space.upper()
    if sp not in ("LPS", "RAS"):
        raise VCPPError(f"mesh space must be auto, LPS or RAS, got {space!r}")
    if sp == "LPS":
        verts = verts * np.array([-1.0, -1.0, 1.0])
    tm = trimesh.Trimesh(verts, faces, process=True)
    if not tm.is_watertight:
        raise VCPPError(f"{p} is not a closed surface (it has holes); close it (e.g. Slicer's Surface Toolbox) first")
    return np.asarray(tm.vertices), np.asarray(tm.faces)


def require_vtk() -> None:
    """VTK reads .vtk/.vtp files and scan-converts every surface mesh; it is an extra (``vcpp[mesh]``)
    so that installing the package into 3D Slicer's Python never brings a second VTK beside Slicer's."""
    try:
        import vtkmodules  # noqa: F401
    except ImportError:
        raise VCPPError("surface meshes need VTK: pip install 'vcpp[mesh]' (inside 3D Slicer it is there already), "
                        "or give the segmentation as a labelmap (.seg.nrrd, .nrrd, .nii.gz)") from None


def _read_vtk_mesh(p: Path):
    require_vtk()
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkFiltersCore import vtkTriangleFilter
    from vtkmodules.vtkIOLegacy import vtkPolyDataReader
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    reader = vtkXMLPolyDataReader() if file_suffix(p) == ".vtp" else vtkPolyDataReader()
    reader.SetFileName(str(p))
    tri = vtkTriangleFilter()
    tri.SetInputConnection(reader.GetOutputPort())
    tri.Update()
    poly = tri.GetOutput()
    if poly is None or poly.GetNumberOfPoints() == 0:
        raise VCPPError(f"{p} is not a readable VTK polydata surface")
    verts = vtk_to_numpy(poly.GetPoints().GetData()).astype(float)
    cells = vtk_to_numpy(poly.GetPolys().GetConnectivityArray()).reshape(-1, 3)
    return verts, cells.astype(np.int64)


def voxelize_mesh(vertices: np.ndarray, faces: np.ndarray, voxel_size: float = 1.0) -> VoxelGrid:
    """Voxel centres inside a closed surface (RAS), on an RAS-aligned isotropic grid around it."""
    lo = vertices.min(axis=0)
    hi = vertices.max(axis=0)
    n = np.ceil((hi - lo) / voxel_size).astype(int) + 3
    m = np.eye(4)
    m[:3, :3] *= voxel_size
    m[:3, 3] = (lo + hi) / 2 - (n - 1) * voxel_size / 2
    return VoxelGrid(voxelize_mesh_onto(vertices, faces, m, tuple(n)), m)


def voxelize_mesh_onto(vertices: np.ndarray, faces: np.ndarray, ijk_to_ras: np.ndarray,
                       shape: tuple[int, int, int]) -> np.ndarray:
    """Boolean mask of the voxel centres of any grid (``ijk_to_ras``, ``shape``) inside a closed surface.

    The surface is taken into the grid's index space, where VTK's polydata-to-stencil
    scan conversion (what Slicer uses for closed surface -> binary labelmap) works on
    unit voxels, so any orientation and spacing is handled exactly.
    """
    require_vtk()
    from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray, vtk_to_numpy
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
    from vtkmodules.vtkImagingStencil import vtkImageStencilToImage, vtkPolyDataToImageStencil

    inv = np.linalg.inv(np.asarray(ijk_to_ras, float))
    local = np.asarray(vertices, float) @ inv[:3, :3].T + inv[:3, 3]
    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(local), deep=True))
    offsets = np.arange(0, 3 * len(faces) + 1, 3, dtype=np.int64)
    cells = vtkCellArray()
    cells.SetData(numpy_to_vtkIdTypeArray(offsets, deep=True),
                  numpy_to_vtkIdTypeArray(np.ascontiguousarray(faces, dtype=np.int64).ravel(), deep=True))
    poly = vtkPolyData()
    poly.SetPoints(pts)
    poly.SetPolys(cells)
    n = [int(v) for v in shape]
    stencil = vtkPolyDataToImageStencil()
    stencil.SetInputData(poly)
    stencil.SetOutputOrigin(0.0, 0.0, 0.0)
    stencil.SetOutputSpacing(1.0, 1.0, 1.0)
    stencil.SetOutputWholeExtent(0, n[0] - 1, 0, n[1] - 1, 0, n[2] - 1)
    to_image = vtkImageStencilToImage()
    to_image.SetInputConnection(stencil.GetOutputPort())
    to_image.SetInsideValue(1)
    to_image.SetOutsideValue(0)
    to_image.SetOutputScalarTypeToUnsignedChar()
    to_image.Update()
    arr = vtk_to_numpy(to_image.GetOutput().GetPointData().GetScalars()).reshape(n[2], n[1], n[0])
    mask = np.transpose(arr, (2, 1, 0)) > 0
    return mask


def mesh_volume_ml(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Enclosed volume of a closed triangle mesh in ml (divergence theorem)."""
    tri = vertices[faces]
    return float(abs(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum()) / 6.0 / 1000.0)


# --------------------------------------------------------------- loading ---
