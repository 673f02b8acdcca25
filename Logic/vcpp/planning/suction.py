"""The suction ball on the voxel grid: which voxels suction at a tip sweeps.

The rule of the swept-coverage metric (a voxel is swept when its centre lies within the aspiration
radius of a sampled tip position, taken at its nearest voxel centre), in the form a planner needs
it many times over: flat indices into the grid padded by the ball's reach, a ball one vector of
index offsets. Shared by the aspiration planner and the per-waypoint swept share of a plan.
"""

from __future__ import annotations

import numpy as np
from scipy.signal import fftconvolve

from ..volume.grid import VoxelGrid


def ball_offsets(spacing: np.ndarray, radius_mm: float) -> np.ndarray:
    """Integer voxel offsets whose centre lies within ``radius_mm`` of the origin voxel's centre."""
    n = np.floor(radius_mm / np.asarray(spacing, float)).astype(int)
    g = np.stack(np.meshgrid(*(np.arange(-k, k + 1) for k in n), indexing="ij"), axis=-1).reshape(-1, 3)
    return g[np.linalg.norm(g * spacing, axis=1) <= radius_mm + 1e-9]


class SuctionGrid:
    """What suction at given voxels sweeps of a grid's mask (the hematoma), as flat indices into the
    grid padded by the ball's reach, so a ball is one vector of index offsets (no bounds checks per
    voxel). ``radius_mm``: the aspiration radius; RAS points are taken at their nearest voxel centre,
    the swept-coverage rule."""

    def __init__(self, grid: VoxelGrid, radius_mm: float):
        self.shape = np.array(grid.shape)
        self.spacing = np.asarray(grid.spacing, float)
        self.radius = float(radius_mm)
        self.offsets = ball_offsets(self.spacing, radius_mm)
        self.pad = np.abs(self.offsets).max(axis=0) if len(self.offsets) else np.zeros(3, int)
        self.pshape = self.shape + 2 * self.pad
        self.pmask = np.pad(grid.mask, [(int(p), int(p)) for p in self.pad]).ravel()
        self.strides = np.array([self.pshape[1] * self.pshape[2], self.pshape[2], 1], np.int64)
        self.dflat = self.offsets @ self.strides
        self.size = int(np.prod(self.pshape))
        self.ras_to_ijk = grid.ras_to_ijk
        self._seen: np.ndarray | None = None  # scratch for de-duplicating without sorting

    def nearest(self, ras: np.ndarray) -> np.ndarray:
        """Nearest-voxel indices (n, 3) of RAS points, unclipped."""
        return np.rint(ras @ self.ras_to_ijk[:3, :3].T + self.ras_to_ijk[:3, 3]).astype(np.int64)

    def voxels_of(self, ras: np.ndarray) -> np.ndarray:
        """Nearest-voxel indices (n, 3) of RAS points, those inside the grid."""
        ijk = self.nearest(ras)
        return ijk[np.all((ijk >= 0) & (ijk < self.shape), axis=1)]

    def flat(self, ijk: np.ndarray) -> np.ndarray:
        return (np.asarray(ijk, np.int64) + self.pad) @ self.strides

    def centres(self, flat: np.ndarray) -> np.ndarray:
        """Unpadded voxel indices (n, 3) of padded flat indices."""
        return np.stack(np.unravel_index(flat, tuple(self.pshape)), axis=1) - self.pad

    def covered(self, ijk: np.ndarray) -> np.ndarray:
        """Hematoma voxels (padded flat indices) within the radius of the voxels ``ijk`` (the metric's rule)."""
        if not len(ijk):
            return np.zeros(0, np.int64)
        c = (self.flat(ijk)[:, None] + self.dflat[None]).ravel()
        c = c[self.pmask[c]]
        # one of each index: the last write of its position wins (linear, where np.unique sorts)
        pos = np.arange(len(c))
        if self._seen is None:
            self._seen = np.zeros(self.size, np.int64)
        self._seen[c] = pos
        return np.sort(c[self._seen[c] == pos])

    def density(self, flat: np.ndarray) -> np.ndarray:
        """Per voxel of the padded grid: how many of the voxels ``flat`` lie within the radius of it."""
        marks = np.zeros(self.size)
        marks[flat] = 1.0
        ball = np.zeros(tuple(2 * self.pad + 1))
        ball[tuple((self.offsets + self.pad).T)] = 1.0
        return np.rint(fftconvolve(marks.reshape(tuple(self.pshape)), ball, mode="same")).astype(np.int64).ravel()
