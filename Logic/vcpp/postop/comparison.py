"""Pre- versus post-operative hematoma: what was removed, what remains, what is new.

PRE is read as for planning (isotropic voxels in its own image space). POST may
come from another scan (other spacing, extent, orientation): it is sampled at
PRE's voxel centres through RAS, optionally through a rigid registration
(POST RAS -> PRE RAS). The comparison grid is PRE's lattice grown to cover
POST too, so nothing that grew outside the original is cut off.

Segments: ``Pre-op hematoma`` (light brown), ``Removed`` (pre, not post; dark
brown), ``Remaining`` (pre and post; yellow), ``Outside original`` (post, not
pre; blue), and with a plan ``Planned coverage`` (the visited voxels; green)
and ``Planned but remaining`` (visited yet still there; red).
"""

from __future__ import annotations

import csv
import io
import os
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..atomic import write_json, write_text, write_with
from .. import defaults
from ..errors import VCPPError
from ..volume.grid import VoxelGrid, covering_grid, embed
from ..plan.document import PlanDocument
from ..plan.journal import read_journal
from ..volume.io import (LoadedVolume, SegmentOut, Structure, load_hematoma, read_structure, structure_bounds_ras,
                         structure_onto, write_segmentation)

COLORS = {
    "Pre-op hematoma": (0.86, 0.70, 0.55),
    "Removed": (0.45, 0.25, 0.10),
    "Remaining": (0.98, 0.90, 0.20),
    "Outside original": (0.20, 0.50, 0.95),
    "Planned coverage": (0.30, 0.80, 0.40),
    "Planned but remaining": (0.90, 0.15, 0.15),
}
LPS = np.diag([-1.0, -1.0, 1.0, 1.0])


