"""VCPP's visiting order (Section II-C / III-C): spherical shells around the start tip,
inner first, and within a shell the greedy least-cost order of :mod:`.tour`.

The shell width is the rounded-up largest centroid-to-surface distance over the number of
shells N (paper, Section IV-B). When the plan starts from the robot's configuration
(re-planning), that configuration leads the tour as a pseudo-voxel of its own.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..plan.document import PlannerParams
from ..robot.entry import transform_points
from .interface import Candidates, Stops, stops_in_order
from .tour import greedy_order
from .workspace import Workspace


def shell_width_mm(ws: Workspace, shells: int) -> float:
    """Width (mm) of the VCPP shells: ceil(max centroid-to-surface distance) / ``shells``."""
    mask = ws.hematoma.mask
    surface = mask & ~ndimage.binary_erosion(mask, structure=ndimage.generate_binary_structure(3, 1), border_value=0)
    surf_ras = ws.hematoma.ijk_to_ras_points(np.argwhere(surface))
    return float(np.ceil(np.linalg.norm(surf_ras - ws.hematoma.centroid_ras(), axis=1).max())) / shells


def wavefront_order(ws: Workspace, params: PlannerParams, q: np.ndarray, tips: np.ndarray, start: int,
                    width: float | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """VCPP order over configurations ``q`` (tips ``tips``, RAS mm) from index ``start``:
    ``(order, alpha per configuration, shell width mm)``."""
    width = shell_width_mm(ws, params.shells) if width is None else width
    dist = np.linalg.norm(tips - tips[start], axis=1)
    shell = np.minimum((dist / width).astype(np.int64), params.shells - 1)
    priority = np.random.default_rng(params.seed).permutation(len(q))
    radial = ws.robot.tip_offset(q)
    order, alpha = greedy_order(q, radial, radial < 1e-6, shell, priority, start, params.weights,
                                ws.robot.free_rotation)
    return order, alpha, width


class WavefrontPlanner:
    """VCPP: shells around the start, least-cost greedy order in each (the paper's planner)."""

    name = "vcpp"

    def plan_stops(self, ws: Workspace, cand: Candidates, params: PlannerParams) -> Stops:
        sub = cand.without_final()
        alpha = cand.q[:, 2].copy()
        if cand.start_q is None:
            start_sub = int(np.nonzero(sub == cand.start)[0][0])
            order_sub, alpha_sub, width = wavefront_order(ws, params, cand.q[sub], cand.tips_ras[sub], start_sub)
            alpha[sub] = alpha_sub
            return stops_in_order(cand, sub[order_sub], alpha, width)
        tip0 = transform_points(ws.robot_to_ras, ws.robot.fk(cand.start_q))
        q_ext = np.vstack([cand.start_q, cand.q[sub]])
        order_ext, alpha_ext, width = wavefront_order(ws, params, q_ext, np.vstack([tip0, cand.tips_ras[sub]]), 0)
        alpha[sub] = alpha_ext[1:]
        return stops_in_order(cand, sub[order_ext[1:] - 1], alpha, width)
