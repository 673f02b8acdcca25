"""Plan files: ``plan.json`` (versioned), the tip path as a Slicer markups curve, the planned
coverage as segments, a waypoint CSV, VTK polydata of the path and tube, and a picture.

Every file is written atomically: a reader never sees half a plan.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Callable

import numpy as np

from ..atomic import write_text
from ..plan.document import PlanDocument
from ..robot.entry import transform_points
from ..errors import VCPPError
from ..volume.markups import write_markups
from ..planning.metrics import sweep_split, tip_path
from ..planning.pipeline import PlanResult, visited_mask
from ..robot.kinematics import Robot
from ..volume.io import SegmentOut, write_segmentation

def plan_document(result: PlanResult) -> PlanDocument:
    """The plan document (``plan.json``) of a result."""
    p = result.plan
    ws = result.prepared.workspace
    voxel = np.asarray(p.voxel, np.int64).reshape(-1, 3)  # the plan's rows already say -1 where no voxel is visited
    return PlanDocument(
        request=result.request, robot=ws.robot, robot_to_ras=ws.robot_to_ras, kind=list(p.kind),
        q=np.asarray(p.q, float).reshape(-1, 3), tip_ras=np.asarray(p.tip_ras, float).reshape(-1, 3), voxel=voxel,
        grid_ijk_to_ras=ws.hematoma.ijk_to_ras, grid_shape=tuple(ws.hematoma.shape),
        entry_axis={
            "enters_ras": _maybe_list(ws.retraction_point_ras()),
            "leaves_ras": _maybe_list(ws.exit_point_ras()),
            "z_in_mm": _finite(ws.z_in),
            "z_out_mm": _finite(ws.z_out),
        },
        shell_width_mm=p.shell_width_mm, metrics=result.metrics, timing=result.timing, notes=list(p.notes),
        warnings=list(result.warnings), swept=result.swept_until, suction=result.suction)


def _maybe_list(v):
    return None if v is None else [float(x) for x in v]


def _finite(v: float):
    return float(v) if np.isfinite(v) else None


def waypoints_csv(result: PlanResult) -> str:
    """The waypoints as CSV text: index, kind, q (mm, mm, rad), tip (RAS mm), planning-grid voxel."""
    p = result.plan
    header = "index,kind,beta1_mm,beta2_mm,alpha_rad,tip_r_mm,tip_a_mm,tip_s_mm,voxel_i,voxel_j,voxel_k,suction\n"
    visit = p.visit_mask
    rows = []
    suction = result.suction if result.suction is not None else np.ones(len(p), bool)
    for i, (k, q, t, v, vis) in enumerate(zip(p.kind, p.q.tolist(), p.tip_ras.tolist(), p.voxel.tolist(), visit.tolist())):
        vox = "%d,%d,%d" % tuple(v) if vis else ",,"
        rows.append("%d,%s,%.6f,%.6f,%.6f,%.4f,%.4f,%.4f,%s,%s\n" % (i, k, *q, *t, vox, "on" if suction[i] else "off"))
    return header + "".join(rows)


def coverage_segments(result: PlanResult) -> list[SegmentOut]:
    """Hematoma, shrunk hematoma, planned (visited) and swept coverage, on the planning grid.

    ``write_outputs`` writes them on the planning grid (exact voxels) and, resampled, on the
    input labelmap's own grid (``coverage.seg.nrrd``: the same geometry as the input)."""
    ws = result.prepared.workspace
    swept = sweep_split(ws, result.plan.q, result.request.aspiration_radius_mm, suction=result.suction)[0]
    return [
        SegmentOut("Hematoma", ws.hematoma.mask, (0.85, 0.60, 0.45)),
        SegmentOut("Safety margin volume", ws.tips.mask, (0.95, 0.80, 0.55)),
        SegmentOut("Planned coverage", visited_mask(result), (0.20, 0.60, 0.95)),
        SegmentOut("Swept coverage", swept, (0.30, 0.85, 0.40)),
    ]


