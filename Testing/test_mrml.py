"""The Slicer module's MRML adapters (VCPPModuleLib.mrml) against Slicer's own libraries (slicer-core)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np
import pytest

from conftest import PHANTOMS, rotation

slicer = pytest.importorskip("slicer")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "VCPPModule"))
from VCPPModuleLib import mrml as mm  # noqa: E402

from vcpp.volume.grid import VoxelGrid  # noqa: E402
from vcpp.volume.markups import read_control_points, read_trajectory  # noqa: E402
from vcpp.volume.io import SegmentOut, load_hematoma, read_segmentation, write_segmentation  # noqa: E402


@pytest.fixture(scope="module", autouse=True)
def converters():
    f = slicer.vtkSegmentationConverterFactory.GetInstance()
    names = {f.GetConverterRules()[i].GetName() for i in range(len(f.GetConverterRules()))} if hasattr(f, "GetConverterRules") else set()
    if not names:
        f.RegisterConverterRule(slicer.vtkBinaryLabelmapToClosedSurfaceConversionRule())
        f.RegisterConverterRule(slicer.vtkClosedSurfaceToBinaryLabelmapConversionRule())


def load_with_slicer(scene, path):
    node = slicer.vtkMRMLSegmentationNode()
    scene.AddNode(node)
    storage = slicer.vtkMRMLSegmentationStorageNode()
    scene.AddNode(storage)
    storage.SetFileName(str(path))
    assert storage.ReadData(node)
    return node


def positions(mask, m):
    return np.sort(VoxelGrid(mask, m).centers_ras(), axis=0)


def test_our_seg_nrrd_through_slicers_storage_node_and_back(tmp_path):
    rng = np.random.default_rng(2)
    a = rng.random((18, 15, 7)) > 0.6
    b = rng.random((18, 15, 7)) > 0.85
    m = np.eye(4)
    m[:3, :3] = rotation(0.3, -0.2, 0.4) @ np.diag([-1.0, 1.0, 1.0]) * np.array([0.5, 0.8, 2.5])  # left-handed
    m[:3, 3] = [12, -30, 44]
    path = tmp_path / "ours.seg.nrrd"
    write_segmentation(path, m, [SegmentOut("Hematoma", a), SegmentOut("Vessel", b)], crop=True)
    scene = slicer.vtkMRMLScene()
    node = load_with_slicer(scene, path)
    seg = node.GetSegmentation()
    assert seg.GetNumberOfSegments() == 2
    ours = read_segmentation(path)
    for name, mask in (("Hematoma", a), ("Vessel", b)):
        sid = seg.GetSegmentIdBySegmentName(name)
        img = mm.segment_label_image(node, sid)
        got = positions(img.data > 0, img.ijk_to_ras)
        assert len(got) == mask.sum()
        assert np.allclose(got, positions(mask, m), atol=1e-6)  # every voxel at the same RAS position
        mine = ours.mask(ours.find(name))
        assert np.allclose(got, positions(mine, ours.ijk_to_ras), atol=1e-6)
    # Slicer writes it back; our reader finds the same voxels again
    out = tmp_path / "slicer.seg.nrrd"
    st = slicer.vtkMRMLSegmentationStorageNode()
    scene.AddNode(st)
    st.SetFileName(str(out))
    assert st.WriteData(node)
    again = read_segmentation(out)
    assert np.allclose(positions(again.mask(again.find("Vessel")), again.ijk_to_ras), positions(b, m), atol=1e-6)


def test_segment_to_hematoma_matches_the_file_reader(tmp_path):
    scene = slicer.vtkMRMLScene()
    node = load_with_slicer(scene, PHANTOMS / "case5.seg.nrrd")
    sid = node.GetSegmentation().GetSegmentIdBySegmentName("Hematoma")
    from_mrml = mm.segment_to_hematoma(node, sid)
    from_file = load_hematoma(PHANTOMS / "case5.seg.nrrd")
    assert from_mrml.grid.voxels == from_file.grid.voxels
    assert np.allclose(from_mrml.grid.ijk_to_ras, from_file.grid.ijk_to_ras, atol=1e-6)
    assert np.array_equal(from_mrml.grid.mask, from_file.grid.mask)


def test_set_segment_round_trip_and_no_duplicates():
    scene = slicer.vtkMRMLScene()
    node = mm.get_or_add(scene, "vtkMRMLSegmentationNode", "Out")
    mask = np.zeros((10, 12, 8), bool)
    mask[2:6, 3:9, 1:4] = True
    m = np.eye(4)
    m[:3, :3] = rotation(0.1, 0.2, 0.3) * 1.0
    m[:3, 3] = [5, 6, 7]
    sid = mm.set_segment(node, "Planned coverage", mask, m, (0.2, 0.6, 0.9))
    sid2 = mm.set_segment(node, "Planned coverage", mask, m, (0.2, 0.6, 0.9))
    assert sid == sid2 and node.GetSegmentation().GetNumberOfSegments() == 1
    img = mm.segment_label_image(node, sid)
    assert np.allclose(positions(img.data > 0, img.ijk_to_ras), positions(mask, m), atol=1e-6)
    assert mm.get_or_add(scene, "vtkMRMLSegmentationNode", "Out") is node


def test_line_points_are_world_coordinates():
    scene = slicer.vtkMRMLScene()
    line = scene.AddNewNodeByClass("vtkMRMLMarkupsLineNode", "Trajectory")
    line.AddControlPoint(10.0, 20.0, 30.0)
    line.AddControlPoint(0.0, 0.0, 0.0)
    e, t = mm.line_points(line)
    assert np.allclose(e, [10, 20, 30]) and np.allclose(t, [0, 0, 0])
    tr = scene.AddNewNodeByClass("vtkMRMLLinearTransformNode", "shift")
    shift = np.eye(4)
    shift[:3, 3] = [1, 2, 3]
    tr.SetMatrixTransformToParent(mm.vtk_matrix(shift))
    line.SetAndObserveTransformNodeID(tr.GetID())
    e, t = mm.line_points(line)
    assert np.allclose(e, [11, 22, 33]) and np.allclose(t, [1, 2, 3])


def test_plan_shown_in_the_scene_and_curve_through_slicers_markups_storage(tmp_path):
    from dataclasses import replace

    from vcpp.plan.document import PlanRequest
    from vcpp.planning.pipeline import plan_prepared, run_plan

    e, t = read_trajectory(PHANTOMS / "case7.trajectory.mrk.json")
    res = run_plan(PlanRequest(str(PHANTOMS / "case7.seg.nrrd"), tuple(e), tuple(t)))
    scene = slicer.vtkMRMLScene()
    nodes = mm.show_plan(scene, res)
    count = scene.GetNumberOfNodes()
    nodes2 = mm.show_plan(scene, res, waypoint=10)
    assert scene.GetNumberOfNodes() == count  # planning again reuses the nodes
    assert all(nodes[k] is nodes2[k] for k in nodes)
    curve = nodes["curve"]
    assert curve.GetNumberOfControlPoints() == len(res.plan)
    # named by the planner, a linear locked curve with no labels and nothing selected
    assert curve.GetName() == "VCPP vcpp path"
    assert curve.GetCurveTypeAsString(curve.GetCurveType()) == "linear" and curve.GetLocked()
    assert not any(curve.GetNthControlPointSelected(i) for i in range(0, len(res.plan), 97))
    assert not curve.GetDisplayNode().GetPointLabelsVisibility()
    # the plan document is kept in the scene and reads back exactly
    doc = mm.stored_plan(nodes["plan"])
    assert np.array_equal(doc.q, res.plan.q) and doc.request == res.request
    # read once per change of the node: the same document until the text changes, then the new one
    assert mm.stored_plan(nodes["plan"]) is doc
    shorter = replace(doc, kind=doc.kind[:5], q=doc.q[:5], tip_ras=doc.tip_ras[:5], voxel=doc.voxel[:5],
                      swept=None, suction=None)
    mm.store_plan(nodes["plan"], shorter)
    assert len(mm.stored_plan(nodes["plan"])) == 5
    mm.store_plan(nodes["plan"], doc)
    # a second planner gets nodes of its own
    other = plan_prepared(res.request, res.prepared, replace(res.request.params, planner="layered"))
    nodes3 = mm.show_plan(scene, other)
    assert nodes3["curve"].GetName() == "VCPP layered path" and nodes3["curve"] is not curve
    st = slicer.vtkMRMLMarkupsJsonStorageNode()
    scene.AddNode(st)
    st.SetFileName(str(tmp_path / "curve.mrk.json"))
    assert st.WriteData(curve)
    kind, pts = read_control_points(tmp_path / "curve.mrk.json")
    assert kind == "Curve" and np.allclose(pts, res.plan.tip_ras, atol=1e-4)
    seg = nodes["segmentation"].GetSegmentation()
    sid = seg.GetSegmentIdBySegmentName("Planned coverage")
    img = mm.segment_label_image(nodes["segmentation"], sid)
    assert int(img.data.sum()) == res.metrics["visits"]
    table = nodes["table"].GetTable()
    assert table.GetNumberOfRows() >= 10
    assert nodes["model"].GetPolyData().GetNumberOfPoints() > 100


def test_headless_batch_script_plans_a_folder(tmp_path):
    import shutil
    import subprocess

    cases = tmp_path / "cases"
    cases.mkdir()
    for n in (6, 7):
        shutil.copy(PHANTOMS / f"case{n}.seg.nrrd", cases)
        shutil.copy(PHANTOMS / f"case{n}.trajectory.mrk.json", cases)
    script = Path(__file__).resolve().parents[1] / "Resources" / "Scripts" / "vcpp_batch.py"
    r = subprocess.run([sys.executable, str(script), "--cases", str(cases), "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "case6: whole-clot residual" in r.stdout and "case7: whole-clot residual" in r.stdout
    assert (tmp_path / "out" / "case7" / "plan.json").exists()
    (cases / "case6.trajectory.mrk.json").unlink()  # a broken case: reported, the rest goes on, status 1
    r = subprocess.run([sys.executable, str(script), "--cases", str(cases), "--out", str(tmp_path / "out2")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 1 and "case6: FAILED" in r.stderr and "case7: whole-clot residual" in r.stdout


def test_ui_file_has_every_widget_and_parameter_the_module_uses():
    import ast
    import re
    import xml.etree.ElementTree as ET

    root = Path(__file__).resolve().parents[1]
    ui = ET.parse(root / "VCPPModule" / "Resources" / "UI" / "VCPPModule.ui")
    widgets = {w.get("name"): w.get("class") for w in ui.iter("widget")}
    bound = {}
    for w in ui.iter("widget"):
        for prop in w.findall("property"):
            if prop.get("name") == "SlicerParameterName":
                bound[w.get("name")] = prop.find("string").text
    source = (root / "VCPPModule" / "VCPPModule.py").read_text()
    used = set(re.findall(r"self\.ui\.(\w+)", source))
    assert used and used <= set(widgets), used - set(widgets)
    tree = ast.parse(source)
    cls = next(n for n in tree.body if isinstance(n, ast.ClassDef) and n.name == "VCPPParameterNode")
    params = {n.target.id for n in cls.body if isinstance(n, ast.AnnAssign)}
    assert set(bound.values()) <= params, set(bound.values()) - params
    # every parameter is shown by some widget
    assert params <= set(bound.values()), params - set(bound.values())
    # the parameter names the module reads (p.<name>) exist
    read = set(re.findall(r"\bp\.(\w+)", source))
    assert read <= params, read - params
    # CMake lists every Logic module
    cmake = (root / "VCPPModule" / "CMakeLists.txt").read_text()
    for f in (root / "Logic" / "vcpp").rglob("*.py"):
        rel = f.relative_to(root / "Logic").as_posix()
        assert re.search(rf"^\s+{re.escape(rel)}$", cmake, re.M), rel


def test_sources_parse_as_python_3_9_for_slicer_5_8():
    """Slicer 5.8 ships Python 3.9: no newer syntax anywhere in what the extension installs."""
    import ast

    root = Path(__file__).resolve().parents[1]
    files = list((root / "Logic" / "vcpp").rglob("*.py")) + list((root / "VCPPModule").rglob("*.py")) + \
        [root / "Resources" / "Scripts" / "vcpp_batch.py"]
    for f in files:
        src = f.read_text()
        ast.parse(src, filename=str(f), feature_version=(3, 9))
        # PEP 604 unions are fine in annotations only when annotations are not evaluated
        if " | " in src and f.name != "VCPPModule.py":
            assert "from __future__ import annotations" in src, f.name


def test_suggested_trajectory_from_a_segment_in_memory_sets_the_line(tmp_path):
    """What 'Suggest trajectory' does: the search on a segment of the scene, then a row sets the line."""
    from vcpp.plan.document import PlanRequest
    from vcpp.trajectory import search

    scene = slicer.vtkMRMLScene()
    node = load_with_slicer(scene, PHANTOMS / "case6.seg.nrrd")
    sid = node.GetSegmentation().GetNthSegmentID(0)
    e, t = read_trajectory(PHANTOMS / "case6.trajectory.mrk.json")
    req = PlanRequest(str(PHANTOMS / "case6.seg.nrrd"), tuple(e), tuple(t))
    from_scene = search(req, tuple(t), None, 20.0, 5, ["r17"], hematoma=mm.segment_to_hematoma(node, sid))
    from_file = search(req, tuple(t), None, 20.0, 5, ["r17"])
    assert [round(c.residual_ml, 6) for c in from_scene.candidates] == [round(c.residual_ml, 6) for c in from_file.candidates]
    line = scene.AddNode(slicer.vtkMRMLMarkupsLineNode())
    best = from_scene.best[0].row(from_scene.hematoma_ml)
    mm.set_line_points(line, [best["entry_r"], best["entry_a"], best["entry_s"]],
                       [best["target_r"], best["target_a"], best["target_s"]])
    got_e, got_t = mm.line_points(line)
    assert np.allclose(got_e, from_scene.best[0].entry_ras) and np.allclose(got_t, from_scene.best[0].target_ras)
