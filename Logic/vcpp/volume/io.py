"""Reading hematoma segmentations and writing segments back, in Slicer's formats.

Readers: Slicer ``.seg.nrrd`` (3-D single-layer and 4-D multi-layer), plain
labelmap ``.nrrd``/``.nhdr``, NIfTI ``.nii``/``.nii.gz``, and closed surface
meshes (``.stl .ply .obj .vtk .vtp``). Files are LPS (NRRD as Slicer writes
it, mesh files as Slicer exports them unless their header says ``SPACE=RAS``);
NIfTI affines are RAS. Everything is converted to RAS at this boundary.
"""

from __future__ import annotations

import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import write_with
from ..errors import VCPPError
from .grid import LabelImage, VoxelGrid, resample_isotropic, select_component
from .paths import MESH_SUFFIXES, file_suffix as _suffix, require_file
from .mesh import mesh_volume_ml, read_mesh, voxelize_mesh, voxelize_mesh_onto  # noqa: F401 (a module per format; the names stay importable here)

LPS_TO_RAS = np.diag([-1.0, -1.0, 1.0, 1.0])
LABELMAP_SUFFIXES = (".seg.nrrd", ".nrrd", ".nhdr", ".nii", ".nii.gz")


@dataclass(frozen=True)
class SegmentInfo:
    """One segment of a Slicer segmentation file."""

    id: str
    name: str
    label_value: int
    layer: int
    color: tuple[float, float, float]
    extent: tuple[int, int, int, int, int, int] | None


@dataclass(frozen=True)
class Segmentation:
    """A Slicer segmentation: ``layers[l, i, j, k]`` label arrays and segment descriptions."""

    layers: np.ndarray
    ijk_to_ras: np.ndarray
    segments: list[SegmentInfo]

    def find(self, segment: str | None = None, label: int | None = None) -> SegmentInfo:
        """A segment by name or ID (``segment``) or by label value; the error lists what exists."""
        listing = ", ".join(f"'{s.name}' (ID {s.id}, label {s.label_value})" for s in self.segments) or "none"
        if segment is not None:
            for s in self.segments:
                if s.name == segment or s.id == segment:
                    return s
            raise VCPPError(f"segment '{segment}' not found; the file has: {listing}")
        if label is not None:
            hits = [s for s in self.segments if s.label_value == label]
            if len(hits) == 1:
                return hits[0]
            if len(hits) > 1:
                raise VCPPError(f"label {label} is used by several layers ({listing}): choose one by name («segment»)")
            raise VCPPError(f"no segment has label {label}; the file has: {listing}")
        if len(self.segments) == 1:
            return self.segments[0]
        if not self.segments:
            raise VCPPError("the labelmap is empty: no voxel is labelled (all zero); segment the hematoma first")
        raise VCPPError(f"the file holds {len(self.segments)} segments, choose one by name («segment»): {listing}")

    def mask(self, info: SegmentInfo) -> np.ndarray:
        """Boolean ``[i, j, k]`` mask of one segment, limited to its declared extent."""
        m = self.layers[info.layer] == info.label_value
        if info.extent is not None:
            e = info.extent
            box = np.zeros_like(m)
            if e[1] >= e[0] and e[3] >= e[2] and e[5] >= e[4]:
                box[e[0]:e[1] + 1, e[2]:e[3] + 1, e[4]:e[5] + 1] = True
            m &= box
        return m


@dataclass
class LoadedVolume:
    """The hematoma as the planner receives it, with what was done to get there."""

    grid: VoxelGrid
    source_volume_ml: float
    source: dict
    warnings: list[str] = field(default_factory=list)
    #: IJK->RAS and shape of the input labelmap's grid (None for meshes): outputs go back onto it
    source_geometry: tuple[np.ndarray, tuple[int, int, int]] | None = None
    #: every piece of the structure (the whole clot), on ``grid``'s lattice; None: ``grid`` is all of it
    whole: VoxelGrid | None = None

    @property
    def clot(self) -> VoxelGrid:
        """The whole clot, every piece of it, on the planning grid's lattice: what outcome figures count."""
        return self.whole if self.whole is not None else self.grid


