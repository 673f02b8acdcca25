"""The Slicer module's widget, run and clicked: the real VCPPModule.py and its real .ui in the Slicer
stand-in (Testing/slicer_standin: real Qt offscreen, the slicer-core scene), the robot a real
``vcpp controller`` process on a loopback socket.

The workflow a user clicks, on the shipped case7: load the segmentation, pick segment and trajectory
line, compare the tubes, suggest a trajectory and pick a row, plan with each planner, scrub the
waypoint slider, execute (progress, the robot moving in the scene, STOP, resume), load a post-op scan,
compare and re-plan. Every step asserts on the scene with numbers derived apart from the module (Slicer's
own labelmap of the segment, the kinematics, the controller's log, an aspiration model of the post-op
scan). The module's own self-test runs in the same stand-in. Each step's panel is grabbed into a PNG
(``VCPP_PANEL_PICTURES=docs/images`` writes the README's pictures).
"""

from __future__ import annotations

import json
import os
import re
import time
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("PySide6.QtWidgets", reason="Qt's system libraries (libEGL, libGL, libxkbcommon) are missing")
slicer = pytest.importorskip("slicer")

from conftest import PHANTOMS, Controller  # noqa: E402
from test_whole_clot import two_spheres  # noqa: E402,F401  (the fixture)

pytestmark = pytest.mark.xdist_group("slicer_module")  # one Qt application, one stand-in per worker

MODULE = Path(__file__).resolve().parents[1] / "VCPPModule" / "VCPPModule.py"


@pytest.fixture(scope="module")
def gui(tmp_path_factory):
    import slicer_standin

    si = slicer_standin.install(tmp_path_factory.mktemp("slicer-temp"))
    mod, widget, panel, descriptor = si.open_module(MODULE)
    yield si, mod, widget, panel, descriptor
    widget.cleanup()
    si.uninstall()


def pictures_dir(tmp_path: Path) -> Path:
    d = Path(os.environ.get("VCPP_PANEL_PICTURES", tmp_path))
    d.mkdir(parents=True, exist_ok=True)
    return d


def quiet(si) -> None:
    """Nothing went wrong behind the user's back: no exception in a slot, no error dialog."""
    errors = [d for d in si.dialogs if d[0] == "error"]
    assert not si.errors, si.errors
    assert not errors, errors


def click(si, button) -> None:
    from PySide6.QtCore import Qt
    from PySide6.QtTest import QTest

    QTest.mouseClick(button, Qt.MouseButton.LeftButton)
    si.process_events()


def pick(combo, text: str) -> None:
    """Choose the entry ``text`` of a node / segment combo box, as a user does from its list."""
    box = combo.combo
    items = [box.itemText(i) for i in range(box.count())]
    assert text in items, (text, items)
    box.setCurrentIndex(items.index(text))


def choose(combo, text: str) -> None:
    items = [combo.itemText(i) for i in range(combo.count)]
    combo.currentIndex = items.index(text)


def curve_points(name: str) -> np.ndarray:
    node = slicer.mrmlScene.GetFirstNodeByName(name)
    assert node is not None, name
    return slicer.util.arrayFromMarkupsControlPoints(node) if node.GetNumberOfControlPoints() else np.zeros((0, 3))


def model_points(name: str) -> np.ndarray:
    node = slicer.mrmlScene.GetFirstNodeByName(name)
    assert node is not None and node.GetPolyData() is not None, name
    return slicer.util.arrayFromModelPoints(node)


def check_robot_shown(doc, state_q=None) -> np.ndarray:
    """The tip transform is a pose the tubes reach, and the tube model is the backbone of exactly that
    configuration (by the kinematics, not the module): returns the configuration."""
    from scipy.spatial import cKDTree

    from vcpp.link.protocol import joints_of_pose
    from vcpp.robot.entry import transform_points

    tnode = slicer.mrmlScene.GetFirstNodeByName("VCPP robot tip")
    m = slicer.util.arrayFromTransformMatrix(tnode)
    q = joints_of_pose(doc.robot, m, doc.robot_to_ras, float(doc.q[0][2])) if state_q is None else state_q
    assert q is not None
    tip = transform_points(doc.robot_to_ras, doc.robot.fk(q)[None])[0]
    assert np.linalg.norm(tip - m[:3, 3]) < 1e-3  # a micrometre: IK puts a length within the wire tolerance on its limit
    backbone = transform_points(doc.robot_to_ras, doc.robot.backbone(np.asarray(q), step=0.05))
    pts = model_points("VCPP robot")
    d, _ = cKDTree(backbone).query(pts)
    assert d.max() <= 1.2 + 0.05 and d.min() >= 0.8 - 0.05  # every surface point on one of the two tubes
    near_tip, _ = cKDTree(pts).query(backbone[-1])
    assert near_tip <= (0.8 if doc.robot.lengths(q)[1] > 1e-6 else 1.2) + 0.05  # and the model reaches the tip
    return np.asarray(q)


