"""Realistic phantoms: hematomas as clinical head CT segmentations show them.

What real segmentations look like (the facts the generator reproduces): thick slices (4 to 6.5
mm) with 0.45-0.5 mm pixels on a gantry-tilted (oblique) grid, so the resampled wall is a
staircase of one to several voxels; 1-12 connected pieces, many of them specks under 0.05 ml;
flat, crescent and lobulated shapes that a 5 mm margin shrinks to 0-18 % of their volume (2
mm: 6-55 %).

A shape is a smooth implicit surface in RAS (millimetres): *lobar* (a flattened lobulated
body under the cortex), *deep* (an elongated putaminal ovoid), *thalamic* (a small ovoid),
*crescent* (a curved slab following the cortex) or *flat* (a thin lens). It is sampled on a
tilted thick-slice CT grid with partial volume: each CT voxel is inside when more than half of
its 2 x 2 x 8 sub-samples are, which makes the jagged walls. Satellites (small detached blobs)
and specks (a few voxels near the wall) are added. The entry is aimed at the centroid along
the hematoma's long axis (the principal axis of its voxels, the end nearer the top of the
head), entering where that line leaves the skull model: the approach that grazes jagged corners.
Everything is drawn from one seed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import VCPPError
from .grid import VoxelGrid
from .phantoms import SKULL_SEMI_AXES, Phantom, ray_exit_ellipsoid

KINDS = ("lobar", "deep", "thalamic", "crescent", "flat")


@dataclass(frozen=True)
class _Blob:
    center: np.ndarray
    rot: np.ndarray  # columns: the blob's axes in RAS
    axes: np.ndarray  # semi-axes (mm)

    def value(self, p: np.ndarray) -> np.ndarray:
        """< 1 inside (squared normalized radius)."""
        local = (p - self.center) @ self.rot
        return np.sum((local / self.axes) ** 2, axis=-1)


def _rot(rng: np.random.Generator) -> np.ndarray:
    q = rng.normal(size=4)
    q /= np.linalg.norm(q)
    a, b, c, d = q
    return np.array([[a * a + b * b - c * c - d * d, 2 * (b * c - a * d), 2 * (b * d + a * c)],
                     [2 * (b * c + a * d), a * a - b * b + c * c - d * d, 2 * (c * d - a * b)],
                     [2 * (b * d - a * c), 2 * (c * d + a * b), a * a - b * b - c * c + d * d]])


def _shape(kind: str, rng: np.random.Generator):
    """The implicit shape (a function RAS (n, 3) -> inside (n,)) of ``kind``, centred near 0."""
    base = _rot(rng)
    if kind == "crescent":
        # a curved slab: inside a sphere of radius R, outside a concentric-ish one, within a cap
        r_out = rng.uniform(34, 42)
        thick = rng.uniform(7.0, 10.0)
        off = base[:, 0] * rng.uniform(1.0, 3.0)
        axis = base[:, 2]
        half = np.deg2rad(rng.uniform(38, 50))

        def inside(p):
            c = -axis * r_out  # sphere centre, so the slab passes near the origin
            d_out = np.linalg.norm(p - c, axis=-1)
            d_in = np.linalg.norm(p - c - off, axis=-1)
            cosang = ((p - c) @ axis) / np.maximum(d_out, 1e-9)
            return (d_out <= r_out) & (d_in >= r_out - thick) & (cosang >= np.cos(half))
        return inside
    axes = {"lobar": (rng.uniform(32, 40), rng.uniform(22, 28), rng.uniform(9, 11)),
            "deep": (rng.uniform(26, 32), rng.uniform(12, 14), rng.uniform(9.5, 11)),
            "thalamic": (rng.uniform(13, 16), rng.uniform(9, 11), rng.uniform(7, 8.5)),
            "flat": (rng.uniform(22, 28), rng.uniform(18, 22), rng.uniform(5, 6.5))}[kind]
    axes = np.array(axes)
    blobs = [_Blob(np.zeros(3), base, axes)]
    n_lobes = {"lobar": 4, "deep": 2, "thalamic": 1, "flat": 3}[kind]
    for _ in range(n_lobes):
        u = rng.normal(size=3) * np.array([1, 1, 0.3])
        u = base @ (u / np.linalg.norm(u))
        c = u * rng.uniform(0.5, 0.9) * axes.max()
        blobs.append(_Blob(c, base @ _rot(rng)[:, [0, 1, 2]] if kind == "lobar" else base,
                           axes * rng.uniform(0.35, 0.6, size=3) * np.array([1, 1, 0.9])))

    def inside(p):
        return np.min(np.stack([b.value(p) for b in blobs]), axis=0) <= 1.0
    return inside


def ct_grid(center: np.ndarray, half_extent: float, rng: np.random.Generator) -> np.ndarray:
    """A thick-slice, gantry-tilted CT IJK->RAS: 0.45-0.5 mm pixels, 4-6.5 mm slices, 10-22 degrees."""
    px = rng.uniform(0.45, 0.5)
    slice_mm = rng.uniform(4.0, 6.5)
    tilt = np.deg2rad(rng.uniform(10, 22))
    c, s = np.cos(tilt), np.sin(tilt)
    directions = np.array([[-1.0, 0.0, 0.0], [0.0, -c, s], [0.0, s, c]]).T  # LPS-like, tilted about R-L
    spacing = np.array([px, px, slice_mm])
    m = np.eye(4)
    m[:3, :3] = directions * spacing
    n = np.ceil(2 * half_extent / spacing).astype(int) + 1
    m[:3, 3] = center - m[:3, :3] @ ((n - 1) / 2)
    return m, tuple(int(v) for v in n)


def partial_volume(inside, m: np.ndarray, shape: tuple[int, int, int], sub=(2, 2, 8)) -> np.ndarray:
    """Each CT voxel inside when more than half of its sub-samples are (the partial-volume threshold)."""
    offs = [(np.arange(k) + 0.5) / k - 0.5 for k in sub]
    o = np.stack(np.meshgrid(*offs, indexing="ij"), axis=-1).reshape(-1, 3)
    idx = np.stack(np.meshgrid(*(np.arange(v) for v in shape), indexing="ij"), axis=-1).reshape(-1, 3).astype(float)
    count = np.zeros(len(idx), np.int32)
    for d in o:
        count += inside((idx + d) @ m[:3, :3].T + m[:3, 3])
    return (2 * count > len(o)).reshape(shape)


def make_realistic_phantom(kind: str, seed: int, center_ras=None) -> Phantom:
    """A realistic hematoma of ``kind`` (see :data:`KINDS`) from ``seed``: thick tilted slices,
    partial volume, satellites and specks; entry along its long axis (see the module docstring)."""
    if kind not in KINDS:
        raise VCPPError(f"unknown realistic phantom kind {kind!r}: choose one of {', '.join(KINDS)}")
    rng = np.random.default_rng(seed)
    inside = _shape(kind, rng)
    side = rng.choice([-1.0, 1.0])
    depth = {"lobar": (30, 40), "crescent": (38, 46), "flat": (32, 42), "deep": (18, 26), "thalamic": (8, 14)}[kind]
    center = np.asarray(center_ras, float) if center_ras is not None else \
        np.array([side * rng.uniform(*depth), rng.uniform(-15, 20), rng.uniform(5, 25)])
    n_sat = int(rng.integers(0, 4))
    sats = [(rng.normal(size=3) * 18, rng.uniform(2.0, 4.0)) for _ in range(n_sat)]

    def shape_at(p):
        q = p - center
        hit = inside(q)
        for c, r in sats:
            hit |= np.linalg.norm(q - c, axis=-1) <= r
        return hit

    m, n = ct_grid(center, 56.0 if kind in ("lobar", "crescent") else 46.0, rng)
    mask = partial_volume(shape_at, m, n)
    if not mask.any():
        raise VCPPError(f"the {kind} phantom of seed {seed} came out empty: try another seed")
    # specks: a few CT voxels just outside the wall, each its own piece (< 0.05 ml)
    from scipy import ndimage

    shell = ndimage.binary_dilation(mask, iterations=6) & ~ndimage.binary_dilation(mask, iterations=3)
    cand = np.argwhere(shell)
    for i in rng.choice(len(cand), size=min(len(cand), int(rng.integers(2, 9))), replace=False):
        a, b, c = cand[i]
        mask[a:a + int(rng.integers(1, 4)), b:b + int(rng.integers(1, 4)), c:c + 1] = True
    idx = np.argwhere(mask)
    lo, hi = np.maximum(idx.min(axis=0) - 2, 0), np.minimum(idx.max(axis=0) + 3, np.array(mask.shape))
    mask = mask[lo[0]:hi[0], lo[1]:hi[1], lo[2]:hi[2]]
    m = m.copy()
    m[:3, 3] = m[:3, :3] @ lo + m[:3, 3]
    grid = VoxelGrid(mask, m)
    # the entry: along the principal (long) axis through the centroid, from the end nearer the top
    pts = grid.centers_ras()
    target = pts.mean(axis=0)
    _, _, vt = np.linalg.svd(pts - target, full_matrices=False)
    axis = vt[0] if vt[0][2] < 0 else -vt[0]  # pointing inward, i.e. downward from the top of the head
    entry = ray_exit_ellipsoid(target, -axis, SKULL_SEMI_AXES) if np.sum((target / SKULL_SEMI_AXES) ** 2) < 1 \
        else target - 70.0 * axis
    return Phantom(grid, entry, target, float(grid.volume_ml), int(seed))


#: The shipped realistic set: (name, kind, seed).
REALISTIC_SET = (("real1", "lobar", 11), ("real2", "lobar", 21), ("real3", "deep", 13), ("real4", "deep", 14),
                 ("real5", "thalamic", 15), ("real6", "crescent", 16), ("real7", "flat", 17))
