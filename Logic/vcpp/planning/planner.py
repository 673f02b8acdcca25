"""The plan a planner's stops become, and the motion assembly every planner shares.

A planner (one module each, registered in :mod:`.registry`, its interface in :mod:`.interface`)
decides the **stops** covering the reachable voxels. Everything else is common and lives here: choosing the candidates, the
start (the voxel nearest the centroid or ``start_ras``, or the robot's configuration
``start_q``) and the optional final voxel, and the motion assembly: a move whose tip jump
exceeds ``jump_mm`` (15 mm) or whose direct synchronous motion fails the motion check goes
through intermediate configurations: retract the inner tube into the outer one along its
own curve (no rotation), move the outer tube along the entry axis and rotate while the
curved tube is sheathed (which sweeps nothing), then extend. Each of those three motions
stays inside the allowed volume whenever both ends are valid, so a reachable voxel is never
dropped for want of a collision-free move (the paper marks such voxels unreachable; we keep
the coverage). Those intermediate waypoints are ``via``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Optional

import numpy as np

from .. import defaults
from ..errors import VCPPError
from ..plan.document import PlannerParams, Waypoints
from ..robot.entry import transform_points
from .interface import Candidates
from .registry import get_planner
from .workspace import Reachability, Workspace


@dataclass
class Plan(Waypoints):
    """An ordered motion plan: its :class:`vcpp.plan.document.Waypoints` (the container the plan
    document keeps too: ``kind[i]`` is ``start``, ``visit``, ``via`` or ``final``) and what the planner
    knows besides: its parameters, the shell width, notes, its time and whether it dwells."""

    params: PlannerParams = field(default_factory=PlannerParams)
    shell_width_mm: float = 0.0
    notes: list[str] = field(default_factory=list)
    tour_s: float = 0.0
    #: the planner stops at each visited voxel (VCPP, layered: a dwell there); False for a planner
    #: that sweeps as it moves (the aspiration planner: no dwell)
    dwell_at_visits: bool = True


def nearest(points: np.ndarray, point: np.ndarray) -> int:
    """Index of the row of ``points`` nearest ``point`` (RAS mm)."""
    return int(np.argmin(np.linalg.norm(points - point, axis=1)))


def candidates(ws: Workspace, reach: Reachability, params: PlannerParams,
               aspiration_radius_mm: float = defaults.ASPIRATION_RADIUS_MM) -> Candidates:
    """The reachable voxels with the start and final choices of ``params`` resolved."""
    cand = np.nonzero(reach.reachable)[0]
    q, tips = reach.q[cand], reach.tips_ras[cand]
    final = None if params.final_ras is None else nearest(tips, np.asarray(params.final_ras, float))
    start_q = None if params.start_q is None else np.asarray(params.start_q, float)
    if start_q is not None and not ws.robot.within_limits(start_q):
        raise VCPPError("the start configuration is outside the robot's joint limits: check «q» or the journal")
    start = None
    if start_q is None:
        point = np.asarray(params.start_ras, float) if params.start_ras is not None else ws.hematoma.centroid_ras()
        start = nearest(tips, point)
        if final is not None and final == start and len(cand) > 1:
            raise VCPPError("the final point is the start point: give a final point elsewhere in the hematoma")
    return Candidates(q, tips, reach.indices[cand], ws.robot.tip_offset(q), start, start_q, final,
                      float(aspiration_radius_mm))


def plan(ws: Workspace, reach: Reachability, params: PlannerParams = PlannerParams(),
         aspiration_radius_mm: float = defaults.ASPIRATION_RADIUS_MM) -> Plan:
    """Plan coverage of the reachable voxels with the planner ``params.planner``; a case with
    nothing reachable gives an empty plan with the reasons in ``notes``. ``aspiration_radius_mm``
    is the suction radius a planner may plan for (the request's)."""
    t0 = time.perf_counter()
    planner = get_planner(params.planner)  # an unknown name is refused even when nothing is reachable
    cand_idx = np.nonzero(reach.reachable)[0]
    if len(cand_idx) == 0:
        counts = ", ".join(f"{k}: {v}" for k, v in reach.counts().items()) or "no voxels in the shrunk volume"
        return Plan([], np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.int64), params,
                    notes=[f"no voxel is reachable ({counts})"])
    cand = candidates(ws, reach, params, aspiration_radius_mm)
    stops = planner.plan_stops(ws, cand, params)
    start_q = cand.start_q
    visits_q, tips = np.asarray(stops.q, float), np.asarray(stops.tips_ras, float)
    voxels = np.asarray(stops.voxel, np.int64)
    direct = None if stops.direct is None else np.asarray(stops.direct, bool)
    kinds = ["visit"] * len(visits_q)
    if cand.final is not None and not stops.final:
        stops.notes.append("this planner ends where its path ends: the final point was not used")
    if start_q is None:
        kinds[0] = "start"
    else:
        visits_q = np.vstack([start_q, visits_q])
        tips = np.vstack([transform_points(ws.robot_to_ras, ws.robot.fk(start_q)), tips])
        voxels = np.vstack([[-1, -1, -1], voxels])
        kinds = ["start"] + kinds
        if direct is not None:
            direct = np.concatenate([[False], direct])
    if stops.final:
        kinds[-1] = "final"
    out = _assemble(ws, params, visits_q, tips, voxels, kinds, direct)
    out.notes[:0] = list(stops.notes)
    if start_q is not None and not ws.valid(start_q[None])[0]:
        out.notes.append("the start configuration is not inside the allowed volume: the plan begins by "
                         "sheathing the inner tube; check the first move before executing it")
    out.shell_width_mm = stops.shell_width_mm
    out.dwell_at_visits = bool(getattr(planner, "dwells", True))
    out.tour_s = time.perf_counter() - t0
    return out


