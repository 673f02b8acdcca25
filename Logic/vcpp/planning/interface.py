"""What a planner is given and what it returns: the one interface every planner implements.

A planner (one module each, registered in :mod:`.registry`) gets the reachable voxels
(:class:`Candidates`) and returns its **stops** (:class:`Stops`): the configurations the tip goes
through, in order, with their tips and voxels, and which moves between them may run directly
whatever their length. The shared motion assembly (:mod:`.planner`) puts the start first, inserts
sheathed vias where a move is too long or fails the motion check, and makes the plan.

Planners that only order the candidate voxels (VCPP, the layered baseline) build their stops with
:func:`stops_in_order`, which also appends the final voxel when one was asked for.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Optional, Protocol

import numpy as np

from .. import defaults
from ..plan.document import PlannerParams


@dataclass
class Candidates:
    """The reachable voxels a planner orders, in the workspace's voxel order.

    ``q`` (n, 3) their IK configurations (mm, mm, rad), ``tips_ras`` (n, 3) their centres (RAS mm),
    ``voxel`` (n, 3) their planning-grid indices, ``radial`` (n,) each tip's distance from the entry
    axis (mm). ``start`` is the index of the first voxel (nearest the start point), or ``None`` when
    the plan starts from the robot's configuration ``start_q``; ``final`` the index of the voxel to
    end at, or ``None``. ``aspiration_radius_mm``: the suction radius a planner may plan for.
    """

    q: np.ndarray
    tips_ras: np.ndarray
    voxel: np.ndarray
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
class Stops:
    """A planner's answer: the configurations to go through, in order (the robot's start
    configuration, when the plan starts from one, excluded: the assembly puts it first).

    ``q`` (m, 3) configurations (mm, mm, rad), ``tips_ras`` (m, 3) their tips (RAS mm), ``voxel``
    (m, 3) the planning-grid voxel of each stop (its nearest, for stops that are not voxel
    centres), ``direct`` (m - 1,) the moves that run directly whatever their length (they are
    still motion-checked; ``None``: none), ``final`` whether the last stop is the requested final
    voxel, ``shell_width_mm`` the width of VCPP's shells where the planner used them, ``notes`` what
    the planner wants the user to know."""

    q: np.ndarray
    tips_ras: np.ndarray
    voxel: np.ndarray
    direct: Optional[np.ndarray] = None
    final: bool = False
    shell_width_mm: float = 0.0
    notes: list[str] = field(default_factory=list)

    def __len__(self) -> int:
        return len(self.q)


class Planner(Protocol):
    """What a registered planner provides."""

    name: str

    def plan_stops(self, ws, cand: Candidates, params: PlannerParams) -> Stops:
        """The stops covering ``cand`` in the workspace ``ws`` (see :class:`Stops`)."""
        ...


def keep_alpha_on_axis(order: np.ndarray, alpha: np.ndarray, on_axis: np.ndarray, alpha0: float) -> np.ndarray:
    """On-axis voxels keep the previous rotation (least actuator change); ``alpha0`` before the first."""
    alpha = alpha.copy()
    prev = alpha0
    for i in order:
        if on_axis[i]:
            alpha[i] = prev
        prev = alpha[i]
    return alpha


def stops_in_order(cand: Candidates, order: np.ndarray, alpha: np.ndarray, shell_width_mm: float = 0.0,
                   notes: Optional[list[str]] = None) -> Stops:
    """Stops at the candidate voxels ``order`` (the final voxel excluded: appended here when one was
    asked for), each with the rotation ``alpha[i]`` (rad) of its candidate."""
    order = np.asarray(order, np.int64)
    alpha = np.asarray(alpha, float)
    final = cand.final is not None
    if final:
        order = np.append(order[order != cand.final], cand.final)
        if cand.on_axis[cand.final] and len(order) > 1:  # no rotation of its own: keep the one before
            alpha = alpha.copy()
            alpha[cand.final] = alpha[order[-2]]
    q = cand.q[order].copy()
    q[:, 2] = alpha[order]
    return Stops(q, cand.tips_ras[order], cand.voxel[order], None, final and len(order) > 1, shell_width_mm,
                 list(notes or []))
