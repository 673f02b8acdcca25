"""The two coverage planners and the motion plan they produce.

* **VCPP** (Section II-C / III-C): spherical shells of width ``d`` around the
  start tip, taken inner first; within a shell the greedy least-cost order of
  :mod:`vcpp.tour`.
* **Layer-by-layer** (Godage et al., as the paper describes it): layers of one
  voxel perpendicular to the entry axis from the entry side to the far side;
  in each, a clockwise spiral (seen from the entry point looking along the
  axis) from the voxel on the axis out to the boundary.

Both visit the same reachable voxels and share the motion assembly: a move
whose tip jump exceeds ``jump_mm`` (15 mm) or whose direct synchronous motion
fails the motion check goes through intermediate configurations: retract the
inner tube into the outer one along its own curve (no rotation), move the outer
tube along the entry axis and rotate while the curved tube is sheathed (which
sweeps nothing), then extend. Each of those three motions stays inside the
allowed volume whenever both ends are valid, so a reachable voxel is never
dropped for want of a collision-free move (the paper marks such voxels
unreachable; we keep the coverage). Those intermediate waypoints are ``via``.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .entry import transform_points
from .errors import VCPPError
from .reachability import Reachability, Workspace
from .robot import PAPER_WEIGHTS
from .tour import greedy_order

PLANNERS = ("vcpp", "layered")


@dataclass(frozen=True)
class PlannerParams:
    """Planner parameters with the paper's defaults (lengths in mm)."""

    planner: str = "vcpp"
    weights: tuple[float, float, float] = PAPER_WEIGHTS
    shells: int = 10
    jump_mm: float = 15.0
    seed: int = 0
    start_ras: tuple[float, float, float] | None = None
    final_ras: tuple[float, float, float] | None = None
    start_q: tuple[float, float, float] | None = None  # start from this configuration (re-planning)

    def __post_init__(self) -> None:
        if self.planner not in PLANNERS:
            raise VCPPError(f"planner must be one of {PLANNERS}, got {self.planner!r}")
        w = np.asarray(self.weights, float)
        if w.shape != (3,) or np.any(w < 0) or not np.all(np.isfinite(w)) or w.sum() <= 0:
            raise VCPPError(f"weights must be three non-negative numbers, not all zero, got {self.weights}")
        if int(self.shells) < 1:
            raise VCPPError(f"the number of shells must be at least 1, got {self.shells}")
        if not (np.isfinite(self.jump_mm) and self.jump_mm > 0):
            raise VCPPError(f"the jump threshold must be a positive number of mm, got {self.jump_mm}")

    def to_dict(self) -> dict:
        return {
            "planner": self.planner,
            "weights": list(self.weights),
            "shells": int(self.shells),
            "jump_mm": float(self.jump_mm),
            "seed": int(self.seed),
            "start_ras": list(self.start_ras) if self.start_ras is not None else None,
            "final_ras": list(self.final_ras) if self.final_ras is not None else None,
            "start_q": list(self.start_q) if self.start_q is not None else None,
        }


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


def _start_index(reach: Reachability, idx: np.ndarray, point: np.ndarray) -> int:
    d = np.linalg.norm(reach.tips_ras[idx] - point, axis=1)
    return int(np.argmin(d))


def _on_axis(radial: np.ndarray) -> np.ndarray:
    # a voxel centre within 1e-6 mm of the axis: IK gave it alpha_ref, it has no rotation of its own
    return radial < 1e-6


def vcpp_order(ws: Workspace, params: PlannerParams, q: np.ndarray, tips: np.ndarray,
               start: int) -> tuple[np.ndarray, np.ndarray, float]:
    """VCPP visit order over configurations ``q`` with tips ``tips`` (RAS), from ``start``; alphas; shell width."""
    centroid = ws.hematoma.centroid_ras()
    # shell width: the rounded-up largest centroid-to-surface distance over N (paper, Section IV-B)
    surface = ws.hematoma.mask & ~_eroded(ws.hematoma.mask)
    surf_ras = ws.hematoma.ijk_to_ras_points(np.argwhere(surface))
    width = float(np.ceil(np.linalg.norm(surf_ras - centroid, axis=1).max())) / params.shells
    dist = np.linalg.norm(tips - tips[start], axis=1)
    shell = np.minimum((dist / width).astype(np.int64), params.shells - 1)
    rng = np.random.default_rng(params.seed)
    priority = rng.permutation(len(q))
    radial = ws.robot.tip_offset(q)
    order, alpha = greedy_order(q, radial, _on_axis(radial), shell, priority, start, params.weights,
                                ws.robot.free_rotation)
    return order, alpha, width


def layered_order(ws: Workspace, reach: Reachability, cand: np.ndarray) -> np.ndarray:
    """Layer-by-layer order over ``cand``: layers along the axis, clockwise spiral outward in each."""
    p = transform_points(np.linalg.inv(ws.robot_to_ras), reach.tips_ras[cand])
    s = ws.hematoma.voxel_size
    layer = np.floor((p[:, 2] - p[:, 2].min()) / s + 0.5).astype(np.int64)
    ring = np.floor(np.hypot(p[:, 0], p[:, 1]) / s + 0.5).astype(np.int64)
    # clockwise seen from the entry looking along +z is increasing alpha = atan2(x, -y)
    angle = np.mod(np.arctan2(p[:, 0], -p[:, 1]), 2 * np.pi)
    return np.lexsort((angle, ring, layer))


