"""VCPP: the 3D Slicer scripted module (GUI and the MRML side of the logic).

The method lives in the ``vcpp`` package (``Logic/vcpp``, importable without
Slicer); MRML <-> Logic conversions live in ``vcpp_mrml`` (tested on
slicer-core). This file holds only the module description, the parameter
node, the widget wiring and the self-test.
"""


import os
import queue
import sys
from typing import Annotated

import qt
import slicer
from slicer.parameterNodeWrapper import Choice, WithinRange, parameterNodeWrapper
from slicer.ScriptedLoadableModule import (ScriptedLoadableModule, ScriptedLoadableModuleLogic,
                                           ScriptedLoadableModuleTest, ScriptedLoadableModuleWidget)
from slicer.util import VTKObservationMixin

HERE = os.path.dirname(os.path.abspath(__file__))
# run from the source tree: the Logic package and the resources are beside this folder;
# in the built extension they are installed next to this file
if os.path.isdir(os.path.join(HERE, "..", "Logic", "vcpp")) and not os.path.isdir(os.path.join(HERE, "vcpp")):
    sys.path.insert(0, os.path.normpath(os.path.join(HERE, "..", "Logic")))
if HERE not in sys.path:
    sys.path.insert(0, HERE)


def resource(relative: str) -> str:
    """A file of Resources/, installed beside the module or in the source tree's top level."""
    for base in (os.path.join(HERE, "Resources"), os.path.join(HERE, "..", "Resources")):
        path = os.path.normpath(os.path.join(base, relative))
        if os.path.exists(path):
            return path
    raise FileNotFoundError(f"VCPP resource {relative} not found next to {HERE}")


PYTHON_DEPENDENCIES = {"nrrd": "pynrrd", "nibabel": "nibabel", "trimesh": "trimesh", "numba": "numba",
                       "matplotlib": "matplotlib"}


def ensure_dependencies(ask: bool = True) -> bool:
    """Install the Python packages Slicer lacks, with the user's consent."""
    import importlib.util

    missing = [pkg for mod, pkg in PYTHON_DEPENDENCIES.items() if importlib.util.find_spec(mod) is None]
    if not missing:
        return True
    if ask and not slicer.util.confirmOkCancelDisplay(
            f"VCPP needs these Python packages: {', '.join(missing)}. Install them now (from PyPI)?"):
        return False
    slicer.util.pip_install(" ".join(missing))
    return True


class VCPPModule(ScriptedLoadableModule):
    def __init__(self, parent):
        ScriptedLoadableModule.__init__(self, parent)
        parent.title = "VCPP"
        parent.categories = ["IGT"]
        parent.dependencies = ["Segmentations", "Markups"]
        parent.contributors = ["VCPP developers"]
        icon = os.path.join(HERE, "Resources", "Icons", "VCPPModule.png")
        if os.path.exists(icon):
            parent.icon = qt.QIcon(icon)
        parent.helpText = (
            "3-D volume coverage path planning for robot-assisted intracerebral hemorrhage evacuation with a "
            "two-tube concentric-tube aspiration robot: choose the hematoma segment and the trajectory, compare "
            "tubes, plan (VCPP or layer-by-layer), send the plan to the robot over OpenIGTLink, and after a new CT "
            "compare pre- and post-operative volumes and re-plan the residual. See the README of the extension.")
        parent.acknowledgementText = (
            "Implements the 3-D volume coverage path planning (VCPP) algorithm for robotic intracerebral "
            "hemorrhage evacuation published in IEEE Robotics and Automation Letters, and the layer-by-layer "
            "planning approach of Godage et al. it is compared with. The robot protocol follows the BRP "
            "robot protocol of Tokuda et al. (OpenIGTLink).")


@parameterNodeWrapper
class VCPPParameterNode:
    segmentation: slicer.vtkMRMLSegmentationNode
    trajectory: slicer.vtkMRMLMarkupsLineNode
    postSegmentation: slicer.vtkMRMLSegmentationNode
    tube: Annotated[str, Choice(["r17", "r19", "r21", "r23", "paper-physical", "custom"])] = "r17"
    radius: Annotated[float, WithinRange(5.0, 60.0)] = 17.0
    margin: Annotated[float, WithinRange(0.0, 20.0)] = 5.0
    voxelSize: Annotated[float, WithinRange(0.25, 4.0)] = 1.0
    planner: Annotated[str, Choice(["vcpp", "layered"])] = "vcpp"
    weightBeta1: Annotated[float, WithinRange(0.0, 1.0)] = 0.7
    weightBeta2: Annotated[float, WithinRange(0.0, 1.0)] = 0.15
    weightAlpha: Annotated[float, WithinRange(0.0, 1.0)] = 0.15
    seed: int = 0
    host: str = "127.0.0.1"
    port: Annotated[int, WithinRange(1, 65535)] = 18944


