"""Voxel grids in image space and their resampling to isotropic voxels.

A :class:`LabelImage` is what a file holds: an integer array ``[i, j, k]`` and
the 4x4 IJK->RAS matrix of its voxel centres (any direction, any spacing,
left-handed allowed). A :class:`VoxelGrid` is what the planner works on: a
boolean mask on isotropic voxels whose axes are the source image's axes
("image space"), cropped to the structure's bounding box.
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field

import numpy as np
from scipy import ndimage

from ..errors import VCPPError
from ..jit import njit

#: Full 3-D connectivity (faces, edges and corners) for connected components.
CONNECTIVITY_26 = np.ones((3, 3, 3), dtype=bool)


def _check_matrix(m: np.ndarray, what: str) -> np.ndarray:
    m = np.asarray(m, dtype=float)
    if m.shape != (4, 4) or not np.all(np.isfinite(m)):
        raise VCPPError(f"{what} must be a finite 4x4 matrix, got shape {m.shape}")
    if abs(np.linalg.det(m[:3, :3])) < 1e-12:
        raise VCPPError(f"{what} is singular (zero spacing or parallel axes): check the image header")
    return m


@dataclass(frozen=True)
class LabelImage:
    """An integer label array with its geometry, as read from a file.

    ``data[i, j, k]``; ``ijk_to_ras`` maps voxel-centre indices to RAS mm.
    """

    data: np.ndarray
    ijk_to_ras: np.ndarray

    def __post_init__(self) -> None:
        if self.data.ndim != 3:
            raise VCPPError(f"expected a 3-D label image, got {self.data.ndim}-D data of shape {self.data.shape}")
        object.__setattr__(self, "ijk_to_ras", _check_matrix(self.ijk_to_ras, "IJK->RAS matrix"))

    @property
    def spacing(self) -> np.ndarray:
        """Voxel size along i, j, k in mm."""
        return np.linalg.norm(self.ijk_to_ras[:3, :3], axis=0)


@dataclass(frozen=True)
class VoxelGrid:
    """A boolean mask on a voxel grid: ``mask[i, j, k]`` and its IJK->RAS matrix (mm)."""

    mask: np.ndarray
    ijk_to_ras: np.ndarray
    _ras_to_ijk: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        mask = np.asarray(self.mask)
        if mask.ndim != 3:
            raise VCPPError(f"a voxel grid needs a 3-D mask, got shape {mask.shape}")
        object.__setattr__(self, "mask", mask.astype(bool, copy=False))
        m = _check_matrix(self.ijk_to_ras, "IJK->RAS matrix")
        object.__setattr__(self, "ijk_to_ras", m)
        object.__setattr__(self, "_ras_to_ijk", np.linalg.inv(m))

    # geometry -----------------------------------------------------------
    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(self.mask.shape)  # type: ignore[return-value]

    @property
    def spacing(self) -> np.ndarray:
        """Voxel size along i, j, k in mm."""
        return np.linalg.norm(self.ijk_to_ras[:3, :3], axis=0)

    @property
    def voxel_size(self) -> float:
        """Edge length in mm of an isotropic voxel (the mean spacing otherwise)."""
        return float(np.mean(self.spacing))

    @property
    def voxel_volume_mm3(self) -> float:
        return float(abs(np.linalg.det(self.ijk_to_ras[:3, :3])))

    @property
    def ras_to_ijk(self) -> np.ndarray:
        return self._ras_to_ijk

    def with_mask(self, mask: np.ndarray) -> "VoxelGrid":
        """The same geometry with another mask of the same shape."""
        if mask.shape != self.mask.shape:
            raise VCPPError(f"mask shape {mask.shape} does not match grid shape {self.mask.shape}")
        return VoxelGrid(mask, self.ijk_to_ras)

    # contents -----------------------------------------------------------
    @property
    def voxels(self) -> int:
        return int(np.count_nonzero(self.mask))

    @property
    def volume_ml(self) -> float:
        return self.voxels * self.voxel_volume_mm3 / 1000.0

    def indices(self) -> np.ndarray:
        """``(n, 3)`` int indices of the voxels in the mask, in C order."""
        return np.argwhere(self.mask)

    def ijk_to_ras_points(self, ijk: np.ndarray) -> np.ndarray:
        """RAS mm of (continuous) indices ``(..., 3)``."""
        ijk = np.asarray(ijk, dtype=float)
        return ijk @ self.ijk_to_ras[:3, :3].T + self.ijk_to_ras[:3, 3]

    def ras_to_ijk_points(self, ras: np.ndarray) -> np.ndarray:
        """Continuous indices of RAS points ``(..., 3)``."""
        ras = np.asarray(ras, dtype=float)
        return ras @ self._ras_to_ijk[:3, :3].T + self._ras_to_ijk[:3, 3]

    def centers_ras(self) -> np.ndarray:
        """``(n, 3)`` RAS mm of the centres of the voxels in the mask (order of :meth:`indices`)."""
        return self.ijk_to_ras_points(self.indices())

    def centroid_ras(self) -> np.ndarray:
        if self.voxels == 0:
            raise VCPPError("the mask is empty: there is no centroid")
        return self.ijk_to_ras_points(self.indices().mean(axis=0))

    def bounds_ras(self) -> np.ndarray:
        """``[[r_min, a_min, s_min], [r_max, a_max, s_max]]`` of the voxels' outer faces."""
        idx = self.indices()
        if len(idx) == 0:
            raise VCPPError("the mask is empty: there are no bounds")
        lo, hi = idx.min(axis=0) - 0.5, idx.max(axis=0) + 0.5
        corners = np.array(list(itertools.product(*zip(lo, hi))), dtype=float)
        ras = self.ijk_to_ras_points(corners)
        return np.stack([ras.min(axis=0), ras.max(axis=0)])

    def contains_ras(self, ras: np.ndarray) -> np.ndarray:
        """Whether each RAS point ``(..., 3)`` lies in a voxel of the mask (nearest voxel)."""
        ijk = np.rint(self.ras_to_ijk_points(ras)).astype(np.int64)
        inside = np.all((ijk >= 0) & (ijk < np.array(self.shape)), axis=-1)
        out = np.zeros(ijk.shape[:-1], dtype=bool)
        sel = ijk[inside]
        out[inside] = self.mask[sel[:, 0], sel[:, 1], sel[:, 2]]
        return out

    def components(self) -> list[np.ndarray]:
        """The connected pieces (26-connectivity), largest first, as boolean masks."""
        labels, n = ndimage.label(self.mask, structure=CONNECTIVITY_26)
        if n == 0:
            return []
        sizes = np.bincount(labels.ravel())[1:]
        order = np.argsort(-sizes, kind="stable")
        return [labels == (k + 1) for k in order]

    def component_volumes_ml(self) -> list[float]:
        labels, n = ndimage.label(self.mask, structure=CONNECTIVITY_26)
        sizes = np.sort(np.bincount(labels.ravel())[1:])[::-1]
        return [float(s * self.voxel_volume_mm3 / 1000.0) for s in sizes]


