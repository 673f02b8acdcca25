"""VCPP: the 3D Slicer scripted module (GUI and the MRML side of the logic).

The method lives in the ``vcpp`` package (installed beside this file in the built extension;
from a source tree, ``PythonSlicer -m pip install -e /path/to/VCPP`` once). MRML <-> Logic
conversions live in ``VCPPModuleLib.mrml`` (tested on slicer-core). This file holds only the
module description, the parameter node, the widget wiring, a thin logic and the self-test.
Resources (UI, icon) are found with ``self.resourcePath``: ``Resources/`` beside this file,
in the source tree and in the built extension alike.
"""


import os
import queue
from typing import Annotated

import qt
import slicer
from slicer.parameterNodeWrapper import Choice, WithinRange, parameterNodeWrapper
from slicer.ScriptedLoadableModule import (ScriptedLoadableModule, ScriptedLoadableModuleLogic,
                                           ScriptedLoadableModuleTest, ScriptedLoadableModuleWidget)
from slicer.util import VTKObservationMixin


#: import name -> PyPI name of what the vcpp package needs beyond Slicer's Python (numpy ships with Slicer;
#: VTK too, which is why the package's base install never asks for it); a test holds this to pyproject.toml
PYTHON_DEPENDENCIES = {"scipy": "scipy", "nrrd": "pynrrd", "nibabel": "nibabel", "trimesh": "trimesh",
                       "numba": "numba", "matplotlib": "matplotlib"}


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


try:  # the Logic package: beside this file in the extension, pip-installed for a source tree
    from vcpp import defaults
    from vcpp.planning.registry import planner_names
except ImportError as exc:  # pragma: no cover - only inside a Slicer without the package
    raise ImportError("VCPP's Logic package 'vcpp' is missing: build the extension, or from a source tree run "
                      "'PythonSlicer -m pip install -e /path/to/VCPP' once") from exc


class VCPPModule(ScriptedLoadableModule):
    def __init__(self, parent):
        ScriptedLoadableModule.__init__(self, parent)
        parent.title = "VCPP"
        parent.categories = ["IGT"]
        parent.dependencies = ["Segmentations", "Markups"]
        parent.contributors = ["VCPP developers"]
        # the icon is Resources/Icons/VCPPModule.png, which Slicer finds by the module's name
        parent.helpText = (
            "3-D volume coverage path planning for robot-assisted intracerebral hemorrhage evacuation with a "
            "two-tube concentric-tube aspiration robot: choose the hematoma segment and the trajectory, compare "
            f"tubes, plan ({PLANNER_HELP}), send the plan to the robot over OpenIGTLink and watch it move, and "
            "after a new CT compare pre- and post-operative volumes and re-plan the residual. See the README of "
            "the extension.")
        parent.acknowledgementText = (
            "Implements the 3-D volume coverage path planning (VCPP) algorithm for robotic intracerebral "
            "hemorrhage evacuation published in IEEE Robotics and Automation Letters, and the layer-by-layer "
            "planning approach of Godage et al. it is compared with. The robot protocol follows the BRP "
            "robot protocol of Tokuda et al. (OpenIGTLink).")


#: the planners the panel offers, as the help text names them
PLANNER_HELP = ", ".join({"vcpp": "vcpp: the paper's volume coverage planner", "layered": "layered: layer by layer",
                          "aspiration": "aspiration: sweeps with suction on"}.get(n, n) for n in planner_names())