class VCPPModuleWidget(ScriptedLoadableModuleWidget, VTKObservationMixin):
    def __init__(self, parent=None) -> None:
        ScriptedLoadableModuleWidget.__init__(self, parent)
        VTKObservationMixin.__init__(self)
        self.logic = None
        self._parameterNode = None
        self._execution = None
        self._timer = qt.QTimer()
        self._timer.setInterval(100)
        self._timer.timeout.connect(self.onPoll)

    def setup(self) -> None:
        ScriptedLoadableModuleWidget.setup(self)
        ensure_dependencies()
        uiWidget = slicer.util.loadUI(resource("UI/VCPPModule.ui"))
        self.layout.addWidget(uiWidget)
        self.ui = slicer.util.childWidgetVariables(uiWidget)
        uiWidget.setMRMLScene(slicer.mrmlScene)
        self.logic = VCPPModuleLogic()
        # the segment selectors follow the (parameter-bound) segmentation selectors
        self.ui.segmentationSelector.connect("currentNodeChanged(vtkMRMLNode*)", self.ui.segmentSelector.setCurrentNode)
        self.ui.postSegmentationSelector.connect("currentNodeChanged(vtkMRMLNode*)",
                                                 self.ui.postSegmentSelector.setCurrentNode)
        self.ui.surveyButton.connect("clicked(bool)", self.onSurvey)
        self.ui.planButton.connect("clicked(bool)", self.onPlan)
        self.ui.executeButton.connect("clicked(bool)", self.onExecute)
        self.ui.stopButton.connect("clicked(bool)", self.onStop)
        self.ui.compareButton.connect("clicked(bool)", self.onCompare)
        self.ui.replanButton.connect("clicked(bool)", self.onReplan)
        self.ui.waypointSlider.connect("valueChanged(int)", self.onWaypoint)
        self.addObserver(slicer.mrmlScene, slicer.mrmlScene.StartCloseEvent, self.onSceneStartClose)
        self.initializeParameterNode()

    def cleanup(self) -> None:
        self.onStop()
        self.removeObservers()

    def onSceneStartClose(self, caller, event) -> None:
        self.onStop()
        self.setParameterNode(None)

    def initializeParameterNode(self) -> None:
        self.setParameterNode(self.logic.getParameterNode())

    def setParameterNode(self, node) -> None:
        if self._parameterNode:
            self._parameterNode.disconnectGui(self._parameterNodeGuiTag)
        self._parameterNode = node
        if node:
            self._parameterNodeGuiTag = node.connectGui(self.ui)

    # ------------------------------------------------------------ actions --
    def _segment_id(self) -> str:
        return self.ui.segmentSelector.currentSegmentID()

    def _run(self, what, fn):
        try:
            with slicer.util.tryWithErrorDisplay(f"VCPP could not {what}.", waitCursor=True):
                return fn()
        except Exception:  # tryWithErrorDisplay has shown it
            return None

    def onSurvey(self) -> None:
        rows = self._run("compare the tubes", lambda: self.logic.surveyTubes(self._parameterNode, self._segment_id()))
        if rows:
            t = self.ui.tubeTable
            t.setRowCount(len(rows))
            for r, row in enumerate(rows):
                for c, text in enumerate((row["tube"], f"{100 * row['reachable_fraction']:.1f} %",
                                          f"{100 * row['coverage']:.1f} %", f"{row['dist_r3']:.0f}")):
                    t.setItem(r, c, qt.QTableWidgetItem(text))

    def onPlan(self) -> None:
        res = self._run("plan", lambda: self.logic.plan(self._parameterNode, self._segment_id()))
        if res:
            self.ui.waypointSlider.maximum = max(0, len(res.plan) - 1)
            self.ui.statusLabel.text = (f"coverage {100 * res.metrics['coverage']:.1f} %, {res.metrics['visits']} visits, "
                                        f"distQ {res.metrics['dist_q']:.0f}, planned in {res.metrics['planning_time_s']:.2f} s")

    def onWaypoint(self, index: int) -> None:
        if self.logic.lastResult is not None:
            self.logic.showTubeAt(index)

    def onExecute(self) -> None:
        ex = self._run("start the execution", lambda: self.logic.startExecution(self._parameterNode))
        if ex:
            self._execution = ex
            self.ui.progressBar.value = 0
            self._timer.start()

    def onPoll(self) -> None:
        """Drain the execution's feedback queue (the GUI thread never waits on the network)."""
        if self._execution is None:
            self._timer.stop()
            return
        while True:
            try:
                ev = self._execution.events.get_nowait()
            except queue.Empty:
                break
            if ev.total:
                self.ui.progressBar.maximum = ev.total
                self.ui.progressBar.value = ev.reached
            self.ui.statusLabel.text = f"{ev.kind}: {ev.message or f'{ev.reached}/{ev.total} waypoints'}"
            if ev.q is not None:
                self.logic.showRobotAt(ev.q)
            if ev.kind in ("done", "stopped", "failed"):
                self._execution = None
                self._timer.stop()
                break

    def onStop(self) -> None:
        if self._execution is not None:
            self._execution.stop()

    def onCompare(self) -> None:
        rep = self._run("compare the segmentations", lambda: self.logic.compare(self._parameterNode, self._segment_id(),
                                                                               self.ui.postSegmentSelector.currentSegmentID()))
        if rep:
            self.ui.statusLabel.text = (f"removed {rep['removed_ml']:.1f} ml ({100 * rep['achieved_coverage']:.0f} %), "
                                        f"residual {rep['residual_ml']:.1f} ml")

    def onReplan(self) -> None:
        rr = self._run("re-plan", lambda: self.logic.replan(self._parameterNode, self.ui.postSegmentSelector.currentSegmentID()))
        if rr:
            self.ui.statusLabel.text = rr.message