#: Fractions this close to one half are ties, decided by a checkerboard (unbiased, reproducible).
TIE_TOLERANCE = 1e-6


def _overlap_weights(centers_mm: np.ndarray, voxel_size: float, n_source: int, spacing: float) -> np.ndarray:
    """``W[t, s]``: the fraction of target voxel ``t`` (centre in mm along the axis, source voxel 0
    centred at 0) that source voxel ``s`` covers, by exact interval overlap."""
    t_lo, t_hi = centers_mm - voxel_size / 2, centers_mm + voxel_size / 2
    s_idx = np.arange(n_source)
    s_lo, s_hi = (s_idx - 0.5) * spacing, (s_idx + 0.5) * spacing
    overlap = np.minimum(t_hi[:, None], s_hi[None, :]) - np.maximum(t_lo[:, None], s_lo[None, :])
    return np.clip(overlap, 0.0, None) / voxel_size


def resample_isotropic(image: LabelImage, labels: np.ndarray | list[int] | int, voxel_size: float = 1.0) -> VoxelGrid:
    """Resample the voxels with the given label value(s) onto isotropic voxels.

    The new grid keeps the source image's axis directions (image space), has
    ``voxel_size`` mm spacing, and covers the label's bounding box plus one
    voxel of padding: a 512 x 512 x 40 CT labelmap is never resampled whole.
    Because the axes are shared, each new voxel's occupied fraction is the
    exact volume-weighted average of the source voxels it overlaps (a separable
    box filter). Voxels more than half full are inside; exactly half-full ones
    (common where grids align) alternate in a checkerboard so they add no
    bias. This preserves the volume.
    """
    if not (np.isfinite(voxel_size) and voxel_size > 0):
        raise VCPPError(f"voxel size must be a positive number of mm, got {voxel_size}")
    source = np.isin(image.data, np.atleast_1d(labels))
    idx = np.argwhere(source)
    if len(idx) == 0:
        raise VCPPError(f"label value(s) {list(np.atleast_1d(labels))} are not present in the image: check «label»")
    lo, hi = idx.min(axis=0), idx.max(axis=0)
    spacing = image.spacing
    directions = image.ijk_to_ras[:3, :3] / spacing
    crop = source[lo[0]:hi[0] + 1, lo[1]:hi[1] + 1, lo[2]:hi[2] + 1].astype(np.float64)
    # physical extent (mm along each axis, from source index lo) of the label's outer faces
    length_mm = (hi - lo + 1) * spacing
    n = np.ceil(length_mm / voxel_size).astype(int) + 2  # one voxel of padding each side
    # centre the new grid on the label's box so rounding is shared evenly
    first_center_mm = (length_mm - spacing) / 2 - (n - 1) * voxel_size / 2
    frac = crop
    for a in range(3):
        w = _overlap_weights(first_center_mm[a] + voxel_size * np.arange(n[a]), voxel_size, crop.shape[a], spacing[a])
        frac = np.moveaxis(np.tensordot(w, np.moveaxis(frac, a, 0), axes=(1, 0)), 0, a)
    tie = np.abs(frac - 0.5) < TIE_TOLERANCE
    parity = (np.indices(frac.shape).sum(axis=0) % 2) == 0
    mask = (frac > 0.5 + TIE_TOLERANCE) | (tie & parity)
    m = np.eye(4)
    m[:3, :3] = directions * voxel_size
    m[:3, 3] = image.ijk_to_ras[:3, :3] @ (lo + first_center_mm / spacing) + image.ijk_to_ras[:3, 3]
    return VoxelGrid(mask, m)


