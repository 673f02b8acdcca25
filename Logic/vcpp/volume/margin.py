"""The safety margin: keep the tip a distance ``delta`` (mm) away from the hematoma wall.

Two methods:

* ``"distance"`` (default): Euclidean distance-transform erosion. A voxel is
  kept when its centre lies at least ``delta`` inside the boundary; correct on
  non-convex shapes.
* ``"centroid"``: the paper's Eq. (1), every surface point moved ``delta``
  toward the centroid. On a voxel grid this keeps a voxel ``x`` when the point
  ``x + delta * (x - c) / |x - c|`` (pushed away from the centroid) is still
  inside, which is the inverse of Eq. (1) for star-shaped volumes. Kept for
  reproducing the paper; it is wrong on strongly non-convex shapes.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import ndimage

from .. import defaults
from ..errors import NothingLeftError, VCPPError
from .grid import VoxelGrid, describe_pieces

MARGIN_METHODS = ("distance", "centroid")


@dataclass
class MarginResult:
    """The shrunk grid and what the margin did to the volume."""

    grid: VoxelGrid
    margin_mm: float
    method: str
    volume_before_ml: float
    volume_after_ml: float
    component_volumes_ml: list[float]
    warnings: list[str] = field(default_factory=list)

    @property
    def components(self) -> int:
        return len(self.component_volumes_ml)


def inside_distance_mm(grid: VoxelGrid) -> np.ndarray:
    """For each voxel, the distance (mm) from its centre to the mask boundary (0 outside).

    The boundary is taken half a voxel beyond the last inside voxel centre, so
    a voxel on the rim has distance ``voxel/2``.
    """
    padded = np.pad(grid.mask, 1, constant_values=False)
    edt = ndimage.distance_transform_edt(padded, sampling=grid.spacing)[1:-1, 1:-1, 1:-1]
    d = edt - grid.voxel_size / 2
    return np.where(grid.mask, np.maximum(d, 0.0), 0.0)


def apply_margin(grid: VoxelGrid, margin_mm: float = defaults.MARGIN_MM,
                 method: Literal["distance", "centroid"] = defaults.MARGIN_METHOD) -> MarginResult:
    """Shrink the hematoma by ``margin_mm`` (mm) with the given method.

    Raises :class:`VCPPError` when nothing is left; warns when the margin
    splits the hematoma into several pieces.
    """
    if not (np.isfinite(margin_mm) and margin_mm >= 0):
        raise VCPPError(f"margin must be a non-negative number of mm, got {margin_mm}")
    if method not in MARGIN_METHODS:
        raise VCPPError(f"margin method must be one of {MARGIN_METHODS}, got {method!r}")
    if grid.voxels == 0:
        raise VCPPError("the hematoma mask is empty: nothing to apply a margin to")
    if margin_mm == 0:
        shrunk = grid.mask.copy()
    elif method == "distance":
        # keep centres at least margin_mm from the wall (>= with a tolerance for exact lattice distances)
        shrunk = inside_distance_mm(grid) >= margin_mm - 1e-9
    else:
        c = grid.centroid_ras()
        idx = grid.indices()
        ras = grid.ijk_to_ras_points(idx)
        v = ras - c
        n = np.linalg.norm(v, axis=1, keepdims=True)
        unit = np.divide(v, n, out=np.zeros_like(v), where=n > 0)
        keep = grid.contains_ras(ras + margin_mm * unit)
        shrunk = np.zeros_like(grid.mask)
        shrunk[tuple(idx[keep].T)] = True
    out = grid.with_mask(shrunk)
    if out.voxels == 0:
        thickness = 2 * float(inside_distance_mm(grid).max())
        raise NothingLeftError(
            f"a {margin_mm:g} mm margin leaves nothing of the {grid.volume_ml:.2f} ml hematoma "
            f"(it is at most about {thickness:.1f} mm thick): use a smaller «margin_mm»"
        )
    vols = out.component_volumes_ml()
    warnings = []
    if len(vols) > 1:
        warnings.append(
            f"the {margin_mm:g} mm margin splits the hematoma into {len(vols)} pieces "
            f"({describe_pieces(list(enumerate(vols)))}): the tube cannot pass between them inside the margin"
        )
    return MarginResult(out, float(margin_mm), method, grid.volume_ml, out.volume_ml, vols, warnings)
