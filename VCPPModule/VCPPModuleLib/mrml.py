"""MRML <-> VCPP Logic conversions, importable without Qt (tested on slicer-core in CI).

Everything the Slicer module shows or reads passes through here: a segment
becomes a :class:`vcpp.volume.grid.LabelImage` in ``[i, j, k]`` order with its
IJK->RAS matrix (Slicer's arrays are ``[k, j, i]``); a markups line becomes
entry and target points; a plan becomes a markups curve, segments, a tube
model and a table; a comparison becomes segments. Nodes are reused by name,
so planning again does not duplicate them.
"""

from __future__ import annotations

import numpy as np

from vcpp.errors import VCPPError
from vcpp.plan.document import PlanDocument
from vcpp.volume.grid import LabelImage, resample_isotropic, select_component
from vcpp.volume.io import LoadedVolume, Structure


def _slicer():
    import slicer  # Slicer's own Python, or the slicer-core package

    return slicer


def _np_from_vtk_matrix(m) -> np.ndarray:
    return np.array([[m.GetElement(r, c) for c in range(4)] for r in range(4)])


def vtk_matrix(a: np.ndarray):
    from vtkmodules.vtkCommonMath import vtkMatrix4x4

    m = vtkMatrix4x4()
    for r in range(4):
        for c in range(4):
            m.SetElement(r, c, float(a[r][c]))
    return m


def node_to_world(node) -> np.ndarray:
    """The 4x4 matrix from a node's local coordinates to world RAS (its parent transforms, linear only)."""
    tnode = node.GetParentTransformNode() if node is not None else None
    if tnode is None:
        return np.eye(4)
    if not tnode.IsTransformToWorldLinear():
        raise VCPPError(f"'{node.GetName()}' is under a non-linear transform: harden it first (Transforms module)")
    from vtkmodules.vtkCommonMath import vtkMatrix4x4

    m = vtkMatrix4x4()
    tnode.GetMatrixTransformToWorld(m)
    return _np_from_vtk_matrix(m)


# ----------------------------------------------------------- segments in ---
def segment_label_image(segmentation_node, segment_id: str) -> LabelImage:
    """A segment's binary labelmap as a LabelImage: ``data[i, j, k]`` and IJK->RAS (world)."""
    slicer = _slicer()
    if segmentation_node is None:
        raise VCPPError("no segmentation selected")
    seg = segmentation_node.GetSegmentation()
    if not segment_id or seg.GetSegment(segment_id) is None:
        names = [seg.GetNthSegment(i).GetName() for i in range(seg.GetNumberOfSegments())]
        raise VCPPError(f"segment '{segment_id}' is not in '{segmentation_node.GetName()}'; it has: {', '.join(names) or 'none'}")
    image = slicer.vtkOrientedImageData()
    segmentation_node.GetBinaryLabelmapRepresentation(segment_id, image)
    ext = image.GetExtent()
    dims = [ext[1] - ext[0] + 1, ext[3] - ext[2] + 1, ext[5] - ext[4] + 1]
    if min(dims) <= 0:
        raise VCPPError(f"segment '{seg.GetSegment(segment_id).GetName()}' is empty: paint it first")
    from vtkmodules.util.numpy_support import vtk_to_numpy
    from vtkmodules.vtkCommonMath import vtkMatrix4x4

    kji = vtk_to_numpy(image.GetPointData().GetScalars()).reshape(dims[2], dims[1], dims[0])
    data = np.ascontiguousarray(np.transpose(kji, (2, 1, 0)) > 0).astype(np.uint8)
    m = vtkMatrix4x4()
    image.GetImageToWorldMatrix(m)
    ijk_to_ras = _np_from_vtk_matrix(m)
    # index 0 of our array is the extent's first voxel
    ijk_to_ras[:3, 3] = ijk_to_ras[:3, :3] @ np.array(ext[0::2], float) + ijk_to_ras[:3, 3]
    return LabelImage(data, node_to_world(segmentation_node) @ ijk_to_ras)