def via_configurations(ws: Workspace, qa: np.ndarray, qb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Intermediate configurations of moves ``qa[i] -> qb[i]``: the inner tube sheathed at ``qa``'s alpha
    and outer-tube position, then at ``qb``'s (the rotation happens while sheathed).

    Returns ``(first (n, 3), second (n, 3))``; where the two coincide only the first is used.
    """
    qa, qb = np.atleast_2d(qa), np.atleast_2d(qb)
    l1a, _ = ws.robot.lengths(qa)
    l1b, _ = ws.robot.lengths(qb)
    return ws.robot.config(l1a, 0.0, qa[:, 2]), ws.robot.config(l1b, 0.0, qb[:, 2])


def _assemble(ws: Workspace, params: PlannerParams, qv: np.ndarray, tips: np.ndarray, voxels: np.ndarray,
              kinds: list[str], direct: Optional[np.ndarray] = None) -> Plan:
    """Insert vias where a move jumps too far (unless ``direct``) or fails the motion check."""
    n = len(qv)
    ok = np.ones(max(n - 1, 0), dtype=bool)
    jump = np.zeros(max(n - 1, 0), dtype=bool)
    if n > 1:
        jump = np.linalg.norm(np.diff(tips, axis=0), axis=1) > params.jump_mm
        if direct is not None:
            jump &= ~direct
        direct = np.nonzero(~jump)[0]
        ok[jump] = False
        valid = ws.valid(qv)  # each waypoint once, not once per move end
        ok[direct] = ws.motions_valid(qv[direct], qv[direct + 1], valid[direct] & valid[direct + 1])
    bad = np.nonzero(~ok)[0]
    va, vb = via_configurations(ws, qv[bad], qv[bad + 1])
    two = ~np.all(np.isclose(va, vb, atol=1e-9), axis=1)
    n_via = np.zeros(n, dtype=np.int64)  # vias inserted before waypoint i
    n_via[bad + 1] = 1 + two
    new_index = np.arange(n) + np.cumsum(n_via)
    total = n + int(n_via.sum())
    q = np.empty((total, 3))
    vox = np.full((total, 3), -1, dtype=np.int64)
    kind = np.full(total, "via", dtype=object)
    q[new_index] = qv
    vox[new_index] = voxels
    kind[new_index] = kinds
    first = new_index[bad + 1] - n_via[bad + 1]
    q[first] = va
    q[first[two] + 1] = vb[two]
    tip = np.empty((total, 3))
    tip[new_index] = tips
    is_via = kind == "via"
    tip[is_via] = transform_points(ws.robot_to_ras, ws.robot.fk(q[is_via]))
    notes = []
    blocked = int(np.count_nonzero(~ok & ~jump))
    if blocked:
        notes.append(f"{blocked} direct move(s) failed the motion check and go through the retraction path instead")
    return Plan(list(kind), q, tip, vox, params, notes=notes)