class VCPPModuleLogic(ScriptedLoadableModuleLogic):
    """Converts MRML to the vcpp package's types and back; no planning logic of its own."""

    def __init__(self) -> None:
        ScriptedLoadableModuleLogic.__init__(self)
        self.lastResult = None
        self.lastPlanPath = None

    def getParameterNode(self):
        return VCPPParameterNode(super().getParameterNode())

    def _request(self, p, hematoma=None):
        import vcpp_mrml as mm
        from vcpp.planning.pipeline import PlanRequest
        from vcpp.plan.document import PlannerParams
        from vcpp.robot.kinematics import robot_by_name, robot_with_radius

        entry, target = mm.line_points(p.trajectory)
        robot = robot_with_radius(p.radius) if p.tube == "custom" else robot_by_name(p.tube)
        params = PlannerParams(planner=p.planner, weights=(p.weightBeta1, p.weightBeta2, p.weightAlpha), seed=p.seed)
        return PlanRequest(input=p.segmentation.GetName() if p.segmentation else "", entry_ras=tuple(entry),
                           target_ras=tuple(target), robot=robot, voxel_size=p.voxelSize, margin_mm=p.margin,
                           params=params)

    def _hematoma(self, p, segment_id):
        import vcpp_mrml as mm

        return mm.segment_to_hematoma(p.segmentation, segment_id, p.voxelSize)

    def plan(self, p, segment_id):
        from vcpp.planning.pipeline import plan_prepared, prepare
        from vcpp.outputs.files import write_outputs
        import vcpp_mrml as mm

        request = self._request(p)
        result = plan_prepared(request, prepare(request, hematoma=self._hematoma(p, segment_id)))
        mm.show_plan(slicer.mrmlScene, result)
        folder = os.path.join(slicer.app.temporaryPath, "VCPP")
        os.makedirs(folder, exist_ok=True)
        self.lastPlanPath = str(write_outputs(result, folder, picture=False)["plan"])
        self.lastResult = result
        return result

    def surveyTubes(self, p, segment_id):
        """Reachability, coverage and tip path per tube of the set (vcpp.study.select_tube)."""
        from vcpp.robot.kinematics import SIMULATION_SET
        from vcpp.study import select_tube

        rows, best = select_tube(self._request(p), list(SIMULATION_SET) + ["paper-physical"],
                                 hematoma=self._hematoma(p, segment_id))
        for r in rows:
            r["recommended"] = r["tube"] == best["tube"]
        return rows

    def showTubeAt(self, index: int) -> None:
        import vcpp_mrml as mm

        ws = self.lastResult.prepared.workspace
        model = mm.get_or_add(slicer.mrmlScene, "vtkMRMLModelNode", "VCPP tube")
        model.SetAndObservePolyData(mm.tube_polydata(ws.robot, ws.robot_to_ras, self.lastResult.plan.q[index]))

    def showRobotAt(self, q) -> None:
        import numpy as np

        import vcpp_mrml as mm

        if self.lastResult is None:
            return
        ws = self.lastResult.prepared.workspace
        model = mm.get_or_add(slicer.mrmlScene, "vtkMRMLModelNode", "VCPP robot (current)")
        model.SetAndObservePolyData(mm.tube_polydata(ws.robot, ws.robot_to_ras, np.asarray(q)))

    def startExecution(self, p):
        from vcpp.link.execution import PlanExecution

        if not self.lastPlanPath:
            raise ValueError("plan first")
        journal = os.path.join(slicer.app.temporaryPath, "VCPP", "journal.jsonl")
        resume = os.path.exists(journal) and slicer.util.confirmYesNoDisplay("Resume the interrupted execution?")
        if os.path.exists(journal) and not resume:
            os.remove(journal)
        return PlanExecution(self.lastPlanPath, p.host, p.port, journal=journal, resume=resume).start()

    def _segment_file(self, segmentation_node, segment_id, name: str) -> str:
        """A segment as a .seg.nrrd the Logic reads (through our writer: the segment's own geometry)."""
        import vcpp_mrml as mm
        from vcpp.volume.io import SegmentOut, write_segmentation

        image = mm.segment_label_image(segmentation_node, segment_id)
        path = os.path.join(slicer.app.temporaryPath, "VCPP", f"{name}.seg.nrrd")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        write_segmentation(path, image.ijk_to_ras, [SegmentOut("Hematoma", image.data > 0)])
        return path

    def compare(self, p, segment_id, post_segment_id):
        import json

        import vcpp_mrml as mm
        from vcpp.postop.comparison import compare

        if self.lastPlanPath is None:
            raise ValueError("plan first: the comparison is on the plan's grid")
        doc = json.load(open(self.lastPlanPath))
        pre_path = doc["inputs"]["input"]
        if not os.path.exists(pre_path):
            pre_path = self._segment_file(p.segmentation, segment_id, "pre")
            doc = None
        cmp = compare(pre_path, self._segment_file(p.postSegmentation, post_segment_id, "post"), doc)
        mm.show_comparison(slicer.mrmlScene, cmp)
        return cmp.report()

    def replan(self, p, post_segment_id):
        import json

        import numpy as np

        import vcpp_mrml as mm
        from vcpp.postop.replan import current_q_from_journal, replan

        doc = json.load(open(self.lastPlanPath))
        journal = os.path.join(slicer.app.temporaryPath, "VCPP", "journal.jsonl")
        q = current_q_from_journal(journal, doc) if os.path.exists(journal) else np.array(doc["waypoints"][0]["q"])
        rr = replan(doc, self._segment_file(p.postSegmentation, post_segment_id, "post"), q)
        if rr.status == "planned":
            mm.show_plan(slicer.mrmlScene, rr.result, prefix="VCPP re-plan")
        return rr