def segment_to_hematoma(segmentation_node, segment_id: str, voxel_size: float = 1.0,
                        component: str | int = "largest") -> LoadedVolume:
    """The planner's input from a segment, as :func:`vcpp.volume.io.load_hematoma` gives it from a file."""
    image = segment_label_image(segmentation_node, segment_id)
    source_ml = float(image.data.sum() * abs(np.linalg.det(image.ijk_to_ras[:3, :3])) / 1000)
    whole = resample_isotropic(image, 1, voxel_size)
    grid, warnings = select_component(whole, component)
    name = segmentation_node.GetSegmentation().GetSegment(segment_id).GetName()
    return LoadedVolume(grid, source_ml, {"node": segmentation_node.GetName(), "segment": name}, warnings,
                        (image.ijk_to_ras, tuple(image.data.shape)), None if grid is whole else whole)


def segment_structure(segmentation_node, segment_id: str) -> Structure:
    """A segment as the comparison and the re-planner read a file (:func:`vcpp.volume.io.read_structure`),
    in memory: no temporary file."""
    image = segment_label_image(segmentation_node, segment_id)
    source_ml = float(image.data.sum() * abs(np.linalg.det(image.ijk_to_ras[:3, :3])) / 1000)
    name = segmentation_node.GetSegmentation().GetSegment(segment_id).GetName()
    return Structure("labelmap", image, source_ml, {"file": f"{segmentation_node.GetName()}/{name}", "segment": name})


def line_points(line_node) -> tuple[np.ndarray, np.ndarray]:
    """(entry, target) in world RAS from a markups line (or any markup with two points)."""
    if line_node is None or line_node.GetNumberOfControlPoints() != 2:
        n = 0 if line_node is None else line_node.GetNumberOfControlPoints()
        raise VCPPError(f"the trajectory needs a markups line with 2 points (entry, target); it has {n}")
    pts = []
    for i in range(2):
        p = [0.0, 0.0, 0.0]
        line_node.GetNthControlPointPositionWorld(i, p)
        pts.append(np.array(p))
    return pts[0], pts[1]


def set_line_points(line_node, entry_ras, target_ras) -> None:
    """Put entry and target (world RAS mm) as the two control points of a markups line."""
    if line_node is None:
        raise VCPPError("no trajectory line selected: choose or create a markups line first")
    line_node.RemoveAllControlPoints()
    line_node.AddControlPointWorld(*[float(v) for v in entry_ras], "Entry")
    line_node.AddControlPointWorld(*[float(v) for v in target_ras], "Target")


# ------------------------------------------------------------- nodes out ---
def get_or_add(scene, cls_name: str, name: str):
    """The node of class ``cls_name`` named ``name``, created if there is none (no duplicates on re-plan)."""
    nodes = scene.GetNodesByClassByName(cls_name, name)
    if nodes.GetNumberOfItems():
        return nodes.GetItemAsObject(0)
    node = scene.AddNewNodeByClass(cls_name, name)
    return node


def set_segment(segmentation_node, name: str, mask: np.ndarray, ijk_to_ras: np.ndarray, color=(1.0, 0.5, 0.0)) -> str:
    """Put a boolean ``[i, j, k]`` mask (IJK->RAS given) into the segment ``name``, replacing its content."""
    slicer = _slicer()
    from vtkmodules.util.numpy_support import numpy_to_vtk

    image = slicer.vtkOrientedImageData()
    ni, nj, nk = mask.shape
    image.SetDimensions(ni, nj, nk)
    spacing = np.linalg.norm(ijk_to_ras[:3, :3], axis=0)
    image.SetSpacing(*spacing)
    image.SetOrigin(*ijk_to_ras[:3, 3])
    image.SetDirectionMatrix(vtk_matrix(np.vstack([np.hstack([ijk_to_ras[:3, :3] / spacing, [[0], [0], [0]]]),
                                                    [0, 0, 0, 1]])))
    kji = np.ascontiguousarray(np.transpose(mask.astype(np.uint8), (2, 1, 0)))
    image.GetPointData().SetScalars(numpy_to_vtk(kji.ravel(), deep=True))
    seg = segmentation_node.GetSegmentation()
    sid = seg.GetSegmentIdBySegmentName(name)
    if not sid:
        sid = seg.AddEmptySegment(name, name, list(color))
    seg.GetSegment(sid).SetColor(*color)
    slicer.vtkSlicerSegmentationsModuleLogic.SetBinaryLabelmapToSegment(
        image, segmentation_node, sid, slicer.vtkSlicerSegmentationsModuleLogic.MODE_REPLACE)
    return sid