def test_the_module_clicked_through_the_whole_workflow(gui, tmp_path):
    from vcpp.plan.document import PlanDocument
    from vcpp.postop.aspiration import aspirate, tip_path_ras, write_scan
    from vcpp.volume.markups import read_trajectory

    si, mod, w, panel, descriptor = gui
    ui = w.ui
    pics = pictures_dir(tmp_path)

    def grab(name: str) -> None:
        panel.resize(460, panel.sizeHint.height())  # the width of Slicer's module panel, all of its height
        assert panel.grab().save(str(pics / f"panel-{name}.png"))

    # the module as Slicer lists it: title, every planner in the help, the icon found
    assert descriptor.title == "VCPP" and descriptor.icon is not None
    for name in ("vcpp", "layered", "aspiration"):
        assert name + ":" in descriptor.helpText
    # the parameter node drives the widgets: defaults shown, ranges from the annotations
    p = w._parameterNode
    assert ui.marginSpinBox.value == pytest.approx(p.margin)
    assert (ui.aspirationRadiusSpinBox.minimum, ui.aspirationRadiusSpinBox.maximum) == (0.5, 10.0)
    assert [ui.plannerComboBox.itemText(i) for i in range(ui.plannerComboBox.count)] == ["vcpp", "layered", "aspiration"]
    quiet(si)
    grab("empty")

    # 1. load the segmentation and the trajectory line, pick them
    seg = slicer.util.loadSegmentation(str(PHANTOMS / "case7.seg.nrrd"))
    entry, target = read_trajectory(PHANTOMS / "case7.trajectory.mrk.json")
    line = slicer.mrmlScene.AddNewNodeByClass("vtkMRMLMarkupsLineNode", "Trajectory")
    line.AddControlPoint(*entry)
    line.AddControlPoint(*target)
    pick(ui.segmentationSelector, seg.GetName())
    pick(ui.trajectorySelector, "Trajectory")
    si.process_events()
    assert p.segmentation is seg and p.trajectory is line  # the widgets wrote the parameter node
    sid = seg.GetSegmentation().GetSegmentIdBySegmentName("Hematoma")
    assert ui.segmentSelector.currentSegmentID() == sid  # the selector followed the segmentation
    # the clot's volume by Slicer's own labelmap of the segment (not through vcpp's reader)
    labelmap = seg.GetBinaryLabelmapInternalRepresentation(sid)
    label = seg.GetSegmentation().GetSegment(sid).GetLabelValue()
    slicer_ml = float(np.count_nonzero(slicer.util.arrayFromSegmentInternalBinaryLabelmap(seg, sid) == label)) * \
        float(np.prod(labelmap.GetSpacing())) / 1000.0
    quiet(si)

    # 2. compare the tubes of the set: one row per tube, the residual a share of the clot
    click(si, ui.surveyButton)
    quiet(si)
    rows = ui.tubeTable.rowCount
    assert rows == 5
    tubes = {ui.tubeTable.item(r, 0).text() for r in range(rows)}
    assert tubes == {"r17", "r19", "r21", "r23", "paper-physical"}

    # 3. suggest a trajectory, pick the second row: the line and the tube follow it
    click(si, ui.suggestButton)
    quiet(si)
    assert ui.suggestTable.rowCount == 10
    residuals = [float(ui.suggestTable.item(r, 2).text()) for r in range(10)]
    assert residuals == sorted(residuals)  # best first
    from PySide6.QtCore import Qt
    from PySide6.QtTest import QTest

    item = ui.suggestTable.item(1, 0)
    QTest.mouseClick(ui.suggestTable.viewport(), Qt.MouseButton.LeftButton, pos=ui.suggestTable.visualItemRect(item).center())
    si.process_events()
    quiet(si)
    row = w._suggestions[1]
    e2, t2 = (np.array(line.GetNthControlPointPositionWorld(i)) for i in (0, 1))
    assert np.allclose(e2, [row["entry_r"], row["entry_a"], row["entry_s"]], atol=1e-6)
    assert np.allclose(t2, [row["target_r"], row["target_a"], row["target_s"]], atol=1e-6)
    assert p.tube == row["tube"] == ui.tubeComboBox.currentText
    angle = np.degrees(np.arccos(np.clip(np.dot(t2 - e2, target - entry) /
                                         (np.linalg.norm(t2 - e2) * np.linalg.norm(target - entry)), -1, 1)))
    assert angle == pytest.approx(float(ui.suggestTable.item(1, 1).text()), abs=0.05)  # the table says the angle
    # back to the shipped line and tube for the rest
    line.SetNthControlPointPositionWorld(0, *entry)
    line.SetNthControlPointPositionWorld(1, *target)
    choose(ui.tubeComboBox, "r17")
    si.process_events()
    assert p.tube == "r17"

    # 4. plan with each planner: the scene holds the plan, its path and a status a surgeon reads
    plans = {}
    for planner in ("vcpp", "layered", "aspiration"):
        choose(ui.plannerComboBox, planner)
        click(si, ui.planButton)
        quiet(si)
        node = slicer.mrmlScene.GetFirstNodeByName(f"VCPP {planner} plan")
        doc = PlanDocument.from_dict(json.loads(node.GetText()), planner)
        plans[planner] = doc
        assert p.plan is node and ui.planSelector.currentNode() is node
        assert doc.request.params.planner == planner
        path = curve_points(f"VCPP {planner} path")
        assert np.allclose(path, doc.tip_ras, atol=1e-4)
        assert ui.waypointSlider.maximum == len(doc) - 1
        status = ui.statusLabel.text
        total = float(re.search(r"whole clot ([\d.]+) ml", status).group(1))
        # the whole clot, as Slicer counts the segment at its own resolution, within the 1 mm resampling
        assert total == pytest.approx(slicer_ml, rel=0.02)
        assert total == pytest.approx(doc.metrics["total_ml"], abs=0.051)
        assert f"{doc.metrics['residual_ml']:.1f} ml" in status and "5 mm margin" in status
        grab(f"planned-{planner}")
    assert len(plans["vcpp"]) > len(plans["aspiration"])  # the paper's planner stops at every voxel

    # 5. scrub the waypoint slider: the tube model's tip goes to that waypoint
    doc = plans["aspiration"]
    for k in (0, len(doc) // 2, len(doc) - 1):
        ui.waypointSlider.value = k
        si.process_events()
        pts = model_points("VCPP aspiration tube")
        # the tube that ends at the tip: the inner one, or the outer where the inner is drawn in (l2 = 0)
        tip_tube = 0.8 if doc.robot.lengths(doc.q[k])[1] > 1e-6 else 1.2
        assert np.min(np.linalg.norm(pts - doc.tip_ras[k], axis=1)) <= tip_tube + 0.05
    quiet(si)

    # 6. execute against a real controller process: progress, the robot moving in the scene, STOP
    # (time scale 0.005: the plan takes its estimate / 200, some 5 s, while the loop below needs three
    # looks at the moving robot, a few tenths of a second, whatever the machine: it waits on those looks)
    ctrl = Controller(tmp_path, "--time-scale", "0.005")
    try:
        ui.portSpinBox.value = ctrl.port
        assert p.port == ctrl.port
        click(si, ui.executeButton)
        shown = []
        deadline = time.monotonic() + 60
        while (len(shown) < 3 or ui.progressBar.value < 2) and time.monotonic() < deadline:
            si.process_events(0.1)
            if slicer.mrmlScene.GetFirstNodeByName("VCPP robot tip") is not None:
                shown.append(check_robot_shown(doc))
                done = curve_points("VCPP waypoints done")
                to_come = curve_points("VCPP waypoints to come")
                assert len(done) + len(to_come) == len(doc)
        quiet(si)
        assert len(shown) >= 3 and np.ptp(np.array(shown), axis=0).max() > 0  # it moved, and we saw it move
        grab("executing")
        click(si, ui.stopButton)
        deadline = time.monotonic() + 20
        while w._execution is not None and time.monotonic() < deadline:
            si.process_events(0.05)
        assert ui.statusLabel.text.startswith("stopped"), ui.statusLabel.text
        stopped_at = ui.progressBar.value
        assert 0 < stopped_at < len(doc)
        assert len(curve_points("VCPP waypoints done")) == stopped_at  # done: the waypoints reached
        # resume: the module asks, the user says yes, the plan runs to its end from where it stopped
        si.answers.append(True)
        click(si, ui.executeButton)
        assert si.dialogs[-1][0] == "confirm" and "Resume" in si.dialogs[-1][1]
        deadline = time.monotonic() + 60
        while w._execution is not None and time.monotonic() < deadline:
            si.process_events(0.05)
        quiet(si)
        assert ui.statusLabel.text.startswith("done"), ui.statusLabel.text
        assert ui.progressBar.value == ui.progressBar.maximum == len(doc)
        reached = [e["index"] for e in ctrl.events("reached")]
        assert sorted(reached) == list(range(len(doc)))  # every waypoint once: the resume repeated none
        assert len(curve_points("VCPP waypoints done")) == len(doc)
        assert len(curve_points("VCPP waypoints to come")) == 0
        final = check_robot_shown(doc)
        # shown where the robot stopped: the last waypoint (its rotation the same turn, whichever 2 pi apart:
        # the pose gives the rotation near the plan's first)
        assert np.allclose(final[:2], doc.q[-1][:2], atol=0.05)
        assert abs(float(doc.robot.angle_difference(final[2], doc.q[-1][2]))) < 0.05
    finally:
        ctrl.close()

    # 7. the new CT: a post-op scan as if suction had cleared 2 mm around the first tenth of the tip path
    #    (a clot that did not all come out), the robot at the plan's end
    from VCPPModuleLib import mrml

    pre = mrml.segment_to_hematoma(seg, sid, p.voxelSize).clot
    post_grid = aspirate(pre, tip_path_ras(doc, len(doc) // 10), 2.0)
    expected_removed = float((pre.mask & ~post_grid.mask).sum()) * pre.voxel_size ** 3 / 1000
    post_path = tmp_path / "postop.seg.nrrd"
    write_scan(post_path, post_grid, oblique=False)
    post = slicer.util.loadSegmentation(str(post_path))
    pick(ui.postSegmentationSelector, post.GetName())
    si.process_events()
    assert ui.postSegmentSelector.currentSegmentID() == post.GetSegmentation().GetNthSegmentID(0)
    click(si, ui.compareButton)  # the comparison alone first: what New CT will say too
    quiet(si)
    compared = float(re.search(r"removed ([\d.]+) ml", ui.statusLabel.text).group(1))
    assert compared == pytest.approx(expected_removed, abs=0.05 + 0.02 * expected_removed)
    click(si, ui.newCTButton)
    quiet(si)
    status = ui.statusLabel.text
    removed = float(re.search(r"removed ([\d.]+) ml", status).group(1))
    assert removed == compared
    comparison = slicer.mrmlScene.GetFirstNodeByName("VCPP comparison")
    assert comparison is not None and comparison.GetSegmentation().GetNumberOfSegments() >= 2

    def scene_ml(name):  # a comparison segment's volume, counted in Slicer's own labelmap of it
        sid_ = comparison.GetSegmentation().GetSegmentIdBySegmentName(name)
        label_ = comparison.GetSegmentation().GetSegment(sid_).GetLabelValue()
        arr = slicer.util.arrayFromSegmentInternalBinaryLabelmap(comparison, sid_)
        spacing = comparison.GetBinaryLabelmapInternalRepresentation(sid_).GetSpacing()
        return float(np.count_nonzero(arr == label_)) * float(np.prod(spacing)) / 1000.0

    assert scene_ml("Removed") == pytest.approx(removed, abs=0.051)  # the segment is what the status says
    assert scene_ml("Removed") == pytest.approx(expected_removed, abs=0.05 + 0.02 * expected_removed)
    residual = float(re.search(r"residual ([\d.]+) ml", status).group(1))
    assert scene_ml("Remaining") == pytest.approx(residual, abs=0.051)
    replan = slicer.mrmlScene.GetFirstNodeByName(f"VCPP re-plan {doc.request.params.planner} plan")
    assert replan is not None and p.plan is replan
    redoc = PlanDocument.from_dict(json.loads(replan.GetText()), "re-plan")
    assert np.allclose(redoc.q[0], doc.q[-1], atol=1e-6)  # from where the robot is
    assert redoc.metrics["voxels"] < doc.metrics["voxels"]  # only the residual
    grab("new-ct")


def test_the_modules_self_test_passes_in_the_stand_in(gui):
    si, mod, w, panel, descriptor = gui
    slicer.selfTests["VCPPModule"]()
    assert ("delay", "VCPP self-test passed") in si.dialogs
    quiet(si)


def test_a_trajectory_set_suggested_kept_in_the_scene_and_chosen(gui, two_spheres, tmp_path):
    """Two balls one trajectory cannot both reach: the panel suggests a set of two through the one burr
    hole; each becomes a named line and a plan in the scene; the table's figures are the set file's,
    and they add up to the whole clot (a voxel is a microlitre here)."""
    from vcpp.plan.document import load_plan
    from vcpp.volume.io import SegmentOut, read_structure, write_segmentation

    si, mod, w, panel, descriptor = gui
    ui, p = w.ui, w._parameterNode
    path, entry, target, near_ras, far_ras = two_spheres
    st = read_structure(path)  # the labelmap, written as a Slicer segmentation to load it as a user would
    seg_path = tmp_path / "two_balls.seg.nrrd"
    write_segmentation(seg_path, st.data.ijk_to_ras, [SegmentOut("Hematoma", st.data.data > 0)])
    seg = slicer.util.loadSegmentation(str(seg_path))
    line = slicer.mrmlScene.AddNewNodeByClass("vtkMRMLMarkupsLineNode", "Two balls line")
    line.AddControlPoint(*entry)
    line.AddControlPoint(*target)
    pick(ui.segmentationSelector, seg.GetName())
    pick(ui.trajectorySelector, "Two balls line")
    ui.marginSpinBox.value = 2.0
    choose(ui.plannerComboBox, "aspiration")
    ui.setTrajectoriesSpinBox.value = 2
    ui.setConeSpinBox.value = 35.0
    si.process_events()
    assert (p.margin, p.setTrajectories, p.setCone) == (2.0, 2, 35.0)
    click(si, ui.suggestSetButton)
    quiet(si)
    folder = Path(w._set[0]["folder"])
    s = json.loads((folder / "plan_set.json").read_text())
    assert ui.setTable.rowCount == len(s["trajectories"]) == 2
    total = (len(near_ras) + len(far_ras)) / 1000
    assert float(re.search(r"whole clot ([\d.]+) ml", ui.statusLabel.text).group(1)) == pytest.approx(total, abs=0.051)
    for r, t in enumerate(s["trajectories"]):
        assert float(ui.setTable.item(r, 2).text()) == pytest.approx(t["added_removed_ml"], abs=0.005)
        assert float(ui.setTable.item(r, 3).text()) == pytest.approx(s["by_count"][r]["residual_ml"], abs=0.005)
        node = slicer.mrmlScene.GetFirstNodeByName(f"VCPP set trajectory {r + 1}")
        assert np.allclose(node.GetNthControlPointPositionWorld(0), t["entry_ras"], atol=1e-6)
        assert np.allclose(node.GetNthControlPointPositionWorld(1), t["target_ras"], atol=1e-6)
    # what the two add is what the set removes, and the second pass takes from the far ball
    adds = [float(ui.setTable.item(r, 2).text()) for r in range(2)]
    assert sum(adds) == pytest.approx(total - s["residual_ml"], abs=0.01)
    assert float(ui.setTable.item(1, 3).text()) < float(ui.setTable.item(0, 3).text())
    # a row chosen: its line, its plan (what Execute sends), the plan the one on disk
    from PySide6.QtCore import Qt
    from PySide6.QtTest import QTest

    item = ui.setTable.item(1, 0)
    QTest.mouseClick(ui.setTable.viewport(), Qt.MouseButton.LeftButton, pos=ui.setTable.visualItemRect(item).center())
    si.process_events()
    quiet(si)
    assert p.trajectory is slicer.mrmlScene.GetFirstNodeByName("VCPP set trajectory 2")
    assert p.plan is slicer.mrmlScene.GetFirstNodeByName("VCPP set trajectory 2 plan")
    assert ui.planSelector.currentNode() is p.plan
    stored = json.loads(p.plan.GetText())
    on_disk = load_plan(folder / s["trajectories"][1]["plan"])
    assert len(stored["waypoints"]) == len(on_disk) > 0
    panel.resize(460, panel.sizeHint.height())
    assert panel.grab().save(str(pictures_dir(tmp_path) / "panel-trajectory-set.png"))
    # another segmentation chosen: this one's set is no longer shown beside it
    pick(ui.segmentationSelector, "None")
    si.process_events()
    assert ui.setTable.rowCount == 0 and w._set == []