def sample_onto(image: LabelImage, labels, ijk_to_ras: np.ndarray, shape: tuple[int, int, int],
                target_to_source_ras: np.ndarray | None = None, subsamples: int = 3) -> np.ndarray:
    """Resample a labelmap's label(s) onto another grid of any orientation and spacing.

    Each target voxel is sampled at ``subsamples``^3 points (nearest source
    voxel, through ``target_to_source_ras``: a 4x4 map from the target grid's RAS
    to the image's RAS, identity by default) and is inside when more than half
    of them are. Returns a boolean mask of ``shape``.
    """
    src = np.isin(image.data, np.atleast_1d(labels))
    t = np.eye(4) if target_to_source_ras is None else _check_matrix(target_to_source_ras, "transform")
    m = np.linalg.inv(image.ijk_to_ras) @ t @ np.asarray(ijk_to_ras, float)
    offsets = (np.arange(subsamples) + 0.5) / subsamples - 0.5
    sub = np.stack(np.meshgrid(offsets, offsets, offsets, indexing="ij"), axis=-1).reshape(-1, 3)
    idx = np.stack(np.meshgrid(*(np.arange(n) for n in shape), indexing="ij"), axis=-1).reshape(-1, 3).astype(float)
    count = np.zeros(len(idx), dtype=np.int32)
    lim = np.array(src.shape)
    for o in sub:
        p = np.rint((idx + o) @ m[:3, :3].T + m[:3, 3]).astype(np.int64)
        ok = np.all((p >= 0) & (p < lim), axis=1)
        hit = np.zeros(len(idx), dtype=bool)
        q = p[ok]
        hit[ok] = src[q[:, 0], q[:, 1], q[:, 2]]
        count += hit
    return (2 * count > len(sub)).reshape(shape)


