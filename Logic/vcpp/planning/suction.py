"""The suction ball on the voxel grid: which voxels suction at a tip sweeps.

Two forms of one idea:

* :func:`swept_exact` is the rule every reported figure uses: a voxel is swept when its centre
  lies within the aspiration radius of a sampled tip position (the exact distance from the sample,
  not from the voxel centre nearest it, which would count voxels up to r + half a voxel diagonal
  away: 2.87 mm at r = 2 mm on 1 mm voxels, 4-6 % more volume on clinical clots).
* :class:`SuctionGrid` is the planner's fast form of it, taking each tip at its nearest voxel centre
  (exact for tips at voxel centres, which is where the aspiration planner's stops are): flat indices
  into the grid padded by the ball's reach, a ball one vector of index offsets.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..jit import njit
from ..volume.grid import VoxelGrid

def swept_exact(grid: VoxelGrid, points_ras: np.ndarray, radius_mm: float,
                owner: np.ndarray | None = None, n_owners: int = 0) -> np.ndarray:
    """Voxels of ``grid``'s mask whose centre lies within ``radius_mm`` of one of the RAS points.

    Without ``owner``: a boolean mask of ``grid``'s shape. With ``owner`` (one integer per point, e.g.
    the waypoint a sample belongs to): an int array of ``grid``'s shape giving, per voxel, the smallest
    owner of a point sweeping it (``n_owners`` where none)."""
    pts = np.asarray(points_ras, float).reshape(-1, 3)
    big = max(int(n_owners), 1)
    first = np.full(grid.mask.size, big, np.int64)
    if len(pts) and radius_mm >= 0:
        m3 = np.ascontiguousarray(grid.ijk_to_ras[:3, :3], dtype=np.float64)
        ijk = np.ascontiguousarray(grid.ras_to_ijk_points(pts), dtype=np.float64)
        who = np.zeros(len(pts), np.int64) if owner is None else np.ascontiguousarray(owner, dtype=np.int64)
        _sweep_kernel(ijk, m3, _reach_offsets(m3, radius_mm), float(radius_mm) ** 2 + 1e-9,
                      np.ascontiguousarray(grid.mask.ravel()), np.array(grid.shape, np.int64), who, first)
    if owner is None:
        return (first < big).reshape(grid.shape)
    return np.minimum(first, n_owners).reshape(grid.shape)


def _reach_offsets(m3: np.ndarray, radius_mm: float) -> np.ndarray:
    """Integer voxel offsets from a point's nearest voxel to every voxel whose centre can lie within
    ``radius_mm`` of the point: a point lies in its nearest voxel's cell, at most ``corner`` mm from the
    centre, so those voxels' centres lie within radius + corner of that centre."""
    corner = float(np.max(np.linalg.norm((np.array(np.meshgrid(*[[-0.5, 0.5]] * 3)).reshape(3, -1).T) @ m3.T, axis=1)))
    span = int(np.ceil((radius_mm + corner) / np.linalg.svd(m3, compute_uv=False).min()))
    cube = np.stack(np.meshgrid(*[np.arange(-span, span + 1)] * 3, indexing="ij"), axis=-1).reshape(-1, 3)
    return np.ascontiguousarray(cube[np.linalg.norm(cube @ m3.T, axis=1) <= radius_mm + corner + 1e-9], dtype=np.int64)


@njit(cache=True)
def _dist2(m3, di, dj, dk):  # pragma: no cover - compiled
    """Squared length (mm^2) of the index offset (di, dj, dk) through the IJK -> RAS matrix ``m3``."""
    x = m3[0, 0] * di + m3[0, 1] * dj + m3[0, 2] * dk
    y = m3[1, 0] * di + m3[1, 1] * dj + m3[1, 2] * dk
    z = m3[2, 0] * di + m3[2, 1] * dj + m3[2, 2] * dk
    return x * x + y * y + z * z


@njit(cache=True)
def _sweep_kernel(ijk, m3, offsets, r2, mask, shape, owner, first):  # pragma: no cover - compiled
    """For every point (continuous voxel indices ``ijk``) and every offset of its nearest voxel: a voxel
    of ``mask`` whose centre lies within sqrt(r2) mm (through ``m3``, IJK -> RAS) takes the point's
    owner when smaller than the one it has (``first``, flat C order)."""
    s0 = shape[1] * shape[2]
    s1 = shape[2]
    for a in range(ijk.shape[0]):
        fi, fj, fk = ijk[a, 0], ijk[a, 1], ijk[a, 2]
        bi, bj, bk = int(np.floor(fi + 0.5)), int(np.floor(fj + 0.5)), int(np.floor(fk + 0.5))
        w = owner[a]
        for b in range(offsets.shape[0]):
            i = bi + offsets[b, 0]
            j = bj + offsets[b, 1]
            k = bk + offsets[b, 2]
            if i < 0 or j < 0 or k < 0 or i >= shape[0] or j >= shape[1] or k >= shape[2]:
                continue
            if _dist2(m3, i - fi, j - fj, k - fk) <= r2:
                idx = i * s0 + j * s1 + k
                if mask[idx] and w < first[idx]:
                    first[idx] = w