def set_curve(curve_node, points_ras: np.ndarray) -> None:
    """The control points of a markups curve (world RAS), replacing the old ones: a linear, locked
    curve without point labels or selection (a plan has thousands of points; none is to be edited)."""
    from vtkmodules.util.numpy_support import numpy_to_vtk
    from vtkmodules.vtkCommonCore import vtkPoints

    pts = vtkPoints()
    pts.SetData(numpy_to_vtk(np.ascontiguousarray(np.asarray(points_ras, float).reshape(-1, 3)), deep=True))
    was = curve_node.StartModify()
    curve_node.SetCurveTypeToLinear()
    curve_node.SetControlPointPositionsWorld(pts)
    for i in range(curve_node.GetNumberOfControlPoints()):
        curve_node.SetNthControlPointSelected(i, False)
    curve_node.SetLocked(True)
    curve_node.EndModify(was)
    if curve_node.GetDisplayNode() is None:
        curve_node.CreateDefaultDisplayNodes()
    curve_node.GetDisplayNode().SetPointLabelsVisibility(False)


def set_table(table_node, rows: list[tuple[str, str]]) -> None:
    """A two-column (metric, value) table node."""
    from vtkmodules.vtkCommonCore import vtkStringArray
    from vtkmodules.vtkCommonDataModel import vtkTable

    t = vtkTable()
    names, values = vtkStringArray(), vtkStringArray()
    names.SetName("metric")
    values.SetName("value")
    for k, v in rows:
        names.InsertNextValue(str(k))
        values.InsertNextValue(str(v))
    t.AddColumn(names)
    t.AddColumn(values)
    table_node.SetAndObserveTable(t)


#: the drawn radii (mm) of the outer (straight) and inner (curved) tube: a picture, not the robot's
OUTER_TUBE_RADIUS_MM, INNER_TUBE_RADIUS_MM = 1.2, 0.8


def _polyline_tube(points: np.ndarray, radius_mm: float):
    from vtkmodules.vtkCommonCore import vtkPoints
    from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData, vtkPolyLine
    from vtkmodules.vtkFiltersCore import vtkTubeFilter

    pts = vtkPoints()
    line = vtkPolyLine()
    line.GetPointIds().SetNumberOfIds(len(points))
    for i, x in enumerate(points):
        pts.InsertNextPoint(*x)
        line.GetPointIds().SetId(i, i)
    cells = vtkCellArray()
    cells.InsertNextCell(line)
    poly = vtkPolyData()
    poly.SetPoints(pts)
    poly.SetLines(cells)
    tube = vtkTubeFilter()
    tube.SetInputData(poly)
    tube.SetRadius(radius_mm)
    tube.SetNumberOfSides(12)
    tube.Update()
    return tube.GetOutput()


def tube_polydata(robot, robot_to_ras: np.ndarray, q: np.ndarray):
    """Both tubes of the robot at ``q`` as tube surfaces (VTK polydata, RAS mm) along the reference
    kinematics: the outer tube on the insertion axis up to its tip, the inner tube's exposed curve from
    there to the robot's tip (``robot.backbone``, the same backbone every check uses)."""
    from vtkmodules.vtkFiltersCore import vtkAppendPolyData

    from vcpp.robot.entry import transform_points

    q = np.asarray(q, float)
    l1, l2 = robot.lengths(q)
    outer = transform_points(robot_to_ras, np.array([[0.0, 0.0, 0.0], [0.0, 0.0, max(float(l1), 1e-3)]]))
    inner = transform_points(robot_to_ras, robot.curve(q, max(2, int(np.ceil(float(l2) / 0.5)) + 1))[0])
    append = vtkAppendPolyData()
    append.AddInputData(_polyline_tube(outer, OUTER_TUBE_RADIUS_MM))
    if float(l2) > 1e-6:
        append.AddInputData(_polyline_tube(inner, INNER_TUBE_RADIUS_MM))
    append.Update()
    return append.GetOutput()


