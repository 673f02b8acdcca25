"""A simulated procedure: the aspiration model and synthetic post-operative scans.

The model: the tip removes a sphere of ``radius`` mm around its path (the
whole tip path of the synchronous motions, vias included, not only the visited
voxels). Deterministic. It makes a post-operative labelmap from a plan, and
:func:`write_scan` resamples it onto another, oblique, anisotropic grid as a
new CT would be, to test the comparison and re-planning on.
"""

from __future__ import annotations

import os

import numpy as np

from ..robot.entry import transform_points
from ..errors import VCPPError
from ..volume.grid import LabelImage, VoxelGrid, sample_onto
from ..planning.metrics import tip_path_points, within_radius
from ..plan.document import PlanDocument
from ..volume.io import SegmentOut, write_segmentation


def tip_path_ras(plan: PlanDocument, upto: int | None = None, step: float = 0.5) -> np.ndarray:
    """RAS samples (mm) of the plan's tip path, up to and including waypoint ``upto`` (all by default),
    at most ``step`` mm apart."""
    q = plan.q
    if upto is not None:
        if not 0 <= upto < len(q):
            raise VCPPError(f"waypoint {upto} is not in the plan (0..{len(q) - 1})")
        q = q[: upto + 1]
    return transform_points(plan.robot_to_ras, tip_path_points(plan.robot, q, step))


def aspirate(hematoma: VoxelGrid, path_ras: np.ndarray, radius_mm: float) -> VoxelGrid:
    """What is left of ``hematoma`` after the tip swept ``path_ras`` removing ``radius_mm`` around it."""
    if not (np.isfinite(radius_mm) and radius_mm >= 0):
        raise VCPPError(f"aspiration radius must be >= 0 mm, got {radius_mm}")
    removed = within_radius(hematoma, path_ras, radius_mm) if len(path_ras) else np.zeros(hematoma.shape, bool)
    return hematoma.with_mask(hematoma.mask & ~removed)


def oblique_scan_geometry(grid: VoxelGrid, spacing=(0.6, 0.6, 3.0), tilt_deg: float = 12.0,
                          shift_mm=(1.3, -0.7, 0.9)) -> tuple[np.ndarray, tuple[int, int, int]]:
    """A new scan's geometry around ``grid``'s mask: rotated about two axes, anisotropic, shifted."""
    a, b = np.deg2rad(tilt_deg), np.deg2rad(tilt_deg / 2)
    rx = np.array([[1, 0, 0], [0, np.cos(a), -np.sin(a)], [0, np.sin(a), np.cos(a)]])
    rz = np.array([[np.cos(b), -np.sin(b), 0], [np.sin(b), np.cos(b), 0], [0, 0, 1]])
    rot = rz @ rx @ np.diag([-1.0, -1.0, 1.0])  # LPS-like axes, as CT scanners write
    bounds = grid.bounds_ras() if grid.voxels else np.stack([grid.ijk_to_ras[:3, 3]] * 2)
    center = bounds.mean(axis=0) + np.asarray(shift_mm)
    half = (bounds[1] - bounds[0]) / 2 + 6.0
    reach = np.linalg.norm(half)
    sp = np.asarray(spacing, float)
    n = np.ceil(2 * reach / sp).astype(int) + 1
    m = np.eye(4)
    m[:3, :3] = rot * sp
    m[:3, 3] = center - m[:3, :3] @ ((n - 1) / 2)
    return m, tuple(int(v) for v in n)


def write_scan(path: str | os.PathLike, grid: VoxelGrid, name: str = "Hematoma", oblique: bool = True) -> None:
    """Write ``grid``'s mask as a ``.seg.nrrd``, on a new oblique CT-like grid or on ``grid`` itself."""
    if not oblique:
        write_segmentation(path, grid.ijk_to_ras, [SegmentOut(name, grid.mask, (0.98, 0.90, 0.20))])
        return
    m, shape = oblique_scan_geometry(grid)
    image = LabelImage(grid.mask.astype(np.uint8), grid.ijk_to_ras)
    mask = sample_onto(image, 1, m, shape)
    write_segmentation(path, m, [SegmentOut(name, mask, (0.98, 0.90, 0.20))], crop=True)
