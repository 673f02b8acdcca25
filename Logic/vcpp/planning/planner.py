"""The planner interface, the plan it produces, and the motion assembly every planner shares.

A planner (one module each, registered in :mod:`.registry`) only decides the **visiting
order** of the reachable voxels (:class:`Candidates`) and the rotation to use at each: see
:class:`Planner`. Everything else is common and lives here: choosing the candidates, the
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
from typing import Optional, Protocol

import numpy as np

from .. import defaults
from ..errors import VCPPError
from ..plan.document import PlannerParams
from ..robot.entry import transform_points
from .registry import get_planner
from .workspace import Reachability, Workspace


@dataclass
class Plan:
    """An ordered motion plan.

    ``kind[i]`` is ``start``, ``visit``, ``via`` or ``final``; ``q[i]`` the
    configuration (beta1 mm, beta2 mm, alpha rad); ``tip_ras[i]`` its tip (RAS
    mm); ``voxel[i]`` the tip-volume voxel index (``-1`` for vias).
    """

    kind: list[str]
    q: np.ndarray
    tip_ras: np.ndarray
    voxel: np.ndarray
    params: PlannerParams
    shell_width_mm: float = 0.0
    notes: list[str] = field(default_factory=list)
    tour_s: float = 0.0

    def __len__(self) -> int:
        return len(self.kind)

    @property
    def visit_mask(self) -> np.ndarray:
        """Waypoints that visit a voxel (not vias, not a start configuration given by the user)."""
        return np.array([k != "via" for k in self.kind], dtype=bool) & (self.voxel[:, 0] >= 0 if len(self.kind) else True)


@dataclass
class Candidates:
    """The reachable voxels a planner orders, in the workspace's voxel order.

    ``q`` (n, 3) their IK configurations, ``tips_ras`` (n, 3) their centres (RAS mm),
    ``radial`` (n,) each tip's distance from the entry axis (mm). ``start`` is the index of
    the first voxel (nearest the start point), or ``None`` when the plan starts from the
    robot's configuration ``start_q``; ``final`` the index of the voxel to end at, or ``None``.
    """

    q: np.ndarray
    tips_ras: np.ndarray
    radial: np.ndarray
    start: Optional[int]
    start_q: Optional[np.ndarray]
    final: Optional[int]
    aspiration_radius_mm: float = defaults.ASPIRATION_RADIUS_MM

    def __len__(self) -> int:
        return len(self.q)

    @property
    def on_axis(self) -> np.ndarray:
        """Voxel centres within 1e-6 mm of the axis: IK gave them a reference alpha, they have no rotation of their own."""
        return self.radial < 1e-6

    def without_final(self) -> np.ndarray:
        """Indices of every candidate except the final one."""
        idx = np.arange(len(self))
        return idx if self.final is None else np.delete(idx, self.final)


@dataclass
class VisitOrder:
    """A planner's answer: ``order`` the candidate indices to visit (the final voxel excluded:
    the assembly appends it), ``alpha`` (n,) the rotation to use at each candidate (rad).

    A planner whose stops are not candidate voxels gives them instead as ``q`` (m, 3),
    ``tips_ras`` (m, 3) and ``voxel`` (m, 3, the planning-grid voxel nearest each tip), with
    ``direct`` (m - 1,) marking moves that need no vias whatever their length (they are still
    motion-checked); ``order`` is then empty."""

    order: np.ndarray
    alpha: np.ndarray
    shell_width_mm: float = 0.0
    notes: list[str] = field(default_factory=list)
    q: Optional[np.ndarray] = None
    tips_ras: Optional[np.ndarray] = None
    voxel: Optional[np.ndarray] = None
    direct: Optional[np.ndarray] = None


class Planner(Protocol):
    """What a registered planner provides."""

    name: str

    def order(self, ws: Workspace, cand: Candidates, params: PlannerParams) -> VisitOrder:
        """The visiting order of ``cand`` (see :class:`VisitOrder`)."""
        ...


def nearest(points: np.ndarray, point: np.ndarray) -> int:
    """Index of the row of ``points`` nearest ``point`` (RAS mm)."""
    return int(np.argmin(np.linalg.norm(points - point, axis=1)))


def keep_alpha_on_axis(order: np.ndarray, alpha: np.ndarray, on_axis: np.ndarray, alpha0: float) -> np.ndarray:
    """On-axis voxels keep the previous rotation (least actuator change); ``alpha0`` before the first."""
    alpha = alpha.copy()
    prev = alpha0
    for i in order:
        if on_axis[i]:
            alpha[i] = prev
        prev = alpha[i]
    return alpha


def candidates(ws: Workspace, reach: Reachability, params: PlannerParams,
               aspiration_radius_mm: float = defaults.ASPIRATION_RADIUS_MM) -> Candidates:
    """The reachable voxels with the start and final choices of ``params`` resolved."""
    cand = np.nonzero(reach.reachable)[0]
    q, tips = reach.q[cand], reach.tips_ras[cand]
    final = None if params.final_ras is None else nearest(tips, np.asarray(params.final_ras, float))
    start_q = None if params.start_q is None else np.asarray(params.start_q, float)
    if start_q is not None and not ws.robot.within_limits(start_q):
        raise VCPPError("the start configuration is outside the robot's joint limits: check --q or the journal")
    start = None
    if start_q is None:
        point = np.asarray(params.start_ras, float) if params.start_ras is not None else ws.hematoma.centroid_ras()
        start = nearest(tips, point)
        if final is not None and final == start and len(cand) > 1:
            raise VCPPError("the final point is the start point: give a final point elsewhere in the hematoma")
    return Candidates(q, tips, ws.robot.tip_offset(q), start, start_q, final, float(aspiration_radius_mm))


def plan(ws: Workspace, reach: Reachability, params: PlannerParams = PlannerParams(),
         aspiration_radius_mm: float = defaults.ASPIRATION_RADIUS_MM) -> Plan:
    """Plan coverage of the reachable voxels with the planner ``params.planner``; a case with
    nothing reachable gives an empty plan with the reasons in ``notes``. ``aspiration_radius_mm``
    is the suction radius a planner may plan for (the request's)."""
    t0 = time.perf_counter()
    cand_idx = np.nonzero(reach.reachable)[0]
    if len(cand_idx) == 0:
        counts = ", ".join(f"{k}: {v}" for k, v in reach.counts().items()) or "no voxels in the shrunk volume"
        return Plan([], np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.int64), params,
                    notes=[f"no voxel is reachable ({counts})"])
    cand = candidates(ws, reach, params, aspiration_radius_mm)
    vo = get_planner(params.planner).order(ws, cand, params)
    start_q = cand.start_q
    direct = None
    if vo.q is not None:  # the planner's own stops
        visits_q, tips, voxels = np.asarray(vo.q, float), np.asarray(vo.tips_ras, float), np.asarray(vo.voxel, np.int64)
        direct = None if vo.direct is None else np.asarray(vo.direct, bool)
        kinds = ["visit"] * len(visits_q)
        final = None
        if cand.final is not None:
            vo.notes.append("this planner ends where its order ends: the final point was not used")
    else:
        order, alpha = np.asarray(vo.order, np.int64), vo.alpha
        final = cand.final
        if final is not None:
            order = np.append(order[order != final], final)
            if cand.on_axis[final]:
                alpha = alpha.copy()
                alpha[final] = alpha[order[-2]] if len(order) > 1 else alpha[final]
        q = cand.q.copy()
        q[:, 2] = alpha
        visits_q = q[order]
        tips = cand.tips_ras[order]
        voxels = reach.indices[cand_idx[order]]
        kinds = ["visit"] * len(order)
    if start_q is None:
        kinds[0] = "start"
    else:
        visits_q = np.vstack([start_q, visits_q])
        tips = np.vstack([transform_points(ws.robot_to_ras, ws.robot.fk(start_q)), tips])
        voxels = np.vstack([[-1, -1, -1], voxels])
        kinds = ["start"] + kinds
        if direct is not None:
            direct = np.concatenate([[False], direct])
    if final is not None and len(order) > 1:
        kinds[-1] = "final"
    out = _assemble(ws, params, visits_q, tips, voxels, kinds, direct)
    out.notes[:0] = list(vo.notes)
    if start_q is not None and not ws.valid(start_q[None])[0]:
        out.notes.append("the start configuration is not inside the allowed volume: the plan begins by "
                         "sheathing the inner tube; check the first move before executing it")
    out.shell_width_mm = vo.shell_width_mm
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