def sample_masks_onto(masks: list[np.ndarray], source_ijk_to_ras: np.ndarray, ijk_to_ras: np.ndarray,
                      shape: tuple[int, int, int], subsamples: int = 3,
                      target_to_source_ras: np.ndarray | None = None) -> list[np.ndarray]:
    """Several boolean masks of one source grid resampled onto another grid, in one pass.

    The same rule as :func:`sample_onto` (``subsamples``^3 points per target voxel, nearest source
    voxel, inside when more than half are), with the same result voxel for voxel, but the sample
    positions are computed once for all masks (packed as bits) and only for target voxels that
    can touch a mask: those whose centre lies within the masks' union dilated by the reach of a
    target voxel's samples (a conservative bound, so nothing outside it could count)."""
    from scipy import ndimage

    if not masks:
        return []
    if len(masks) > 8:
        raise VCPPError("internal: at most 8 masks per pass")
    src = np.zeros(masks[0].shape, np.uint8)
    for b, m in enumerate(masks):
        src |= (np.asarray(m, bool).astype(np.uint8) << b)
    union = src > 0
    if not union.any():
        return [np.zeros(tuple(shape), bool) for _ in masks]
    t = np.eye(4) if target_to_source_ras is None else _check_matrix(target_to_source_ras, "transform")
    m = np.linalg.inv(source_ijk_to_ras) @ t @ np.asarray(ijk_to_ras, float)
    # how far (in source voxels, per axis) a sample can be from its target voxel's centre
    half = 0.5 * (1 - 1 / subsamples) * np.abs(m[:3, :3]).sum(axis=1)
    reach = int(np.ceil(half.max())) + 1
    near = ndimage.binary_dilation(union, structure=np.ones((3, 3, 3), bool), iterations=reach)
    offsets = (np.arange(subsamples) + 0.5) / subsamples - 0.5
    sub = np.ascontiguousarray(np.stack(np.meshgrid(offsets, offsets, offsets, indexing="ij"), axis=-1).reshape(-1, 3))
    out = np.zeros(tuple(int(v) for v in shape), np.uint8)
    _majority_bits(src, near, np.ascontiguousarray(m[:3, :4]), sub, len(masks), out)
    return [(out >> b) & 1 > 0 for b in range(len(masks))]


@njit(cache=True)
def _majority_bits(src, near, m, sub, n_bits, out):  # pragma: no cover - compiled
    """Per target voxel whose centre's nearest source voxel is ``near`` the masks: for each bit of
    ``src``, set it in ``out`` when more than half of the subsamples ``sub`` (offsets in target voxels)
    land, at their nearest source voxel, on a voxel with that bit (``m``: target IJK -> source IJK, 3x4)."""
    n0, n1, n2 = src.shape
    counts = np.zeros(8, np.int64)
    for i in range(out.shape[0]):
        for j in range(out.shape[1]):
            for k in range(out.shape[2]):
                ci = int(np.rint(m[0, 0] * i + m[0, 1] * j + m[0, 2] * k + m[0, 3]))
                cj = int(np.rint(m[1, 0] * i + m[1, 1] * j + m[1, 2] * k + m[1, 3]))
                ck = int(np.rint(m[2, 0] * i + m[2, 1] * j + m[2, 2] * k + m[2, 3]))
                if ci < 0 or cj < 0 or ck < 0 or ci >= n0 or cj >= n1 or ck >= n2 or not near[ci, cj, ck]:
                    continue
                counts[:] = 0
                for s in range(sub.shape[0]):
                    x, y, z = i + sub[s, 0], j + sub[s, 1], k + sub[s, 2]
                    pi = int(np.rint(m[0, 0] * x + m[0, 1] * y + m[0, 2] * z + m[0, 3]))
                    pj = int(np.rint(m[1, 0] * x + m[1, 1] * y + m[1, 2] * z + m[1, 3]))
                    pk = int(np.rint(m[2, 0] * x + m[2, 1] * y + m[2, 2] * z + m[2, 3]))
                    if pi < 0 or pj < 0 or pk < 0 or pi >= n0 or pj >= n1 or pk >= n2:
                        continue
                    v = src[pi, pj, pk]
                    for b in range(n_bits):
                        if (v >> b) & 1:
                            counts[b] += 1
                bits = 0
                for b in range(n_bits):
                    if 2 * counts[b] > sub.shape[0]:
                        bits |= 1 << b
                out[i, j, k] = bits