def source_subgrid(result: PlanResult) -> tuple[np.ndarray, tuple[int, int, int]] | None:
    """The part of the input labelmap's grid that covers the planning grid (IJK->RAS, shape), or None."""
    geom = result.prepared.loaded.source_geometry
    if geom is None:
        return None
    m, shape = geom
    corners = result.prepared.workspace.hematoma.bounds_ras()
    import itertools

    pts = np.array(list(itertools.product(*zip(corners[0], corners[1]))))
    ijk = pts @ np.linalg.inv(m)[:3, :3].T + np.linalg.inv(m)[:3, 3]
    lo = np.clip(np.floor(ijk.min(axis=0)).astype(int) - 1, 0, np.array(shape) - 1)
    hi = np.clip(np.ceil(ijk.max(axis=0)).astype(int) + 1, 0, np.array(shape) - 1)
    sub = np.array(m, float, copy=True)
    sub[:3, 3] = m[:3, :3] @ lo + m[:3, 3]
    return sub, tuple(int(v) for v in hi - lo + 1)


def on_source_grid(result: PlanResult, segments: list[SegmentOut]) -> tuple[np.ndarray, list[SegmentOut]] | None:
    """The segments resampled onto the input labelmap's own lattice (same geometry as the input),
    all in one pass over the part of that lattice the planning grid covers."""
    from ..volume.grid import sample_masks_onto

    sub = source_subgrid(result)
    if sub is None:
        return None
    m, shape = sub
    plan_m = result.prepared.workspace.hematoma.ijk_to_ras
    masks = sample_masks_onto([s.mask for s in segments], plan_m, m, shape)
    return m, [SegmentOut(s.name, mask, s.color) for s, mask in zip(segments, masks)]


def tube_polydata_points(robot: Robot, robot_to_ras: np.ndarray, q: np.ndarray, step: float = 0.5) -> np.ndarray:
    """RAS points along the robot's backbone at configuration ``q``, from the front plate to the tip."""
    return transform_points(robot_to_ras, robot.backbone(q, step=step))


def _vtk_binary(a: np.ndarray) -> str:
    """A VTK XML inline binary DataArray body: base64 of a UInt32 byte count, then the raw data."""
    import base64

    raw = np.ascontiguousarray(a).astype(a.dtype.newbyteorder("<"), copy=False).tobytes()
    return base64.b64encode(np.uint32(len(raw)).astype("<u4").tobytes() + raw).decode("ascii")


def write_vtp(path: str | os.PathLike, lines: list[np.ndarray], names: list[str]) -> None:
    """Polylines (RAS mm) as VTK XML polydata (``.vtp``, inline binary) with a ``part`` cell array
    numbering them and a ``names`` field data array naming them. Written with numpy, not VTK: the
    format is a few lines of XML, and importing VTK would cost the command 0.15 s and 50 MB."""
    pts = np.vstack(lines).astype(np.float64) if lines else np.zeros((0, 3))
    sizes = np.array([len(line) for line in lines], np.int64)
    offsets = np.cumsum(sizes).astype(np.int64)  # VTK XML: the end of each cell
    conn = np.arange(int(offsets[-1]) if len(offsets) else 0, dtype=np.int64)
    part = np.arange(len(lines), dtype=np.int32)
    label = ";".join(n.replace(";", ",").replace("<", "(").replace(">", ")").replace("&", "and") for n in names)
    name_bytes = " ".join(str(b) for b in label.encode("utf-8") + bytes(1))  # a VTK string array: bytes, NUL-ended
    xml = (
        '<?xml version="1.0"?>\n'
        '<VTKFile type="PolyData" version="1.0" byte_order="LittleEndian" header_type="UInt32">\n'
        f' <PolyData>\n  <FieldData>\n   <Array type="String" Name="part_names" NumberOfTuples="1" format="ascii">'
        f'{name_bytes}</Array>\n  </FieldData>\n'
        f'  <Piece NumberOfPoints="{len(pts)}" NumberOfVerts="0" NumberOfLines="{len(lines)}" NumberOfStrips="0" '
        'NumberOfPolys="0">\n'
        f'   <Points>\n    <DataArray type="Float64" NumberOfComponents="3" format="binary">{_vtk_binary(pts)}'
        '</DataArray>\n   </Points>\n'
        f'   <CellData Scalars="part">\n    <DataArray type="Int32" Name="part" format="binary">{_vtk_binary(part)}'
        '</DataArray>\n   </CellData>\n'
        f'   <Lines>\n    <DataArray type="Int64" Name="connectivity" format="binary">{_vtk_binary(conn)}</DataArray>\n'
        f'    <DataArray type="Int64" Name="offsets" format="binary">{_vtk_binary(offsets)}</DataArray>\n   </Lines>\n'
        '  </Piece>\n </PolyData>\n</VTKFile>\n')
    write_text(path, xml)