def store_plan(text_node, doc: PlanDocument) -> None:
    """Keep the plan document (``plan.json`` text) in the scene, in a text node."""
    text_node.SetText(doc.dumps())


#: text node ID -> (its modification time, the document read from it): the live robot view (every poll)
#: and the waypoint slider (every step) read the plan again and again; a plan of 20 000 waypoints is
#: megabytes of JSON
_READ_PLANS: dict[str, tuple[int, PlanDocument]] = {}


def stored_plan(text_node) -> PlanDocument:
    """The plan document kept in a text node by :func:`store_plan`, validated (read once per change
    of the node; the document returned is shared: do not modify it)."""
    import json

    if text_node is None or not text_node.GetText():
        raise VCPPError("there is no plan in the scene yet: plan first")
    key, mtime = text_node.GetID() or text_node.GetName(), text_node.GetMTime()
    known = _READ_PLANS.get(key)
    if known is not None and known[0] == mtime:
        return known[1]
    try:
        raw = json.loads(text_node.GetText())
    except ValueError as exc:
        raise VCPPError(f"the plan kept in '{text_node.GetName()}' is damaged ({exc}): plan again") from None
    doc = PlanDocument.from_dict(raw, text_node.GetName())
    _READ_PLANS[key] = (mtime, doc)
    return doc


def show_plan(scene, result, waypoint: int = -1, prefix: str = "VCPP") -> dict:
    """Curve, coverage segments, tube model, metrics table and the plan document (a text node) of a
    :class:`vcpp.planning.pipeline.PlanResult`; nodes are named by the planner and reused."""
    from vcpp.outputs.files import coverage_segments, plan_document

    ws = result.prepared.workspace
    prefix = f"{prefix} {result.plan.params.planner}"
    curve = get_or_add(scene, "vtkMRMLMarkupsCurveNode", f"{prefix} path")
    set_curve(curve, result.plan.tip_ras)
    seg_node = get_or_add(scene, "vtkMRMLSegmentationNode", f"{prefix} coverage")
    for s in coverage_segments(result):
        set_segment(seg_node, s.name, s.mask, ws.hematoma.ijk_to_ras, s.color)
    model = get_or_add(scene, "vtkMRMLModelNode", f"{prefix} tube")
    if len(result.plan):
        model.SetAndObservePolyData(tube_polydata(ws.robot, ws.robot_to_ras, result.plan.q[waypoint]))
    table = get_or_add(scene, "vtkMRMLTableNode", f"{prefix} metrics")
    from vcpp.measures import MEASURES

    # every measure of the one table, as the command line shows them (label, then the value with its unit)
    set_table(table, [(heading, values[0]) for heading, values in
                      table_rows_all(result.metrics, [m.key for m in MEASURES])])
    plan_node = get_or_add(scene, "vtkMRMLTextNode", f"{prefix} plan")
    store_plan(plan_node, plan_document(result))
    return {"curve": curve, "segmentation": seg_node, "model": model, "table": table, "plan": plan_node}


def table_rows_all(metrics: dict, keys: list[str]) -> list[tuple[str, list[str]]]:
    from vcpp.measures import table_rows

    return table_rows([metrics], keys)


def show_comparison(scene, comparison, name: str = "VCPP comparison"):
    """The comparison's segments in one segmentation node (reused on the next comparison)."""
    node = get_or_add(scene, "vtkMRMLSegmentationNode", name)
    for s in comparison.segments():
        set_segment(node, s.name, s.mask, comparison.grid.ijk_to_ras, s.color)
    return node