def _eroded(mask: np.ndarray) -> np.ndarray:
    from scipy import ndimage

    return ndimage.binary_erosion(mask, structure=ndimage.generate_binary_structure(3, 1), border_value=0)


def plan(ws: Workspace, reach: Reachability, params: PlannerParams = PlannerParams()) -> Plan:
    """Plan coverage of the reachable voxels with the chosen planner; a case with nothing
    reachable gives an empty plan with the reasons in ``notes``."""
    t0 = time.perf_counter()
    cand = np.nonzero(reach.reachable)[0]
    if len(cand) == 0:
        counts = ", ".join(f"{k}: {v}" for k, v in reach.counts().items()) or "no voxels in the shrunk volume"
        return Plan([], np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 3), np.int64), params,
                    notes=[f"no voxel is reachable ({counts})"])
    final = None
    if params.final_ras is not None:
        final = _start_index(reach, cand, np.asarray(params.final_ras, float))
    centroid = ws.hematoma.centroid_ras()
    start_point = np.asarray(params.start_ras, float) if params.start_ras is not None else centroid
    alpha = reach.q[cand, 2].copy()
    width = 0.0
    q_all, tips_all = reach.q[cand], reach.tips_ras[cand]
    start_q = None if params.start_q is None else np.asarray(params.start_q, float)
    if start_q is not None:
        if start_q.shape != (3,) or not np.all(np.isfinite(start_q)):
            raise VCPPError(f"the start configuration must be three finite numbers beta1,beta2,alpha, got {params.start_q}")
        if not ws.robot.within_limits(start_q):
            raise VCPPError("the start configuration is outside the robot's joint limits")
    if params.planner == "vcpp":
        sub = np.arange(len(cand)) if final is None else np.delete(np.arange(len(cand)), final)
        if start_q is None:
            start = _start_index(reach, cand, start_point)
            if final is not None and final == start and len(cand) > 1:
                raise VCPPError("the final point is the start point: give a final point elsewhere in the hematoma")
            start_sub = int(np.nonzero(sub == start)[0][0])
            order_sub, alpha_sub, width = vcpp_order(ws, params, q_all[sub], tips_all[sub], start_sub)
            order = sub[order_sub]
            alpha[sub] = alpha_sub
        else:
            # the robot's current configuration leads the tour as a pseudo-voxel of its own
            tip0 = transform_points(ws.robot_to_ras, ws.robot.fk(start_q))
            q_ext = np.vstack([start_q, q_all[sub]])
            order_ext, alpha_ext, width = vcpp_order(ws, params, q_ext, np.vstack([tip0, tips_all[sub]]), 0)
            order = sub[order_ext[1:] - 1]
            alpha[sub] = alpha_ext[1:]
    else:
        order = layered_order(ws, reach, cand)
        if final is not None:
            order = order[order != final]
        # on-axis voxels keep the previous alpha (least actuator change), as in VCPP
        radial = ws.robot.tip_offset(reach.q[cand])
        axis = _on_axis(radial)
        prev = alpha[order[0]] if start_q is None else start_q[2]
        for i in order:
            if axis[i]:
                alpha[i] = prev
            prev = alpha[i]
    if final is not None:
        order = np.append(order, final)
        if _on_axis(ws.robot.tip_offset(reach.q[cand[final]])):
            alpha[final] = alpha[order[-2]] if len(order) > 1 else alpha[final]
    q = reach.q[cand].copy()
    q[:, 2] = alpha
    visits_q = q[order]
    tips = reach.tips_ras[cand[order]]
    voxels = reach.indices[cand[order]]
    kinds = ["visit"] * len(order)
    if start_q is None:
        kinds[0] = "start"
    else:
        visits_q = np.vstack([start_q, visits_q])
        tips = np.vstack([transform_points(ws.robot_to_ras, ws.robot.fk(start_q)), tips])
        voxels = np.vstack([[-1, -1, -1], voxels])
        kinds = ["start"] + kinds
    if final is not None and len(order) > 1:
        kinds[-1] = "final"
    out = _assemble(ws, params, visits_q, tips, voxels, kinds)
    if start_q is not None and not ws.valid(start_q[None])[0]:
        out.notes.append("the start configuration is not inside the allowed volume: the plan begins by "
                         "sheathing the inner tube; check the first move before executing it")
    out.shell_width_mm = width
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
              kinds: list[str]) -> Plan:
    """Insert vias where a move jumps too far or fails the motion check."""
    n = len(qv)
    ok = np.ones(max(n - 1, 0), dtype=bool)
    jump = np.zeros(max(n - 1, 0), dtype=bool)
    if n > 1:
        jump = np.linalg.norm(np.diff(tips, axis=0), axis=1) > params.jump_mm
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