@parameterNodeWrapper
class VCPPParameterNode:
    segmentation: slicer.vtkMRMLSegmentationNode
    trajectory: slicer.vtkMRMLMarkupsLineNode
    postSegmentation: slicer.vtkMRMLSegmentationNode
    plan: slicer.vtkMRMLTextNode  # the plan document (plan.json) the last Plan kept in the scene
    tube: Annotated[str, Choice(["r17", "r19", "r21", "r23", "paper-physical", "custom"])] = defaults.TUBE
    radius: Annotated[float, WithinRange(5.0, 60.0)] = 17.0
    margin: Annotated[float, WithinRange(0.0, 20.0)] = defaults.MARGIN_MM
    aspirationRadius: Annotated[float, WithinRange(0.5, 10.0)] = defaults.ASPIRATION_RADIUS_MM
    voxelSize: Annotated[float, WithinRange(0.25, 4.0)] = defaults.VOXEL_SIZE_MM
    planner: Annotated[str, Choice(list(planner_names()))] = defaults.PLANNER
    weightBeta1: Annotated[float, WithinRange(0.0, 1.0)] = defaults.WEIGHTS[0]
    weightBeta2: Annotated[float, WithinRange(0.0, 1.0)] = defaults.WEIGHTS[1]
    weightAlpha: Annotated[float, WithinRange(0.0, 1.0)] = defaults.WEIGHTS[2]
    seed: int = defaults.SEED
    setTrajectories: Annotated[int, WithinRange(1, 5)] = 3
    setBurrHoles: Annotated[int, WithinRange(1, 3)] = 1
    setCone: Annotated[float, WithinRange(5.0, 60.0)] = 30.0
    host: str = defaults.HOST
    port: Annotated[int, WithinRange(1, 65535)] = defaults.PORT
    protocol: Annotated[str, Choice(["auto", "stream", "brp"])] = "auto"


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
        self._reached = -1  # the last plan waypoint the robot reached (the live view splits the path there)

    def setup(self) -> None:
        ScriptedLoadableModuleWidget.setup(self)
        ensure_dependencies()
        uiWidget = slicer.util.loadUI(self.resourcePath("UI/VCPPModule.ui"))
        self.layout.addWidget(uiWidget)
        self.ui = slicer.util.childWidgetVariables(uiWidget)
        uiWidget.setMRMLScene(slicer.mrmlScene)
        self.logic = VCPPModuleLogic()
        # the segment selectors follow the (parameter-bound) segmentation selectors
        self.ui.segmentationSelector.connect("currentNodeChanged(vtkMRMLNode*)", self.ui.segmentSelector.setCurrentNode)
        self.ui.postSegmentationSelector.connect("currentNodeChanged(vtkMRMLNode*)",
                                                 self.ui.postSegmentSelector.setCurrentNode)
        self.ui.postSegmentationSelector.connect("currentNodeChanged(vtkMRMLNode*)",
                                                 self.ui.cavitySegmentSelector.setCurrentNode)
        # results of another segmentation must not stay on show beside this one
        self.ui.segmentationSelector.connect("currentNodeChanged(vtkMRMLNode*)", self.onSegmentationChanged)
        self.ui.surveyButton.connect("clicked(bool)", self.onSurvey)
        self.ui.suggestButton.connect("clicked(bool)", self.onSuggest)
        self.ui.suggestTable.connect("cellClicked(int,int)", self.onSuggestionClicked)
        self._suggestions = []
        self.ui.suggestSetButton.connect("clicked(bool)", self.onSuggestSet)
        self.ui.setTable.connect("cellClicked(int,int)", self.onSetRowClicked)
        self._set = []  # the scene nodes of the suggested set, one dict per trajectory
        self.ui.planButton.connect("clicked(bool)", self.onPlan)
        self.ui.executeButton.connect("clicked(bool)", self.onExecute)
        self.ui.stopButton.connect("clicked(bool)", self.onStop)
        self.ui.compareButton.connect("clicked(bool)", self.onCompare)
        self.ui.replanButton.connect("clicked(bool)", self.onReplan)
        self.ui.newCTButton.connect("clicked(bool)", self.onNewCT)
        self.ui.waypointSlider.connect("valueChanged(int)", self.onWaypoint)
        self.addObserver(slicer.mrmlScene, slicer.mrmlScene.StartCloseEvent, self.onSceneStartClose)
        self.addObserver(slicer.mrmlScene, slicer.mrmlScene.EndCloseEvent, self.onSceneEndClose)
        self.initializeParameterNode()

    def cleanup(self) -> None:
        self.onStop()
        self.removeObservers()

    def enter(self) -> None:
        self.initializeParameterNode()

    def exit(self) -> None:
        # the widgets stop following the parameter node while the module is not shown
        self.setParameterNode(None)

    def onSceneStartClose(self, caller, event) -> None:
        self.onStop()
        self.setParameterNode(None)

    def onSceneEndClose(self, caller, event) -> None:
        if self.parent.isEntered:
            self.initializeParameterNode()

    def initializeParameterNode(self) -> None:
        self.setParameterNode(self.logic.getParameterNode())

    def setParameterNode(self, node) -> None:
        if self._parameterNode:
            self._parameterNode.disconnectGui(self._parameterNodeGuiTag)
        self._parameterNode = node
        if node:
            self._parameterNodeGuiTag = node.connectGui(self.ui)
        else:
            self._parameterNodeGuiTag = None

    # ------------------------------------------------------------ actions --
    def _segment_id(self) -> str:
        return self.ui.segmentSelector.currentSegmentID()

    def _run(self, what, fn):
        try:
            with slicer.util.tryWithErrorDisplay(f"VCPP could not {what}.", waitCursor=True):
                return fn()
        except Exception:  # tryWithErrorDisplay has shown it
            return None

    def onSegmentationChanged(self, node) -> None:
        for table in (self.ui.tubeTable, self.ui.suggestTable, self.ui.setTable):
            table.setRowCount(0)
        self._suggestions, self._set = [], []

    def onSurvey(self) -> None:
        rows = self._run("compare the tubes", lambda: self.logic.surveyTubes(self._parameterNode, self._segment_id()))
        if rows:
            t = self.ui.tubeTable
            t.setRowCount(len(rows))
            for r, row in enumerate(rows):
                for c, text in enumerate((row["tube"], f"{100 * row['reachable_fraction']:.1f} %",
                                          f"{row['residual_ml']:.1f} ml", f"{row['dist_r3']:.0f}")):
                    t.setItem(r, c, qt.QTableWidgetItem(text))

    def onSuggest(self) -> None:
        rows = self._run("suggest a trajectory", lambda: self.logic.suggestTrajectories(self._parameterNode, self._segment_id()))
        if rows:
            self._suggestions = rows
            t = self.ui.suggestTable
            t.setRowCount(len(rows))
            for r, row in enumerate(rows):
                for c, text in enumerate((row["tube"], f"{row['angle_from_reference_deg']:.1f}",
                                          f"{row['residual_ml']:.2f}",
                                          f"{100 * row['removed_fraction']:.1f} %")):
                    t.setItem(r, c, qt.QTableWidgetItem(text))

    def onSuggestionClicked(self, row: int, column: int) -> None:
        if 0 <= row < len(self._suggestions):
            self._run("set the trajectory", lambda: self.logic.applySuggestion(self._parameterNode, self._suggestions[row]))

    def onSuggestSet(self) -> None:
        out = self._run("suggest a trajectory set", lambda: self.logic.suggestTrajectorySet(self._parameterNode,
                                                                                            self._segment_id()))
        if out:
            self._set, outcome = out
            t = self.ui.setTable
            t.setRowCount(len(self._set))
            for r, row in enumerate(self._set):
                for c, text in enumerate((str(r + 1), str(row["burr_hole"]), f"{row['added_removed_ml']:.2f}",
                                          f"{row['residual_after_ml']:.2f}", _mm(row["tissue_path_mm"]))):
                    t.setItem(r, c, qt.QTableWidgetItem(text))
            self.ui.statusLabel.text = (f"{len(self._set)} trajectories through {outcome['burr_holes']} burr "
                                        f"hole(s): {outcome['verdict']}")

    def onSetRowClicked(self, row: int, column: int) -> None:
        if 0 <= row < len(self._set):
            self._run("choose the trajectory", lambda: self.logic.chooseSetMember(self._parameterNode, self._set[row]))

    def onPlan(self) -> None:
        res = self._run("plan", lambda: self.logic.plan(self._parameterNode, self._segment_id()))
        if res:
            self.ui.waypointSlider.maximum = max(0, len(res.plan) - 1)
            self.ui.waypointSlider.value = 0  # the tube is shown at the first waypoint
            self.ui.statusLabel.text = self.logic.statusText(res.metrics)

    def onWaypoint(self, index: int) -> None:
        if self._parameterNode and self._parameterNode.plan:
            self._run("show the tube", lambda: self.logic.showTubeAt(self._parameterNode, index))

    def onExecute(self) -> None:
        journal = self.logic.journalPath(self._parameterNode)
        resume = bool(journal and os.path.exists(journal)
                      and slicer.util.confirmYesNoDisplay("Resume the interrupted execution of this plan?"))
        ex = self._run("start the execution", lambda: self.logic.startExecution(self._parameterNode, resume))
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
            self.ui.statusLabel.text = (f"{ev.kind}: {ev.message or f'{ev.reached}/{ev.total} waypoints'}, swept "
                                        f"{100 * ev.coverage:.1f} %")
            self._reached = ev.reached - 1
            if ev.kind in ("done", "stopped", "failed"):
                self._show_robot()
                self._execution = None
                self._timer.stop()
                return
        self._show_robot()

    def _show_robot(self) -> None:
        """The robot where it last said it is (tip transform, tube model, waypoints done / to come)."""
        ex = self._execution
        if ex is not None:
            self.logic.showRobot(self._parameterNode, ex.current_q, ex.current_pose, self._reached)

    def onStop(self) -> None:
        if self._execution is not None:
            self._execution.stop()

    def onCompare(self) -> None:
        rep = self._run("compare the segmentations", lambda: self.logic.compare(self._parameterNode, self._segment_id(),
                                                                               self.ui.postSegmentSelector.currentSegmentID()))
        if rep:
            self.ui.statusLabel.text = (f"removed {rep['removed_ml']:.1f} ml ({100 * rep['achieved_coverage']:.0f} %), "
                                        f"residual {rep['residual_ml']:.1f} ml")

    def _current_q(self):
        """The robot's configuration as the link last reported it (None: use the journal)."""
        return None if self._execution is None or self._execution.current_q is None else list(self._execution.current_q)

    def onReplan(self) -> None:
        rr = self._run("re-plan", lambda: self.logic.replan(self._parameterNode, self.ui.postSegmentSelector.currentSegmentID(),
                                                            self.ui.cavitySegmentSelector.currentSegmentID() or None,
                                                            self._current_q(), self._segment_id()))
        if rr:
            self.ui.statusLabel.text = rr.message

    def onNewCT(self) -> None:
        out = self._run("compare and re-plan", lambda: self.logic.newCT(
            self._parameterNode, self._segment_id(), self.ui.postSegmentSelector.currentSegmentID(),
            self.ui.cavitySegmentSelector.currentSegmentID() or None, self._current_q()))
        if out:
            rep, rr = out
            self.ui.statusLabel.text = (f"removed {rep['removed_ml']:.1f} ml, residual {rep['residual_ml']:.1f} ml; "
                                        f"{rr.message}")