def covering_grid(reference: VoxelGrid, extra_ras: np.ndarray, pad: int = 1) -> VoxelGrid:
    """An empty grid on ``reference``'s lattice (same axes, spacing, voxel centres) grown to also cover
    the RAS points ``extra_ras`` (n, 3); ``reference``'s voxel (0, 0, 0) is at ``offset`` in the result."""
    ijk = reference.ras_to_ijk_points(np.asarray(extra_ras, float).reshape(-1, 3))
    lo = np.minimum(np.floor(ijk.min(axis=0)).astype(int) - pad, 0) if len(ijk) else np.zeros(3, int)
    hi = np.maximum(np.ceil(ijk.max(axis=0)).astype(int) + pad, np.array(reference.shape) - 1) if len(ijk) else np.array(reference.shape) - 1
    m = reference.ijk_to_ras.copy()
    m[:3, 3] = m[:3, :3] @ lo + m[:3, 3]
    return VoxelGrid(np.zeros(tuple(hi - lo + 1), dtype=bool), m)


def embed(small: VoxelGrid, big: VoxelGrid) -> np.ndarray:
    """``small``'s mask placed into ``big``'s grid (the same lattice, ``big`` covering ``small``)."""
    off = np.rint(big.ras_to_ijk_points(small.ijk_to_ras[:3, 3])).astype(int)
    end = off + np.array(small.shape)
    if np.any(off < 0) or np.any(end > np.array(big.shape)):
        raise VCPPError("internal: the grid to embed is not inside the covering grid")
    out = np.zeros(big.shape, dtype=bool)
    out[off[0]:end[0], off[1]:end[1], off[2]:end[2]] = small.mask
    return out


def select_component(grid: VoxelGrid, component: str | int = "largest") -> tuple[VoxelGrid, list[str]]:
    """Keep one connected piece of the mask; return it and warnings for what was dropped.

    ``component``: ``"largest"`` (default), ``"all"`` (keep every piece), or the
    1-based rank of a piece by size.
    """
    pieces = grid.components()
    warnings: list[str] = []
    if len(pieces) <= 1 or component == "all":
        if len(pieces) > 1:
            warnings.append(f"the mask has {len(pieces)} disconnected pieces; all are kept as requested")
        return grid, warnings
    vols = [float(p.sum() * grid.voxel_volume_mm3 / 1000) for p in pieces]
    if component == "largest":
        rank = 1
    else:
        try:
            rank = int(component)
        except (TypeError, ValueError):
            raise VCPPError(f"component must be 'largest', 'all' or a piece number, got {component!r}") from None
        if not 1 <= rank <= len(pieces):
            raise VCPPError(f"component {rank} does not exist: the mask has {len(pieces)} pieces ({_fmt_vols(vols)} ml)")
    others = [(k, v) for k, v in enumerate(vols) if k != rank - 1]
    warnings.append(
        f"the mask has {len(pieces)} disconnected pieces; keeping #{rank} ({vols[rank - 1]:.2f} ml), "
        f"leaving out {describe_pieces(others)} (choose a piece number or all with «component»)"
    )
    return grid.with_mask(pieces[rank - 1]), warnings


#: Pieces below this volume (ml) are counted, not listed, in messages: clinical segmentations have many.
SPECK_ML = 0.05


def describe_pieces(pieces: list[tuple[int, float]]) -> str:
    """``[(index, ml)]`` as text: pieces of at least SPECK_ML listed by number, the specks counted."""
    big = [f"#{k + 1} {v:.2f} ml" for k, v in pieces if v >= SPECK_ML]
    specks = [v for _, v in pieces if v < SPECK_ML]
    if specks:
        big.append(f"{len(specks)} speck{'s' if len(specks) > 1 else ''} under {SPECK_ML:g} ml "
                   f"({sum(specks):.3f} ml in all)")
    return ", ".join(big)


def _fmt_vols(vols: list[float]) -> str:
    return describe_pieces(list(enumerate(vols)))
