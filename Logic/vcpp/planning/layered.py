"""The layer-by-layer baseline (Godage et al., as the paper describes it).

Layers of one voxel perpendicular to the entry axis from the entry side to the far side; in
each, a clockwise spiral (seen from the entry point looking along the axis) from the voxel
on the axis out to the boundary. On-axis voxels keep the previous rotation, as in VCPP.
"""

from __future__ import annotations

import numpy as np

from ..plan.document import PlannerParams
from ..robot.entry import transform_points
from .interface import Candidates, Stops, keep_alpha_on_axis, stops_in_order
from .workspace import Workspace


def layered_order(ws: Workspace, tips_ras: np.ndarray) -> np.ndarray:
    """Layer-by-layer order of tips (RAS mm): layers along the axis, a clockwise spiral outward in each."""
    p = transform_points(np.linalg.inv(ws.robot_to_ras), tips_ras)
    s = ws.hematoma.voxel_size
    layer = np.floor((p[:, 2] - p[:, 2].min()) / s + 0.5).astype(np.int64)
    ring = np.floor(np.hypot(p[:, 0], p[:, 1]) / s + 0.5).astype(np.int64)
    # clockwise seen from the entry looking along +z is increasing alpha = atan2(x, -y)
    angle = np.mod(np.arctan2(p[:, 0], -p[:, 1]), 2 * np.pi)
    return np.lexsort((angle, ring, layer))


class LayeredPlanner:
    """Layer-by-layer baseline: layers across the axis, a clockwise spiral in each."""

    name = "layered"

    def plan_stops(self, ws: Workspace, cand: Candidates, params: PlannerParams) -> Stops:
        order = layered_order(ws, cand.tips_ras)
        if cand.final is not None and len(order) > 1:
            order = order[order != cand.final]
        alpha0 = cand.q[order[0], 2] if cand.start_q is None else float(cand.start_q[2])
        return stops_in_order(cand, order, keep_alpha_on_axis(order, cand.q[:, 2], cand.on_axis, alpha0))
