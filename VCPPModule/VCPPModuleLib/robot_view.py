"""The robot shown moving in the scene while a plan executes (as SlicerIGT users see a tracked tool).

From what the robot reports over the link (its tip pose ``CURRENT_POSITION`` in RAS, its joints
``CURRENT_JOINTS`` when the streaming extension sends them), the view keeps:

* ``VCPP robot tip``: a linear transform node, the reported tip pose (RAS mm; the rotation is the robot
  frame turned by the inner tube's rotation, see :func:`vcpp.link.protocol.tip_pose`), so that anything
  placed under it (a needle model, a slice reslice) follows the tip;
* ``VCPP robot``: a model of both tubes at the reported joints, along the reference kinematics;
* ``VCPP waypoints done`` / ``VCPP waypoints to come``: the plan's tip path split at the last waypoint
  reached, drawn in two colours.

A plain BRP robot reports only its pose: the joints are then the inverse kinematics of that pose.
"""

from __future__ import annotations

import numpy as np

from . import mrml

TIP_TRANSFORM = "VCPP robot tip"
ROBOT_MODEL = "VCPP robot"
DONE_CURVE, TO_COME_CURVE = "VCPP waypoints done", "VCPP waypoints to come"
DONE_COLOR, TO_COME_COLOR = (0.2, 0.8, 0.2), (0.6, 0.6, 0.6)


def reported_configuration(doc, q=None, pose=None) -> tuple[np.ndarray, np.ndarray] | None:
    """The joints and the RAS tip pose the robot reported (either may be missing), or None if neither
    is known or the pose is one the tubes cannot reach."""
    from vcpp.link.protocol import joints_of_pose, tip_pose

    if q is None and pose is None:
        return None
    if q is None:
        q = joints_of_pose(doc.robot, np.asarray(pose, float), doc.robot_to_ras, float(doc.q[0][2]))
        if q is None:
            return None
    q = np.asarray(q, float)
    if pose is None:
        tip = tip_of(doc, q)
        pose = tip_pose(tip, float(q[2]), doc.robot_to_ras)
    return q, np.asarray(pose, float)


def tip_of(doc, q: np.ndarray) -> np.ndarray:
    """The tip (RAS mm) of joints ``q`` by the reference forward kinematics."""
    from vcpp.robot.entry import transform_points

    return transform_points(doc.robot_to_ras, doc.robot.fk(np.asarray(q, float))[None])[0]


def show_robot(scene, doc, q=None, pose=None, reached: int = -1) -> dict | None:
    """Update the tip transform, the tube model and the done / to-come paths; None if nothing is known
    of where the robot is. ``reached`` is the last plan waypoint reached (-1: none)."""
    state = reported_configuration(doc, q, pose)
    if state is None:
        return None
    q, pose = state
    transform = mrml.get_or_add(scene, "vtkMRMLLinearTransformNode", TIP_TRANSFORM)
    transform.SetMatrixTransformToParent(mrml.vtk_matrix(pose))
    model = mrml.get_or_add(scene, "vtkMRMLModelNode", ROBOT_MODEL)
    model.SetAndObservePolyData(mrml.tube_polydata(doc.robot, doc.robot_to_ras, q))
    if model.GetDisplayNode() is None:
        model.CreateDefaultDisplayNodes()
    done, to_come = split_path(scene, doc, reached)
    return {"transform": transform, "model": model, "done": done, "to_come": to_come, "q": q, "pose": pose}


def split_path(scene, doc, reached: int):
    """The plan's tip path in two curves at waypoint ``reached`` (done: 0..reached, to come: the rest);
    rewritten only when ``reached`` changed (a plan has thousands of points)."""
    done = mrml.get_or_add(scene, "vtkMRMLMarkupsCurveNode", DONE_CURVE)
    to_come = mrml.get_or_add(scene, "vtkMRMLMarkupsCurveNode", TO_COME_CURVE)
    key = f"{doc.plan_id}:{reached}"
    if done.GetAttribute("VCPP.split") != key:
        tips = np.asarray(doc.tip_ras, float)
        mrml.set_curve(done, tips[:reached + 1])
        mrml.set_curve(to_come, tips[reached + 1:])
        for node, color in ((done, DONE_COLOR), (to_come, TO_COME_COLOR)):
            node.GetDisplayNode().SetSelectedColor(*color)
            node.GetDisplayNode().SetColor(*color)
        done.SetAttribute("VCPP.split", key)
    return done, to_come