def work_folder() -> str:
    """The module's folder in Slicer's temporary folder (trajectory sets, journals), created when missing."""
    path = os.path.join(slicer.app.temporaryPath, "VCPP")
    os.makedirs(path, exist_ok=True)
    return path


def _mm(value) -> str:
    return "-" if value is None else f"{value:.0f}"


class VCPPModuleLogic(ScriptedLoadableModuleLogic):
    """Converts MRML to the vcpp package's types and back; no planning logic and no dialogs of its
    own. Results live in the scene: the plan document in a text node the parameter node refers to,
    the path, coverage, tube and metrics in nodes named by the planner."""

    def getParameterNode(self):
        return VCPPParameterNode(super().getParameterNode())

    def _request(self, p):
        from VCPPModuleLib import mrml
        from vcpp.plan.document import PlannerParams, PlanRequest
        from vcpp.robot.kinematics import resolve_robot

        entry, target = mrml.line_points(p.trajectory)
        robot = resolve_robot(radius=p.radius) if p.tube == "custom" else resolve_robot(p.tube)
        params = PlannerParams(planner=p.planner, weights=(p.weightBeta1, p.weightBeta2, p.weightAlpha), seed=p.seed)
        return PlanRequest(input=p.segmentation.GetName() if p.segmentation else "", entry_ras=tuple(entry),
                           target_ras=tuple(target), robot=robot, voxel_size=p.voxelSize, margin_mm=p.margin,
                           aspiration_radius_mm=p.aspirationRadius, params=params)

    def _hematoma(self, p, segment_id, component: str = "largest"):
        from VCPPModuleLib import mrml

        return mrml.segment_to_hematoma(p.segmentation, segment_id, p.voxelSize, component)

    @staticmethod
    def statusText(metrics: dict) -> str:
        """The plan's headline for the status line: the whole-clot outcome with what it assumes, the
        estimated time against the fastest sweep at the tip speed, and what pieces are left untouched."""
        from vcpp.measures import bound_phrase, untouched_line, verdict_line

        text = verdict_line(metrics)
        text += f"; estimated {metrics['est_time_s'] / 60:.0f} min"
        if metrics.get("time_over_bound"):
            text += f" ({bound_phrase(metrics)})"
        text += f", {metrics['waypoints']} waypoints, planned in {metrics['planning_time_s']:.2f} s"
        line = untouched_line(metrics)
        return text + (f"\n{line}" if line else "")

    def plan(self, p, segment_id):
        """Plan the segment with the parameter node's settings; show it and keep its document in the scene."""
        from VCPPModuleLib import mrml
        from vcpp.planning.pipeline import plan_prepared, prepare, warm_up

        request = self._request(p)
        warm_up()
        result = plan_prepared(request, prepare(request, hematoma=self._hematoma(p, segment_id)))
        nodes = mrml.show_plan(slicer.mrmlScene, result, waypoint=0)  # the tube where the slider starts
        p.plan = nodes["plan"]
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

    def suggestTrajectories(self, p, segment_id, candidates: int = 40, cone_deg: float = 30.0, best: int = 10):
        """Rank directions within ``cone_deg`` of the trajectory line (every tube of the set) by the
        predicted residual (vcpp.trajectory.search); rows best first, as in ranking.csv."""
        from vcpp.robot.kinematics import SIMULATION_SET
        from vcpp.trajectory import search

        req = self._request(p)
        # the segment in memory, through the same search the command line runs
        result = search(req, req.target_ras, None, cone_deg, candidates, list(SIMULATION_SET),
                        hematoma=self._hematoma(p, segment_id))
        return [c.row(result.hematoma_ml) for c in result.best[:best]]

    def suggestTrajectorySet(self, p, segment_id):
        """Choose and plan up to ``p.setTrajectories`` trajectories (vcpp.trajectory_set, every piece of the
        clot eligible); the set is written to Slicer's temporary folder (``vcpp execute`` runs it from
        there) and kept in the scene: per trajectory a named line, its plan and its path. Returns one dict
        per trajectory (the plan set's fields, its nodes, the residual with it and the earlier ones) and
        the set's outcome (the whole-clot verdict, the burr holes)."""
        import time

        from VCPPModuleLib import mrml
        from vcpp.measures import verdict_line
        from vcpp.plan.plan_set import load_plan_set
        from vcpp.trajectory_set import plan_trajectory_set

        req = self._request(p)
        out = os.path.join(work_folder(), f"set-{time.strftime('%Y%m%d-%H%M%S')}")
        plan_trajectory_set(req, out, p.setTrajectories, p.setBurrHoles, p.setCone,
                            hematoma=self._hematoma(p, segment_id, "all"))
        pset, docs = load_plan_set(os.path.join(out, "plan_set.json"))
        rows = []
        for k, (t, doc, by) in enumerate(zip(pset.trajectories, docs, pset.by_count)):
            name = f"VCPP set trajectory {k + 1}"
            line = mrml.get_or_add(slicer.mrmlScene, "vtkMRMLMarkupsLineNode", name)
            line.RemoveAllControlPoints()
            line.AddControlPoint(*t.entry_ras)
            line.AddControlPoint(*t.target_ras)
            mrml.set_curve(mrml.get_or_add(slicer.mrmlScene, "vtkMRMLMarkupsCurveNode", f"{name} path"), doc.tip_ras)
            plan = mrml.get_or_add(slicer.mrmlScene, "vtkMRMLTextNode", f"{name} plan")
            mrml.store_plan(plan, doc)
            rows.append({"line": line, "plan": plan, "tube": t.tube, "burr_hole": t.burr_hole,
                         "added_removed_ml": t.added_removed_ml, "residual_after_ml": by["residual_ml"],
                         "tissue_path_mm": t.risk.get("tissue_path_mm"), "folder": out})
        metrics = dict(pset.outcome, margin_mm=p.margin, aspiration_radius_mm=p.aspirationRadius)
        return rows, {"verdict": verdict_line(metrics), "burr_holes": pset.holes, "folder": out}

    def chooseSetMember(self, p, row: dict) -> None:
        """Make one trajectory of the set the current one: its line, its tube and its plan (to execute)."""
        p.trajectory = row["line"]
        if row["tube"]:
            p.tube = row["tube"]
        p.plan = row["plan"]

    def applySuggestion(self, p, row: dict) -> None:
        """Set the trajectory line to a suggested (entry, target) and the tube to its tube."""
        from VCPPModuleLib import mrml

        mrml.set_line_points(p.trajectory, [row["entry_r"], row["entry_a"], row["entry_s"]],
                             [row["target_r"], row["target_a"], row["target_s"]])
        p.tube = row["tube"]

    def _show_tube(self, p, name: str, q) -> None:
        import numpy as np

        from VCPPModuleLib import mrml

        doc = mrml.stored_plan(p.plan)
        model = mrml.get_or_add(slicer.mrmlScene, "vtkMRMLModelNode", name)
        model.SetAndObservePolyData(mrml.tube_polydata(doc.robot, doc.robot_to_ras, np.asarray(q, float)))

    def showTubeAt(self, p, index: int) -> None:
        from VCPPModuleLib import mrml

        doc = mrml.stored_plan(p.plan)
        self._show_tube(p, f"{p.plan.GetName()[:-len(' plan')]} tube", doc.q[min(max(index, 0), len(doc) - 1)])

    def showRobot(self, p, q=None, pose=None, reached: int = -1):
        """The robot in the scene where it reports itself: joints ``q`` and / or tip pose ``pose`` (RAS);
        ``reached``, the last plan waypoint done. See VCPPModuleLib.robot_view."""
        from VCPPModuleLib import mrml, robot_view

        if p.plan is None:
            return None
        return robot_view.show_robot(slicer.mrmlScene, mrml.stored_plan(p.plan), q, pose, reached)

    def journalPath(self, p):
        """The execution journal of the chosen plan (one per plan, in Slicer's temporary folder)."""
        from VCPPModuleLib import mrml

        if p is None or p.plan is None:
            return None
        return os.path.join(work_folder(), f"journal-{mrml.stored_plan(p.plan).plan_id}.jsonl")

    def startExecution(self, p, resume: bool = False):
        """Start executing the chosen plan in a background thread; ``resume`` continues its journal."""
        from VCPPModuleLib import mrml
        from vcpp.link.execution import PlanExecution

        doc = mrml.stored_plan(p.plan)  # the plan document in the scene, executed as it is (no temporary file)
        journal = self.journalPath(p)
        if os.path.exists(journal) and not resume:
            os.remove(journal)
        return PlanExecution(doc, p.host, p.port, journal=journal, resume=resume, protocol=p.protocol).start()

    def currentConfiguration(self, p):
        """Where the robot is: the last waypoint the journal of the chosen plan records (its start if none)."""
        from VCPPModuleLib import mrml
        from vcpp.postop.replan import current_q_from_journal

        doc = mrml.stored_plan(p.plan)
        journal = self.journalPath(p)
        return current_q_from_journal(journal, doc) if os.path.exists(journal) else doc.q[0].copy()

    def compare(self, p, segment_id, post_segment_id):
        """Pre- vs post-op on the pre-op segment's grid, in memory; the comparison's segments go into the
        scene. The chosen plan adds the planned coverage when it was made on that grid (a first plan)."""
        import numpy as np

        from VCPPModuleLib import mrml
        from vcpp.postop.comparison import compare

        doc = mrml.stored_plan(p.plan)
        pre = self._hematoma(p, segment_id)
        same = doc.grid_shape == pre.grid.shape and np.allclose(doc.grid_ijk_to_ras, pre.grid.ijk_to_ras, atol=1e-6)
        cmp = compare(pre, mrml.segment_structure(p.postSegmentation, post_segment_id), doc if same else None)
        mrml.show_comparison(slicer.mrmlScene, cmp)
        return cmp.report()

    def replan(self, p, post_segment_id, cavity_segment_id=None, current_q=None, segment_id=None):
        """Re-plan the residual from the robot's current configuration (``current_q``, as the link
        reports it, else the journal's last reached waypoint), the margin kept from brain around the
        residual and the cavity segment (derived from pre/post when none is given); shown as a new plan."""
        from VCPPModuleLib import mrml
        from vcpp.postop.replan import replan

        doc = mrml.stored_plan(p.plan)
        cavity = None if not cavity_segment_id else mrml.segment_structure(p.postSegmentation, cavity_segment_id)
        q = self.currentConfiguration(p) if current_q is None else current_q
        # the pre-operative segment in memory: the brain around it is what the margin is kept from
        original = self._hematoma(p, segment_id).grid if segment_id and p.segmentation is not None else None
        rr = replan(doc, mrml.segment_structure(p.postSegmentation, post_segment_id), q, cavity=cavity,
                    original=original)
        if rr.status == "planned":
            # execute this next; its tube shown where it starts (where the robot is)
            p.plan = mrml.show_plan(slicer.mrmlScene, rr.result, waypoint=0, prefix="VCPP re-plan")["plan"]
        return rr

    def newCT(self, p, segment_id, post_segment_id, cavity_segment_id=None, current_q=None):
        """The intraoperative step after a new CT: compare pre/post, then re-plan the residual."""
        report = self.compare(p, segment_id, post_segment_id)
        return report, self.replan(p, post_segment_id, cavity_segment_id, current_q, segment_id)