# ---------------------------------------------------------------- NRRD -----
def _nrrd_geometry(header: dict, spatial_axes: list[int], path: Path) -> np.ndarray:
    space = str(header.get("space", "left-posterior-superior")).lower()
    dirs = np.asarray(header.get("space directions"), dtype=float)
    if dirs.ndim != 2:
        raise VCPPError(f"{path}: the NRRD header has no usable 'space directions': it is not a spatial image")
    dirs = dirs[spatial_axes]
    origin = np.asarray(header.get("space origin", [0, 0, 0]), dtype=float)
    m = np.eye(4)
    m[:3, :3] = dirs.T
    m[:3, 3] = origin
    if space in ("left-posterior-superior", "lps", "3d-left-handed"):
        m = LPS_TO_RAS @ m
    elif space in ("right-anterior-superior", "ras", "3d-right-handed"):
        pass
    else:
        raise VCPPError(f"{path}: NRRD space '{space}' is not supported (use RAS or LPS)")
    return m


def _read_nrrd(path: Path) -> tuple[np.ndarray, dict]:
    import nrrd

    try:
        data, header = nrrd.read(str(path), index_order="F")
    except Exception as exc:  # pynrrd raises several types for broken files
        raise VCPPError(f"{path} is not a readable NRRD file ({exc})") from None
    return data, header