class VCPPModuleTest(ScriptedLoadableModuleTest):
    """Runs on a shipped phantom, no downloads: plan, show, simulate a post-op scan, compare, re-plan."""

    def setUp(self):
        slicer.mrmlScene.Clear()

    def runTest(self):
        self.setUp()
        self.test_plan_compare_replan()

    def test_plan_compare_replan(self):
        import numpy as np

        from vcpp.postop.aspiration import aspirate, tip_path_ras, write_scan
        from vcpp.volume.markups import read_trajectory

        phantoms = resource("Phantoms")
        seg = slicer.util.loadSegmentation(os.path.join(phantoms, "case7.seg.nrrd"))
        entry, target = read_trajectory(os.path.join(phantoms, "case7.trajectory.mrk.json"))
        line = slicer.mrmlScene.AddNewNodeByClass("vtkMRMLMarkupsLineNode", "Trajectory")
        line.AddControlPoint(*entry)
        line.AddControlPoint(*target)
        logic = VCPPModuleLogic()
        p = logic.getParameterNode()
        p.segmentation, p.trajectory = seg, line
        sid = seg.GetSegmentation().GetSegmentIdBySegmentName("Hematoma")
        res = logic.plan(p, sid)
        self.assertGreater(res.metrics["coverage"], 0.05)
        n = slicer.mrmlScene.GetNumberOfNodes()
        logic.plan(p, sid)
        self.assertEqual(slicer.mrmlScene.GetNumberOfNodes(), n)  # no duplicated nodes
        doc_post = os.path.join(slicer.app.temporaryPath, "VCPP", "selftest_post.seg.nrrd")
        import json

        doc = json.load(open(logic.lastPlanPath))
        write_scan(doc_post, aspirate(res.prepared.workspace.hematoma, tip_path_ras(doc, len(doc["waypoints"]) // 3), 2.0))
        post = slicer.util.loadSegmentation(doc_post)
        p.postSegmentation = post
        rep = logic.compare(p, sid, post.GetSegmentation().GetNthSegmentID(0))
        self.assertGreater(rep["removed_ml"], 0.1)
        rr = logic.replan(p, post.GetSegmentation().GetNthSegmentID(0))
        self.assertIn(rr.status, ("planned", "nothing-left"))
        self.assertTrue(np.isfinite(rep["residual_ml"]))
        self.delayDisplay("VCPP self-test passed")