@njit(cache=True)
def _ball_hits(ijk, m3, offsets, r2, pmask, pshape, pad, owner, stamp, base, out_owner, out_idx):  # pragma: no cover
    """Unique (owner, padded flat index) pairs of ``pmask`` voxels whose centre lies within sqrt(r2) mm of a
    point (continuous unpadded indices ``ijk``); ``stamp[idx] == base + owner`` marks a pair already
    written. Returns how many pairs were written to ``out_owner`` / ``out_idx``."""
    s0 = pshape[1] * pshape[2]
    s1 = pshape[2]
    n = 0
    for a in range(ijk.shape[0]):
        fi, fj, fk = ijk[a, 0], ijk[a, 1], ijk[a, 2]
        bi, bj, bk = int(np.floor(fi + 0.5)), int(np.floor(fj + 0.5)), int(np.floor(fk + 0.5))
        tag = base + owner[a]
        for b in range(offsets.shape[0]):
            i = bi + offsets[b, 0]
            j = bj + offsets[b, 1]
            k = bk + offsets[b, 2]
            pi, pj, pk = i + pad[0], j + pad[1], k + pad[2]
            if pi < 0 or pj < 0 or pk < 0 or pi >= pshape[0] or pj >= pshape[1] or pk >= pshape[2]:
                continue
            if _dist2(m3, i - fi, j - fj, k - fk) <= r2:
                idx = pi * s0 + pj * s1 + pk
                if pmask[idx] and stamp[idx] != tag:
                    stamp[idx] = tag
                    out_owner[n] = owner[a]
                    out_idx[n] = idx
                    n += 1
    return n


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
        self._exact: tuple | None = None  # the exact rule's offsets, made on first use

    def swept_by(self, ras: np.ndarray, owner: np.ndarray | None = None):
        """Hematoma voxels (padded flat indices, sorted, each once) whose centre lies within the radius of
        one of the RAS points: the exact rule of :func:`swept_exact`. With ``owner`` (one integer per
        point, the points of one owner consecutive): ``(owners, flat)`` pairs, each pair once (what each
        owner's points sweep)."""
        ras = np.asarray(ras, float).reshape(-1, 3)
        if self._exact is None:
            m3 = np.ascontiguousarray(np.linalg.inv(self.ras_to_ijk[:3, :3]), dtype=np.float64)
            self._exact = (m3, _reach_offsets(m3, self.radius), np.zeros(self.size, np.int64))
            self._stamp_next = 1
        m3, off, stamp = self._exact
        who = np.zeros(len(ras), np.int64) if owner is None else np.ascontiguousarray(owner, dtype=np.int64)
        n_owners = int(who.max()) + 1 if len(who) else 1
        if self._stamp_next + n_owners >= 2 ** 62:  # pragma: no cover - a counter that never runs out in practice
            stamp[:] = 0
            self._stamp_next = 1
        base = self._stamp_next
        self._stamp_next += n_owners
        ijk = np.ascontiguousarray(ras @ self.ras_to_ijk[:3, :3].T + self.ras_to_ijk[:3, 3], dtype=np.float64)
        out_owner = np.empty(len(ras) * len(off), np.int64)
        out_idx = np.empty(len(ras) * len(off), np.int64)
        n = _ball_hits(ijk, m3, off, self.radius ** 2 + 1e-9, self.pmask, self.pshape.astype(np.int64),
                       self.pad.astype(np.int64), who, stamp, base, out_owner, out_idx)
        if owner is None:
            return np.sort(out_idx[:n])
        return out_owner[:n], out_idx[:n]

    def swept_each(self, ras: np.ndarray, owner: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray]:
        """What each of ``n`` owners' points sweeps (:meth:`swept_by` with ``owner``), grouped: owner ``i``'s
        voxels (padded flat, each once) are ``flat[starts[i]:starts[i + 1]]``."""
        own, flat = self.swept_by(ras, owner)
        order = np.argsort(own, kind="stable")
        return np.searchsorted(own[order], np.arange(n + 1)), flat[order]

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
        marks = np.zeros(self.size, np.int32)
        marks[flat] = 1
        ball = np.zeros(tuple(2 * self.pad + 1), np.int32)
        ball[tuple((self.offsets + self.pad).T)] = 1
        return ndimage.convolve(marks.reshape(tuple(self.pshape)), ball, mode="constant").astype(np.int64).ravel()
