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
from ..volume.grid import VoxelGrid, sample_masks_onto
from ..planning.metrics import robot_move_samples, tip_path_points, within_radius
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
    if plan.suction is None:  # an older plan: suction on throughout
        return transform_points(plan.robot_to_ras, tip_path_points(plan.robot, q, step))
    # only the moves with suction on aspirate
    pts, _, into = robot_move_samples(plan.robot, plan.robot_to_ras, q, step)
    return pts[np.asarray(plan.suction, bool)[: len(q)][into]]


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


def write_scan(path: str | os.PathLike, grid: VoxelGrid, name: str = "Hematoma", oblique: bool = True,
               extra: list[tuple[str, np.ndarray]] | None = None, scanner_to_world: np.ndarray | None = None) -> None:
    """Write ``grid``'s mask as a ``.seg.nrrd``, on a new oblique CT-like grid or on ``grid`` itself.

    ``extra``: more ``(name, mask)`` segments on ``grid`` (e.g. the evacuated cavity the new CT
    shows). ``scanner_to_world`` (4x4): the new scan lies in another frame, as a scanner that
    moved: its file's RAS are ``inv(scanner_to_world)`` of the world's, so ``scanner_to_world``
    is the registration POST RAS -> PRE RAS a user would give."""
    segs = [(name, grid.mask, (0.98, 0.90, 0.20))] + [(n, m, (0.55, 0.75, 0.95)) for n, m in (extra or [])]
    if not oblique:
        m, shape = grid.ijk_to_ras, grid.shape
        masks = [mk for _, mk, _ in segs]
    else:
        m, shape = oblique_scan_geometry(grid)
        masks = sample_masks_onto([mk for _, mk, _ in segs], grid.ijk_to_ras, m, shape)
    if scanner_to_world is not None:
        m = np.linalg.inv(np.asarray(scanner_to_world, float)) @ m
    write_segmentation(path, m, [SegmentOut(n, mk, c) for (n, _, c), mk in zip(segs, masks)], crop=oblique)


def brain_shift(grid: VoxelGrid, masks: list[np.ndarray], cavity: np.ndarray, fraction: float) -> list[np.ndarray]:
    """**A model for exercising the loop, not a prediction for a patient**: the brain collapsing
    into the evacuated cavity, pushing what is around it (residual clot) toward the cavity.

    A radial, volume-preserving flow toward the cavity's centroid ``c`` closes ``fraction`` of the
    cavity's volume ``V``: a point at distance ``r`` from ``c`` moves to ``(r^3 - k)^(1/3)`` with
    ``k = 3 fraction V / (4 pi)``, so every shell around ``c`` keeps its volume (clot keeps its
    volume as it moves in) and a ball of volume ``fraction V`` at the centre, cavity, closes.
    Each mask (on ``grid``) is moved by it, sampled backward exactly: the voxel centre ``y``
    takes the (trilinearly interpolated) value at ``c + (y - c) (|y - c|^3 + k)^(1/3) / |y - c|``."""
    if not (np.isfinite(fraction) and 0 <= fraction < 1):
        raise VCPPError(f"«shift» must be in [0, 1), got {fraction}")
    if fraction == 0 or not cavity.any():
        return [m.copy() for m in masks]
    pts = grid.ijk_to_ras_points(np.argwhere(cavity))
    c = pts.mean(axis=0)
    k = 3 * fraction * len(pts) * grid.voxel_volume_mm3 / (4 * np.pi)
    # each voxel takes the majority of 3 x 3 x 3 sub-samples, each mapped back exactly and looked up
    # at its nearest voxel (the resampling rule of sample_onto): unbiased in volume, where one
    # sample per voxel would round sub-voxel displacements away or up to a whole voxel
    idx = np.argwhere(np.ones(grid.shape, bool)).astype(float)
    offs = (np.arange(3) + 0.5) / 3 - 0.5
    sub = np.stack(np.meshgrid(offs, offs, offs, indexing="ij"), axis=-1).reshape(-1, 3)
    counts = [np.zeros(len(idx), np.int32) for _ in masks]
    lim = np.array(grid.shape)
    for o in sub:
        y = grid.ijk_to_ras_points(idx + o)
        d = y - c
        r = np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
        x = c + d / r * np.cbrt(r ** 3 + k)
        ijk = np.rint(grid.ras_to_ijk_points(x)).astype(np.int64)
        ok = np.all((ijk >= 0) & (ijk < lim), axis=1)
        for n, mk in enumerate(masks):
            hit = np.zeros(len(idx), bool)
            hit[ok] = mk[tuple(ijk[ok].T)]
            counts[n] += hit
    return [(2 * cnt > len(sub)).reshape(grid.shape) for cnt in counts]
