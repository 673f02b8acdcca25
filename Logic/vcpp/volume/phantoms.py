"""Seeded synthetic hematomas: lobulated, non-convex, of a requested volume, on a CT-like grid.

A phantom is a union of ellipsoids (a main body and 2-4 lobes bulging out of
it, which leaves concave creases between them), placed in a deep
(basal-ganglia-like) position inside an ellipsoidal skull, sampled on an
anisotropic, slightly tilted grid as a CT labelmap would be. Each comes with a
plausible skull entry point: where a ray from the hematoma centroid, drawn in a
cone around a frontal-superior direction, leaves the skull.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import VCPPError
from .grid import VoxelGrid

#: The seven hematoma volumes of the paper's simulation study (ml).
PAPER_VOLUMES_ML = (72.0, 39.7, 35.5, 34.7, 16.9, 16.3, 13.3)
#: Skull modelled as an ellipsoid centred at RAS (0, 0, 0), semi-axes in mm.
SKULL_SEMI_AXES = np.array([72.0, 92.0, 70.0])
#: CT-like voxel spacing of the phantom labelmaps (mm) and gantry tilt (rad).
CT_SPACING = np.array([0.5, 0.5, 2.5])
CT_TILT = np.deg2rad(8.0)


@dataclass(frozen=True)
class Ellipsoid:
    center: np.ndarray
    axes_inv: np.ndarray  # 3x3: |axes_inv @ (x - center)| <= 1 inside


@dataclass
class Phantom:
    """A synthetic case: the labelmap grid (CT-like geometry), its entry point and target (RAS mm)."""

    grid: VoxelGrid
    entry_ras: np.ndarray
    target_ras: np.ndarray
    requested_volume_ml: float
    seed: int

    @property
    def volume_ml(self) -> float:
        return self.grid.volume_ml


def _rotation(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    w, x, y, z = q
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )


def _shape(rng: np.random.Generator) -> list[Ellipsoid]:
    """Ellipsoids of a unit-sized lobulated shape centred near the origin."""
    parts = []
    main_axes = np.array([1.0, rng.uniform(0.65, 0.9), rng.uniform(0.5, 0.75)])
    rot = _rotation(rng)
    parts.append(Ellipsoid(np.zeros(3), np.diag(1 / main_axes) @ rot.T))
    for _ in range(int(rng.integers(2, 5))):
        d = rng.normal(size=3)
        d /= np.linalg.norm(d)
        surface = rot @ (main_axes * d)  # a point on the main body's surface, roughly
        size = rng.uniform(0.35, 0.6)
        axes = size * np.array([1.0, rng.uniform(0.6, 1.0), rng.uniform(0.5, 0.9)])
        parts.append(Ellipsoid(surface * rng.uniform(0.75, 1.0), np.diag(1 / axes) @ _rotation(rng).T))
    return parts


def _inside(parts: list[Ellipsoid], pts: np.ndarray, scale: float, center: np.ndarray) -> np.ndarray:
    local = (pts - center) / scale
    out = np.zeros(len(pts), dtype=bool)
    for e in parts:
        u = (local - e.center) @ e.axes_inv.T
        out |= np.einsum("ij,ij->i", u, u) <= 1.0
    return out


def _unit_volume(parts: list[Ellipsoid]) -> tuple[float, np.ndarray]:
    """Volume (unit^3) and centroid of the unit shape, on a fine grid (0.03 units)."""
    h = 0.03
    ax = np.arange(-2.2, 2.2 + h, h)
    inside = np.zeros((len(ax),) * 3, dtype=bool)
    for e in parts:
        # each ellipsoid tested only on the grid block of its bounding box (half-widths: the row
        # norms of its axes matrix), padded by two cells: no cell outside it can be inside
        half = np.linalg.norm(np.linalg.inv(e.axes_inv), axis=1)
        lo = np.searchsorted(ax, e.center - half - 2 * h)
        hi = np.searchsorted(ax, e.center + half + 2 * h)
        block = np.ix_(*(ax[a:b] for a, b in zip(lo, hi)))
        u = [sum(e.axes_inv[r, c] * (block[c] - e.center[c]) for c in range(3)) for r in range(3)]
        inside[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]] |= u[0] ** 2 + u[1] ** 2 + u[2] ** 2 <= 1.0
    idx = np.argwhere(inside)
    return float(len(idx) * h**3), ax[idx].mean(axis=0)


def ray_exit_ellipsoid(origin: np.ndarray, direction: np.ndarray, semi: np.ndarray) -> np.ndarray:
    """Where the ray origin + t*direction (t > 0) leaves the ellipsoid |x/semi| = 1 centred at 0."""
    o, d = origin / semi, direction / semi
    a, b, c = d @ d, 2 * o @ d, o @ o - 1
    t = (-b + np.sqrt(b * b - 4 * a * c)) / (2 * a)
    return origin + t * direction


def make_phantom(volume_ml: float, seed: int, spacing: np.ndarray = CT_SPACING, tilt_rad: float = CT_TILT) -> Phantom:
    """A lobulated hematoma of ``volume_ml`` (ml) from ``seed``, sampled on a tilted CT-like grid."""
    if not (np.isfinite(volume_ml) and 0.5 <= volume_ml <= 300):
        raise VCPPError(f"phantom volume must be between 0.5 and 300 ml, got {volume_ml}")
    rng = np.random.default_rng(seed)
    parts = _shape(rng)
    unit_vol, unit_centroid = _unit_volume(parts)
    scale = (volume_ml * 1000.0 / unit_vol) ** (1 / 3)
    side = rng.choice([-1.0, 1.0])
    centroid = np.array([side * rng.uniform(18, 30), rng.uniform(-10, 15), rng.uniform(0, 20)])
    center = centroid - scale * unit_centroid
    # CT grid: axial slices, tilted about the R-L axis (gantry tilt), LPS-like axis directions
    c, s = np.cos(tilt_rad), np.sin(tilt_rad)
    # columns: i toward patient left, j toward posterior, k toward superior, tilted about R-L
    directions = np.array([[-1.0, 0.0, 0.0], [0.0, -c, s], [0.0, s, c]]).T
    m = np.eye(4)
    m[:3, :3] = directions * np.asarray(spacing, float)
    reach = 2.3 * scale
    n = np.ceil(2 * reach / np.asarray(spacing)).astype(int) + 1
    # place the origin so the grid covers centroid +- reach in every index direction
    m[:3, 3] = centroid - m[:3, :3] @ ((n - 1) / 2)
    ii, jj, kk = np.meshgrid(*(np.arange(v) for v in n), indexing="ij")
    pts = np.stack([ii, jj, kk], axis=-1).reshape(-1, 3) @ m[:3, :3].T + m[:3, 3]
    mask = _inside(parts, pts, scale, center).reshape(tuple(n))
    idx = np.argwhere(mask)
    lo, hi = idx.min(axis=0) - 2, idx.max(axis=0) + 3
    lo = np.maximum(lo, 0)
    mask = mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    m[:3, 3] = m[:3, :3] @ lo + m[:3, 3]
    grid = VoxelGrid(mask, m)
    target = grid.centroid_ras()
    # entry: frontal-superior approach (Kocher-like), within 25 degrees of the cone axis
    axis = np.array([side * 0.25, 0.55, 0.8])
    axis /= np.linalg.norm(axis)
    while True:
        d = axis + rng.normal(scale=0.25, size=3)
        d /= np.linalg.norm(d)
        if np.degrees(np.arccos(np.clip(d @ axis, -1, 1))) <= 25:
            break
    entry = ray_exit_ellipsoid(target, d, SKULL_SEMI_AXES)
    return Phantom(grid, entry, target, float(volume_ml), int(seed))


def shipped_phantoms_dir() -> Path:
    """The folder of the seven shipped phantom cases (``Resources/Phantoms``).

    In the source tree it is at the top level beside ``Logic/``; in the built Slicer extension
    the ``vcpp`` package and ``Resources/`` are installed side by side in the scripted-modules
    folder (see ``VCPPModule/CMakeLists.txt``)."""
    package = Path(__file__).resolve().parents[1]  # .../vcpp
    for root in (package.parent.parent, package.parent):  # source tree, then extension install tree
        d = root / "Resources" / "Phantoms"
        if d.is_dir():
            return d
    raise VCPPError(f"the shipped phantoms are missing (looked beside {package}): reinstall VCPP from its source tree")


def write_phantom(phantom: Phantom, folder: str | os.PathLike, name: str) -> tuple[Path, Path]:
    """Write ``<name>.seg.nrrd`` (segment 'Hematoma') and ``<name>.trajectory.mrk.json``."""
    from .markups import write_trajectory
    from .io import SegmentOut, write_segmentation

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    seg = out / f"{name}.seg.nrrd"
    traj = out / f"{name}.trajectory.mrk.json"
    write_segmentation(seg, phantom.grid.ijk_to_ras, [SegmentOut("Hematoma", phantom.grid.mask, (0.85, 0.6, 0.45))])
    write_trajectory(traj, phantom.entry_ras, phantom.target_ras)
    return seg, traj