def read_transform(path: str | os.PathLike) -> np.ndarray:
    """A rigid/affine registration as a 4x4 matrix mapping POST RAS to PRE RAS.

    * a text file with 16 numbers (a 4x4 matrix, row by row) or 12 (3x4): POST RAS -> PRE RAS,
      as Slicer's transform-to-parent of the post-op volume;
    * an ITK ``.tfm``/``.txt`` (``AffineTransform_double_3_3`` or ``MatrixOffsetTransformBase``,
      as Slicer saves a linear transform): ITK maps fixed to moving in LPS, i.e. PRE to POST
      for a post-op image registered to the pre-op one; it is converted and inverted.
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except OSError as exc:
        raise VCPPError(f"cannot read transform {p}: {exc}") from None
    if "Parameters:" in text:
        params = re.search(r"^Parameters:(.*)$", text, re.M)
        fixed = re.search(r"^FixedParameters:(.*)$", text, re.M)
        try:
            v = [float(x) for x in params.group(1).split()]  # type: ignore[union-attr]
            c = [float(x) for x in fixed.group(1).split()] if fixed else [0.0, 0.0, 0.0]
        except (AttributeError, ValueError):
            raise VCPPError(f"{p}: an ITK transform needs numeric Parameters and FixedParameters") from None
        if len(v) != 12 or len(c) != 3:
            raise VCPPError(f"{p}: only 3-D affine ITK transforms (12 parameters) are supported")
        a = np.array(v[:9]).reshape(3, 3)
        t, c = np.array(v[9:]), np.array(c)
        m = np.eye(4)
        m[:3, :3] = a
        m[:3, 3] = t + c - a @ c
        pre_to_post_ras = LPS @ m @ LPS
        return np.linalg.inv(pre_to_post_ras)
    try:
        v = [float(x) for x in text.replace(",", " ").split()]
    except ValueError:
        raise VCPPError(f"{p}: expected 16 numbers (a 4x4 matrix) or an ITK transform file") from None
    if len(v) == 12:
        v += [0.0, 0.0, 0.0, 1.0]
    if len(v) != 16:
        raise VCPPError(f"{p}: expected 16 numbers (a 4x4 matrix), found {len(v)}")
    m = np.array(v).reshape(4, 4)
    if not np.allclose(m[3], [0, 0, 0, 1]) or abs(np.linalg.det(m[:3, :3])) < 1e-9:
        raise VCPPError(f"{p}: not an affine 4x4 matrix (last row must be 0 0 0 1, the 3x3 part invertible)")
    return m


@dataclass
class Comparison:
    """Masks on the comparison grid and the numbers of the report."""

    grid: VoxelGrid  # geometry (mask = pre)
    pre: np.ndarray
    post: np.ndarray
    planned: np.ndarray | None
    pre_source_ml: float
    post_source_ml: float
    plan_coverage: float | None = None
    duration_min: float | None = None
    inputs: dict = field(default_factory=dict)

    @property
    def removed(self) -> np.ndarray:
        return self.pre & ~self.post

    @property
    def remaining(self) -> np.ndarray:
        return self.pre & self.post

    @property
    def outside(self) -> np.ndarray:
        return self.post & ~self.pre

    def ml(self, mask: np.ndarray) -> float:
        return float(mask.sum() * self.grid.voxel_volume_mm3 / 1000)

    def segments(self) -> list[SegmentOut]:
        segs = [SegmentOut("Pre-op hematoma", self.pre, COLORS["Pre-op hematoma"]),
                SegmentOut("Removed", self.removed, COLORS["Removed"]),
                SegmentOut("Remaining", self.remaining, COLORS["Remaining"]),
                SegmentOut("Outside original", self.outside, COLORS["Outside original"])]
        if self.planned is not None:
            segs += [SegmentOut("Planned coverage", self.planned, COLORS["Planned coverage"]),
                     SegmentOut("Planned but remaining", self.planned & self.post, COLORS["Planned but remaining"])]
        return segs

    def report(self) -> dict:
        pieces = self.grid.with_mask(self.post).component_volumes_ml()
        pre_ml = self.ml(self.pre)
        out = {
            "format": "vcpp-comparison",
            "version": 1,
            "inputs": self.inputs,
            "pre_volume_ml": pre_ml,
            "post_volume_ml": self.ml(self.post),
            "pre_source_volume_ml": self.pre_source_ml,
            "post_source_volume_ml": self.post_source_ml,
            "removed_ml": self.ml(self.removed),
            "remaining_ml": self.ml(self.remaining),
            "outside_original_ml": self.ml(self.outside),
            "achieved_coverage": self.ml(self.removed) / pre_ml if pre_ml else 0.0,
            "planned_coverage": self.plan_coverage,
            "residual_ml": self.ml(self.post),
            "residual_pieces_ml": pieces[:5],
            "residual_pieces": len(pieces),
            "duration_min": self.duration_min,
        }
        if self.planned is not None:
            out["planned_but_remaining_ml"] = self.ml(self.planned & self.post)
        return out


def _plan_grid_check(plan: PlanDocument, grid: VoxelGrid) -> None:
    if plan.grid_shape is not None and (tuple(plan.grid_shape) != grid.shape
                                        or not np.allclose(plan.grid_ijk_to_ras, grid.ijk_to_ras, atol=1e-6)):
        raise VCPPError("the plan was made on another grid than this pre-op segmentation gives: "
                        "give the plan's own input (and its «voxel_size» and «segment»)")


def compare(pre: str | os.PathLike | LoadedVolume, post: str | os.PathLike | Structure,
            plan: PlanDocument | None = None, post_to_pre_ras: np.ndarray | None = None, segment: str | None = None,
            post_segment: str | None = None, label: int | None = None, post_label: int | None = None,
            voxel_size: float = defaults.VOXEL_SIZE_MM, journal: str | os.PathLike | None = None) -> Comparison:
    """Compare PRE and POST segmentations on PRE's lattice (see the module docstring).

    ``pre`` is a file or an already loaded hematoma (its grid is the lattice); ``post`` a file
    or a :class:`Structure` in memory (the Slicer module passes segments without temporary files).
    ``post_to_pre_ras`` maps POST's RAS into PRE's (4x4; identity when the scans are registered)."""
    if plan is not None:
        req = plan.inputs("comparing on the plan's grid")
        segment = segment or req.segment
        voxel_size = req.voxel_size
    if isinstance(pre, LoadedVolume):
        pre_lv = pre
    else:
        pre_lv = load_hematoma(pre, segment, label, voxel_size, "all" if plan is None else req.component)
    if plan is not None:
        _plan_grid_check(plan, pre_lv.grid)
    st = post if isinstance(post, Structure) else read_structure(post, post_segment, post_label)
    kind, data, post_ml = st.kind, st.data, st.source_ml
    t = np.eye(4) if post_to_pre_ras is None else np.asarray(post_to_pre_ras, float)
    corners = structure_bounds_ras(kind, data)
    corners_pre = corners @ t[:3, :3].T + t[:3, 3] if len(corners) else corners
    grid = covering_grid(pre_lv.grid, corners_pre)
    pre_mask = embed(pre_lv.clot, grid)  # the whole clot: every piece, planned or not
    post_mask = structure_onto(kind, data, grid, np.linalg.inv(t))
    planned = None
    coverage = None
    if plan is not None:
        planned = np.zeros(grid.shape, bool)
        tips = plan.tip_ras[plan.visit_mask]
        if len(tips):
            ijk = np.rint(grid.ras_to_ijk_points(tips)).astype(int)
            planned[tuple(ijk.T)] = True
        # what the plan predicted it removes of the whole clot (older plans: the voxels it stopped at)
        coverage = plan.metrics.get("removed_fraction", plan.metrics.get("coverage"))
    inputs = {"pre": str(pre_lv.source.get("file", pre)) if isinstance(pre, LoadedVolume) else str(pre),
              "post": str(st.source.get("file", "")), "segment": segment, "post_segment": post_segment,
              "voxel_size_mm": voxel_size, "post_to_pre_ras": t.tolist()}
    duration = read_journal(journal, plan.plan_id if plan is not None else None).duration_min if journal else None
    return Comparison(grid.with_mask(pre_mask), pre_mask, post_mask, planned, pre_lv.source_volume_ml, post_ml, coverage,
                      duration, inputs)


REPORT_ROWS = [
    ("pre_volume_ml", "pre-op volume (ml)", "{:.2f}"),
    ("post_volume_ml", "post-op volume (ml)", "{:.2f}"),
    ("removed_ml", "removed volume (ml)", "{:.2f}"),
    ("achieved_coverage", "achieved coverage (%)", "pct"),
    ("planned_coverage", "planned removal (%)", "pct"),
    ("outside_original_ml", "outside the original (ml)", "{:.2f}"),
    ("residual_ml", "residual volume (ml)", "{:.2f}"),
    ("residual_pieces", "residual pieces", "{}"),
    ("duration_min", "duration (min)", "{:.1f}"),
]


def format_report(rep: dict) -> str:
    lines = []
    for key, label, fmt in REPORT_ROWS:
        v = rep.get(key)
        text = "n/a" if v is None else (f"{100 * v:.1f}" if fmt == "pct" else fmt.format(v))
        lines.append(f"{label:<30}{text:>10}")
    if rep.get("residual_pieces_ml"):
        lines.append(f"{'largest residual pieces (ml)':<30}{', '.join(f'{v:.2f}' for v in rep['residual_pieces_ml']):>10}")
    return "\n".join(lines)


def report_csv(rep: dict) -> str:
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow([k for k, _, _ in REPORT_ROWS])
    w.writerow(["" if rep.get(k) is None else rep.get(k) for k, _, _ in REPORT_ROWS])
    return buf.getvalue()


def display_axes(ijk_to_ras: np.ndarray) -> list[tuple[str, bool]]:
    """Per grid axis (i, j, k): the patient direction its display points to (``R``, ``A`` or ``S``: the
    RAS axis it is closest to) and whether it must be reversed so that it points that way (a grid axis
    running toward L, P or I, as CT grids in LPS do). Pictures draw each axis reversed where it says, so
    right is right and anterior is up whatever the scanner's axes."""
    m = np.asarray(ijk_to_ras, float)[:3, :3]
    out = []
    for a in range(3):
        k = int(np.argmax(np.abs(m[:, a])))
        out.append(("RAS"[k], bool(m[k, a] < 0)))
    return out