def _check_integer_labels(data: np.ndarray, path: Path) -> np.ndarray:
    if data.dtype.kind == "f":
        if not np.all(np.isfinite(data)) or np.any(data != np.round(data)):
            raise VCPPError(
                f"{path} holds non-integer values: it looks like an image, not a labelmap; "
                "export the segmentation (Segmentations module) and give that file"
            )
        return data.astype(np.int32)
    if data.dtype.kind not in "iub":
        raise VCPPError(f"{path} has voxel type {data.dtype}, not an integer labelmap")
    if data.dtype.kind in "iu" and data.size:
        lo, hi = int(data.min()), int(data.max())
        # labels are small non-negative numbers; a CT (Hounsfield units) has negative values or hundreds
        # of distinct ones (counted on a sample: a whole CT has tens of millions of voxels)
        distinct = len(np.unique(data.ravel()[:: max(1, data.size // 2_000_000)])) if hi > MAX_LABELS else 0
        if lo < 0 or distinct > MAX_LABELS:
            raise VCPPError(
                f"{path} holds values from {lo} to {hi}" + (f" ({distinct}+ distinct)" if distinct else "")
                + ": it looks like an image (a CT scan?), not a labelmap; export the segmentation "
                "(Segmentations module) and give that file")
    return data


#: More distinct values than this (or any negative one) make an integer volume an image, not a labelmap.
MAX_LABELS = 100


def read_segmentation(path: str | os.PathLike) -> Segmentation:
    """Read a Slicer ``.seg.nrrd`` (3-D or 4-D layout) or a plain labelmap NRRD as a segmentation.

    A plain labelmap gets one segment per label value, named ``Label_<value>``.
    """
    p = require_file(path)
    data, header = _read_nrrd(p)
    kinds = [str(k).lower() for k in header.get("kinds", ["domain"] * data.ndim)]
    if data.ndim == 4:
        list_axes = [a for a, k in enumerate(kinds) if k not in ("domain", "space")]
        if len(list_axes) != 1:
            raise VCPPError(f"{p}: a 4-D NRRD must have one non-spatial (list) axis, kinds are {kinds}")
        la = list_axes[0]
        spatial = [a for a in range(4) if a != la]
        layers = np.moveaxis(data, la, 0)
    elif data.ndim == 3:
        spatial = [0, 1, 2]
        layers = data[np.newaxis]
    else:
        raise VCPPError(f"{p} is {data.ndim}-D; a hematoma labelmap must be 3-D (a 2-D slice cannot be planned on)")
    layers = _check_integer_labels(layers, p)
    ijk_to_ras = _nrrd_geometry(header, spatial, p)
    segments = _segments_from_header(header)
    if not segments:
        values = [int(v) for v in np.unique(layers[0]) if v != 0]
        segments = [SegmentInfo(f"Label_{v}", f"Label_{v}", v, 0, (1.0, 0.0, 0.0), None) for v in values]
    for s in segments:
        if s.layer >= layers.shape[0]:
            raise VCPPError(f"{p}: segment '{s.name}' is on layer {s.layer} but the file has {layers.shape[0]} layer(s)")
    return Segmentation(layers, ijk_to_ras, segments)


def _segments_from_header(header: dict) -> list[SegmentInfo]:
    numbers = sorted({int(m.group(1)) for k in header for m in [re.match(r"Segment(\d+)_ID$", k)] if m})
    out = []
    for n in numbers:
        g = lambda key, default=None: header.get(f"Segment{n}_{key}", default)  # noqa: E731
        extent = g("Extent")
        ext = tuple(int(v) for v in str(extent).split()) if extent else None
        color = tuple(float(v) for v in str(g("Color", "1 0 0")).split()[:3])
        out.append(
            SegmentInfo(
                id=str(g("ID")),
                name=str(g("Name", g("ID"))),
                label_value=int(g("LabelValue", 1)),
                layer=int(g("Layer", 0)),
                color=color,  # type: ignore[arg-type]
                extent=ext if ext is not None and len(ext) == 6 else None,  # type: ignore[arg-type]
            )
        )
    return out


# --------------------------------------------------------------- NIfTI -----
def read_nifti(path: str | os.PathLike) -> LabelImage:
    """A NIfTI labelmap (its affine is RAS already)."""
    import nibabel as nib

    p = require_file(path)
    try:
        img = nib.load(str(p))
        data = np.asanyarray(img.dataobj)
    except Exception as exc:
        raise VCPPError(f"{p} is not a readable NIfTI file ({exc})") from None
    if data.ndim == 4 and data.shape[3] == 1:
        data = data[..., 0]
    if data.ndim != 3:
        raise VCPPError(f"{p} is {data.ndim}-D; a hematoma labelmap must be 3-D")
    return LabelImage(_check_integer_labels(data, p), np.asarray(img.affine, dtype=float))


# --------------------------------------------------------------- meshes ----
def load_hematoma(
    path: str | os.PathLike,
    segment: str | None = None,
    label: int | None = None,
    voxel_size: float = 1.0,
    component: str | int = "largest",
    mesh_space: str = "auto",
) -> LoadedVolume:
    """Read any supported input and return the hematoma as an isotropic :class:`VoxelGrid`.

    ``segment`` (name or ID) or ``label`` select the structure in labelmaps;
    ``voxel_size`` is the isotropic spacing in mm (the paper's 1 mm);
    ``component`` chooses among disconnected pieces (default the largest,
    with a warning naming what was left out).
    """
    st = read_structure(path, segment, label, mesh_space)
    if st.kind == "labelmap" and not st.data.data.any():
        what = f"segment '{st.source['segment']}'" if "segment" in st.source else "the labelmap"
        raise VCPPError(f"{what} in {path} is empty: paint it in Slicer or choose another segment")
    if st.kind == "mesh":
        grid = voxelize_mesh(*st.data, voxel_size)
    else:
        grid = resample_isotropic(st.data, 1, voxel_size)
    if grid.voxels == 0:
        raise VCPPError(f"{path}: the structure is smaller than one {voxel_size} mm voxel; use a smaller «voxel_size»")
    whole = grid
    grid, warnings = select_component(grid, component)
    geometry = (st.data.ijk_to_ras, tuple(st.data.data.shape)) if st.kind == "labelmap" else None
    return LoadedVolume(grid, st.source_ml, st.source, warnings, geometry, None if grid is whole else whole)


@dataclass
class Structure:
    """A structure as read, before any resampling: ``kind`` "labelmap" (``data`` a 0/1
    LabelImage) or "mesh" (``data`` = (vertices_ras, faces)), its volume and where it came from."""

    kind: str
    data: object
    source_ml: float
    source: dict


def read_structure(path: str | os.PathLike, segment: str | None = None, label: int | None = None,
                   mesh_space: str = "auto") -> Structure:
    """Read a hematoma (or any structure) from any supported file, without resampling it."""
    p = require_file(path)
    suffix = _suffix(p)
    source: dict = {"file": str(p), "format": suffix}
    if suffix in MESH_SUFFIXES:
        verts, faces = read_mesh(p, mesh_space)
        return Structure("mesh", (verts, faces), mesh_volume_ml(verts, faces), source)
    if suffix in (".seg.nrrd", ".nrrd", ".nhdr"):
        seg = read_segmentation(p)
        info = seg.find(segment, label)
        mask = seg.mask(info)
        m = seg.ijk_to_ras
        source.update(segment=info.name, segment_id=info.id, label=info.label_value)
    elif suffix in (".nii", ".nii.gz"):
        image = read_nifti(p)
        values = [int(v) for v in np.unique(image.data) if v != 0]
        if label is None:
            if len(values) != 1:
                raise VCPPError(f"{p} holds labels {values or 'none'}: choose the structure by its label value («label»)")
            label = values[0]
        elif label not in values:
            raise VCPPError(f"label {label} is not in {p}; it holds labels {values or 'none'}")
        mask = image.data == label
        m = image.ijk_to_ras
        source.update(label=label)
    else:
        raise VCPPError(f"{p}: unknown file type '{suffix}'; give one of {', '.join(LABELMAP_SUFFIXES + MESH_SUFFIXES)}")
    ml = float(mask.sum() * abs(np.linalg.det(m[:3, :3])) / 1000)
    return Structure("labelmap", LabelImage(mask.astype(np.uint8), m), ml, source)


def structure_bounds_ras(kind: str, data) -> np.ndarray:
    """RAS corners (8, 3) of a structure's bounding box (voxel faces for labelmaps)."""
    import itertools

    if kind == "mesh":
        pts = data[0]
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return np.array(list(itertools.product(*zip(lo, hi))))
    idx = np.argwhere(data.data > 0)
    if len(idx) == 0:
        return np.zeros((0, 3))
    lo, hi = idx.min(axis=0) - 0.5, idx.max(axis=0) + 0.5
    c = np.array(list(itertools.product(*zip(lo, hi))))
    return c @ data.ijk_to_ras[:3, :3].T + data.ijk_to_ras[:3, 3]


def structure_onto(kind: str, data, grid: VoxelGrid, grid_to_structure_ras: np.ndarray | None = None) -> np.ndarray:
    """A structure from :func:`read_structure` as a boolean mask on ``grid``'s geometry.

    ``grid_to_structure_ras`` maps the grid's RAS into the structure's RAS (identity by default).
    """
    from .grid import sample_masks_onto

    if kind == "mesh":
        verts, faces = data
        if grid_to_structure_ras is not None:
            inv = np.linalg.inv(grid_to_structure_ras)
            verts = verts @ inv[:3, :3].T + inv[:3, 3]
        return voxelize_mesh_onto(verts, faces, grid.ijk_to_ras, grid.shape)
    # the sample_onto rule in one masked pass (the same voxels)
    return sample_masks_onto([data.data == 1], data.ijk_to_ras, grid.ijk_to_ras, grid.shape,
                             target_to_source_ras=grid_to_structure_ras)[0]


# --------------------------------------------------------------- writing ---
DEFAULT_COLORS = [
    (0.85, 0.60, 0.45),
    (0.95, 0.90, 0.25),
    (0.45, 0.25, 0.10),
    (0.20, 0.60, 0.90),
    (0.90, 0.30, 0.30),
    (0.40, 0.80, 0.40),
]


@dataclass(frozen=True)
class SegmentOut:
    """A segment to write: a name, a boolean mask on the shared grid, an RGB colour (0..1)."""

    name: str
    mask: np.ndarray
    color: tuple[float, float, float] | None = None


def write_segmentation(path: str | os.PathLike, ijk_to_ras: np.ndarray, segments: list[SegmentOut],
                       crop: bool = False) -> None:
    """Write segments sharing one grid to a Slicer ``.seg.nrrd`` (LPS), atomically.

    Non-overlapping segments go into one 3-D labelmap (label values 1..n);
    overlapping ones use Slicer's 4-D multi-layer layout. The header carries
    the keys Slicer itself writes. With ``crop`` the array is cut to the
    segments' bounding box as Slicer does, the offset recorded in
    ``Segmentation_ReferenceImageExtentOffset``.
    """
    import nrrd

    if not segments:
        raise VCPPError("nothing to write: no segments given")
    shape = segments[0].mask.shape
    for s in segments:
        if s.mask.shape != shape:
            raise VCPPError(f"segment '{s.name}' has shape {s.mask.shape}, expected {shape}: all segments share one grid")
    offset = np.zeros(3, dtype=int)
    if crop:
        union = np.zeros(shape, dtype=bool)
        for s in segments:
            union |= s.mask.astype(bool)
        if union.any():
            idx = np.argwhere(union)
            lo, hi = idx.min(axis=0), idx.max(axis=0) + 1
            box = tuple(slice(a, b) for a, b in zip(lo, hi))
            segments = [SegmentOut(s.name, s.mask[box], s.color) for s in segments]
            ijk_to_ras = np.asarray(ijk_to_ras, float).copy()
            ijk_to_ras[:3, 3] = ijk_to_ras[:3, :3] @ lo + ijk_to_ras[:3, 3]
            offset = lo
            shape = segments[0].mask.shape
    # greedy layer assignment: a segment goes to the first layer it does not overlap
    layer_union: list[np.ndarray] = []
    placement: list[tuple[int, int]] = []
    next_label: list[int] = []
    for s in segments:
        m = s.mask.astype(bool)
        for li, union in enumerate(layer_union):
            if not np.any(union & m):
                union |= m
                next_label[li] += 1
                placement.append((li, next_label[li]))
                break
        else:
            layer_union.append(m.copy())
            next_label.append(1)
            placement.append((len(layer_union) - 1, 1))
    nlayers = len(layer_union)
    data = np.zeros((nlayers,) + shape, dtype=np.uint8)
    for s, (li, lv) in zip(segments, placement):
        data[li][s.mask.astype(bool)] = lv
    lps = np.diag([-1.0, -1.0, 1.0, 1.0]) @ np.asarray(ijk_to_ras, float)
    header: dict = {
        "type": "unsigned char",
        "space": "left-posterior-superior",
        "space origin": lps[:3, 3],
        "encoding": "gzip",
    }
    if nlayers == 1:
        out = data[0]
        header["space directions"] = lps[:3, :3].T
        header["kinds"] = ["domain", "domain", "domain"]
    else:
        out = data
        header["space directions"] = np.vstack([np.full(3, np.nan), lps[:3, :3].T])
        header["kinds"] = ["list", "domain", "domain", "domain"]
    custom: dict[str, str] = {}
    for n, (s, (li, lv)) in enumerate(zip(segments, placement)):
        idx = np.argwhere(s.mask)
        ext = (
            f"{idx[:, 0].min()} {idx[:, 0].max()} {idx[:, 1].min()} {idx[:, 1].max()} {idx[:, 2].min()} {idx[:, 2].max()}"
            if len(idx)
            else "0 -1 0 -1 0 -1"
        )
        color = s.color or DEFAULT_COLORS[n % len(DEFAULT_COLORS)]
        seg_id = re.sub(r"[^A-Za-z0-9_]+", "_", s.name) or f"Segment_{n + 1}"
        custom.update(
            {
                f"Segment{n}_Color": " ".join(f"{c:.6g}" for c in color),
                f"Segment{n}_ColorAutoGenerated": "0",
                f"Segment{n}_Extent": ext,
                f"Segment{n}_ID": seg_id,
                f"Segment{n}_LabelValue": str(lv),
                f"Segment{n}_Layer": str(li),
                f"Segment{n}_Name": s.name,
                f"Segment{n}_NameAutoGenerated": "0",
                f"Segment{n}_Tags": "|",
            }
        )
    custom.update(
        {
            "Segmentation_ContainedRepresentationNames": "Binary labelmap|",
            "Segmentation_MasterRepresentation": "Binary labelmap",
            "Segmentation_ReferenceImageExtentOffset": " ".join(str(int(v)) for v in offset),
        }
    )
    header.update(custom)
    write_with(
        path,
        lambda tmp: nrrd.write(str(tmp), out, header, index_order="F", custom_field_map={k: "string" for k in custom},
                           compression_level=1),  # level 9 took 5x longer for 10 % smaller masks
        suffix=".nrrd",
    )