def write_outputs(result: PlanResult, out_dir: str | os.PathLike, tube_at: list[int] | None = None,
                  picture: bool = True, prefix: str = "",
                  progress: Callable[[int, int, str], None] | None = None) -> dict[str, Path]:
    """Write every plan file into ``out_dir`` (created if needed); returns their paths by role.

    ``progress(done, total, what)`` is told before each file; the seconds spent are added to
    ``result.timing`` as ``outputs_s`` (and ``total_s`` = planning + outputs) before
    ``plan.json`` is written last, so the file says how long the whole command took."""
    t0 = time.perf_counter()
    steps = 7 if picture else 6
    tell = progress or (lambda done, total, what: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = {
        "plan": out / f"{prefix}plan.json",
        "curve": out / f"{prefix}path.mrk.json",
        "segments": out / f"{prefix}coverage.seg.nrrd",
        "segments_planning_grid": out / f"{prefix}coverage_planning_grid.seg.nrrd",
        "csv": out / f"{prefix}waypoints.csv",
        "vtp": out / f"{prefix}path.vtp",
    }
    painter = None
    if picture:  # drawn beside the other files by a child process: the slowest file costs no wait
        from .render import Painter

        files["picture"] = out / f"{prefix}path.png"
        painter = Painter()
        painter.draw(files["picture"], [result])
    try:
        _write_the_rest(result, files, tube_at, tell, steps)
        if painter is not None:
            tell(5, steps, "picture")
            painter.wait()
    finally:
        if painter is not None:
            painter.cancel()
    tell(steps - 1, steps, "plan.json")
    doc = plan_document(result)
    doc.timing["outputs_s"] = time.perf_counter() - t0
    doc.timing["total_s"] = result.metrics.get("planning_time_s", 0.0) + doc.timing["outputs_s"]
    doc.write(files["plan"])
    result.timing.update(outputs_s=doc.timing["outputs_s"], total_s=doc.timing["total_s"])
    tell(steps, steps, "done")
    return files


def _write_the_rest(result: PlanResult, files: dict[str, Path], tube_at: list[int] | None,
                    tell: Callable[[int, int, str], None], steps: int) -> None:
    ws = result.prepared.workspace
    p = result.plan
    tell(0, steps, "markups curve")
    labels = [f"{k}-{i}" for i, k in enumerate(p.kind)]
    write_markups(files["curve"], "Curve", p.tip_ras if len(p) else np.zeros((0, 3)), labels,
                  f"VCPP {result.plan.params.planner} path")
    tell(1, steps, "coverage segments (planning grid)")
    segments = coverage_segments(result)
    write_segmentation(files["segments_planning_grid"], ws.hematoma.ijk_to_ras, segments)
    tell(2, steps, "coverage segments (the input's own grid)")
    back = on_source_grid(result, segments)
    if back is None:  # a mesh input has no grid of its own
        write_segmentation(files["segments"], ws.hematoma.ijk_to_ras, segments)
    else:
        write_segmentation(files["segments"], back[0], back[1])
    tell(3, steps, "waypoints CSV")
    write_text(files["csv"], waypoints_csv(result))
    tell(4, steps, "VTK polydata")
    lines, names = [], []
    if len(p):
        lines.append(transform_points(ws.robot_to_ras, tip_path(ws, p.q, 0.5)))
        names.append("tip path")
        for i in (tube_at if tube_at is not None else [0, len(p) - 1]):
            if not -len(p) <= i < len(p):
                raise VCPPError(f"«tube_at» {i}: the plan has waypoints 0..{len(p) - 1}")
            lines.append(tube_polydata_points(ws.robot, ws.robot_to_ras, p.q[i]))
            names.append(f"tube at waypoint {i % len(p)}")
    write_vtp(files["vtp"], lines, names)