def plot_comparison(path: str | os.PathLike, cmp: Comparison) -> None:
    """Three orthogonal slices through the pre-op centroid (removed, remaining, outside; the planned
    coverage outlined), in mm along the grid's axes, each titled with where it cuts (RAS mm)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    g = cmp.grid
    c = np.rint(g.ras_to_ijk_points(g.centroid_ras())).astype(int) if cmp.pre.any() else np.array(g.shape) // 2
    c = np.clip(c, 0, np.array(g.shape) - 1)
    rgb = np.ones(g.shape + (3,))
    for name, mask in (("Removed", cmp.removed), ("Remaining", cmp.remaining), ("Outside original", cmp.outside)):
        rgb[mask] = COLORS[name]
    spacing = np.linalg.norm(g.ijk_to_ras[:3, :3], axis=0)
    # each grid axis drawn toward the patient direction it is closest to, reversed where it runs the other way
    axes_dir = display_axes(g.ijk_to_ras)
    centre_ras = g.ijk_to_ras_points(c[None])[0]
    from ..outputs.render import orientation_letters
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.2), dpi=100, layout="constrained")
    for ax, drop in zip(axes, (2, 1, 0)):
        h, v = [a for a in range(3) if a != drop]
        sl = [slice(None)] * 3
        sl[drop] = c[drop]
        flip = tuple(slice(None, None, -1) if axes_dir[a][1] else slice(None) for a in (h, v))
        img = rgb[tuple(sl)][flip]
        extent = (0, img.shape[0] * spacing[h], 0, img.shape[1] * spacing[v])
        ax.imshow(np.transpose(img, (1, 0, 2)), origin="lower", interpolation="nearest", extent=extent)
        if cmp.planned is not None and cmp.planned[tuple(sl)].any():
            ax.contour(cmp.planned[tuple(sl)][flip].T.astype(float), levels=[0.5], colors=[COLORS["Planned coverage"]],
                       linewidths=1.2, extent=extent, origin="lower")
        for setter, a in ((ax.set_xlabel, h), (ax.set_ylabel, v)):
            letter, reversed_ = axes_dir[a]
            setter(f"toward {letter} (grid axis {'ijk'[a]}{', reversed' if reversed_ else ''}), mm")
        orientation_letters(ax, axes_dir[h][0], axes_dir[v][0])
        ax.set_title(f"slice {'ijk'[drop]} = {c[drop]} through R {centre_ras[0]:.1f}, A {centre_ras[1]:.1f}, "
                     f"S {centre_ras[2]:.1f} mm", fontsize=9)
    rep = cmp.report()
    handles = [Patch(color=COLORS[n], label=n) for n in ("Removed", "Remaining", "Outside original")]
    if cmp.planned is not None:
        handles.append(Line2D([], [], color=COLORS["Planned coverage"], label="Planned coverage (outline)"))
    fig.legend(handles=handles, loc="outside lower center", ncol=len(handles), frameon=False)
    fig.suptitle(f"Pre- vs post-operative: removed {rep['removed_ml']:.1f} ml of {rep['pre_volume_ml']:.1f} ml "
                 f"({100 * rep['achieved_coverage']:.0f} %), residual {rep['residual_ml']:.1f} ml", fontsize=11)
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"), suffix=".png")
    plt.close(fig)


def write_comparison(cmp: Comparison, out_dir: str | os.PathLike) -> dict[str, Path]:
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {"segments": out / "comparison.seg.nrrd", "report": out / "comparison.json", "csv": out / "comparison.csv",
             "picture": out / "comparison.png"}
    rep = cmp.report()
    write_segmentation(files["segments"], cmp.grid.ijk_to_ras, cmp.segments())
    write_json(files["report"], rep)
    write_text(files["csv"], report_csv(rep))
    plot_comparison(files["picture"], cmp)
    return files