class VCPPModuleTest(ScriptedLoadableModuleTest):
    """Runs on a shipped phantom, no downloads: plan, show, simulate a post-op scan, compare, re-plan."""

    def setUp(self):
        slicer.mrmlScene.Clear()

    def runTest(self):
        self.setUp()
        self.test_plan_compare_replan()

    def test_plan_compare_replan(self):
        import numpy as np

        from VCPPModuleLib import mrml
        from vcpp.postop.aspiration import aspirate, tip_path_ras, write_scan
        from vcpp.volume.markups import read_trajectory
        from vcpp.volume.phantoms import shipped_phantoms_dir

        phantoms = str(shipped_phantoms_dir())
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
        doc = mrml.stored_plan(p.plan)
        self.assertEqual(len(doc), len(res.plan))
        # a third of the plan aspirated with 2 mm: what the comparison removes is what the model removed
        hematoma = res.prepared.workspace.hematoma
        post_grid = aspirate(hematoma, tip_path_ras(doc, len(doc) // 3), 2.0)
        expected_removed_ml = float((hematoma.mask & ~post_grid.mask).sum()) * hematoma.voxel_size ** 3 / 1000
        post_path = os.path.join(work_folder(), "selftest_post.seg.nrrd")
        write_scan(post_path, post_grid, oblique=False)
        post = slicer.util.loadSegmentation(post_path)
        p.postSegmentation = post
        rep = logic.compare(p, sid, post.GetSegmentation().GetNthSegmentID(0))
        self.assertAlmostEqual(rep["removed_ml"], expected_removed_ml, delta=0.02 * expected_removed_ml + 0.01)
        self.assertAlmostEqual(rep["residual_ml"], post_grid.volume_ml, delta=0.02 * post_grid.volume_ml + 0.01)
        rr = logic.replan(p, post.GetSegmentation().GetNthSegmentID(0))
        self.assertEqual(rr.status, "planned")
        self.assertTrue(np.allclose(rr.result.plan.q[0], doc.q[0]))  # it starts where the robot is
        self.assertLess(rr.result.metrics["voxels"], res.metrics["voxels"])  # only the residual
        self.delayDisplay("VCPP self-test passed")
