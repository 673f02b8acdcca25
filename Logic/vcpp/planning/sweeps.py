"""Coordinated sweeps: passes that keep the tip moving at full speed through unswept clot.

At the paper's velocity limits the rotation is what takes the time: a tip ``d`` mm from the entry
axis turns at ``d * v_alpha`` mm/s (``v_alpha = v / r``), slower than the tubes' ``v`` wherever
``d < r``. A move that only translates both tubes together (``l2`` and ``alpha`` fixed) takes the tip
parallel to the axis at the full ``v``. The reachable tips lie on cylinders about the axis, one per
exposed curved length ``l2`` (radius ``d(l2)``), so the sweep works cylinder by cylinder:

* **Cylinders** ``d_k = k s`` with ``s`` = :data:`SPACING` x the suction radius (the first the axis
  itself, one line); on each, lines parallel to the axis ``s`` apart along the circumference
  (``2 pi d_k / s`` of them): a square lattice of lines ``s`` apart in the robot's cylindrical
  coordinates, every point of the reachable volume within ``s / sqrt(2)`` of one.
* **Passes** are the stretches of a line along which the tip stays inside the margin-shrunk volume
  and the robot stays valid (limits, tube inside the allowed volume, obstacles), by the suction
  rule of :func:`.metrics.moves_keep_margin` (a quarter voxel apart, each sample's cube inside): a
  move of ``l1`` alone between its two ends (linear in joint space, so the robot executes exactly
  the checked straight line).
* **Order**: the lines of a cylinder in one turning direction, up and down the axis in turn
  (boustrophedon), the next cylinder in the other direction; then 2-opt on the time of the moves
  between passes (:mod:`.two_opt`, each pass run either way; no jump limit: these moves are direct and
  motion-checked). The boustrophedon alone turns the inner tube a full turn per cylinder (43 s,
  whatever its radius), and its moves between fragmented passes of an irregular clot slide far:
  2-opt took them from 1.8 to 1.1 min on case7 at a 3 mm radius and from 16.4 to 4.3 min on real1 at
  2 mm. The move from one pass to the next changes every joint at once (rotation while the tubes
  slide), at the slowest joint's pace.

What the lattice leaves (the clot beyond the ends of passes, pieces between lines near the volume's
edges) is swept afterwards by the greedy moves of :mod:`.aspiration`.
"""

from __future__ import annotations

import numpy as np

from ..robot.entry import transform_points
from .interface import Candidates
from .metrics import _cube_inside, moves_keep_margin
from .two_opt import ordered_path, shortest_order
from .workspace import Workspace

#: Line spacing over the suction radius: sqrt(2) leaves no gap between four lines' balls. Wider
#: leaves gaps that the tail's suction stops fill: with them, 1.7 was quicker than 1.3, 1.5, 1.9 and
#: 2.1 over the 14 shipped cases at 2 and 3 mm (geometric mean of the time over the bound 2.63 against
#: 2.84, 2.74, 2.71, 2.70), for the same swept coverage within 0.1 points.
SPACING = 1.7
#: A pass shorter than this (mm) is left to the greedy cleanup: a short line costs its turns.
MIN_PASS_MM = 1.0


def in_alpha_range(robot, alphas: np.ndarray) -> np.ndarray:
    """Rotations shifted by whole turns into the robot's range where one fits (free rotation: as given)."""
    if robot.alpha_range is None:
        return alphas
    lo, hi = robot.alpha_range
    shifted = alphas + 2 * np.pi * np.ceil((lo - alphas) / (2 * np.pi))
    return np.where(shifted <= hi, shifted, alphas)


def cylinder_radii(max_radial_mm: float, spacing_mm: float) -> np.ndarray:
    """Radii (mm) of the sweep's cylinders about the axis, up to the farthest reachable tip: the axis
    itself first (one line, no rotation), then one spacing apart."""
    n = int(np.floor(max_radial_mm / spacing_mm + 0.5)) + 1
    return np.arange(n) * spacing_mm


def passes_on_cylinder(ws: Workspace, d_mm: float, alphas: np.ndarray, l1_range: tuple[float, float]) -> list:
    """The passes on the cylinder of radius ``d_mm`` along the lines at rotations ``alphas`` (rad):
    ``(alpha, l1_start, l1_end, l2)`` (rad, mm, mm, mm) per stretch of consecutive valid samples, in line
    order."""
    robot = ws.robot
    k = robot.kappa
    if d_mm * k >= 2.0:
        return []
    l2 = float(np.arccos(1.0 - k * d_mm) / k)
    if d_mm < 1e-9:
        alphas = alphas[:1]  # the axis: one line, its rotation free
    if l2 > robot.Lc:
        return []
    lo, hi = l1_range
    if hi - lo < MIN_PASS_MM:
        return []
    step = ws.hematoma.voxel_size / 4  # the suction rule's sampling (metrics.moves_keep_margin)
    l1 = np.linspace(lo, hi, int(np.ceil((hi - lo) / step)) + 1)
    L1, A = np.meshgrid(l1, alphas, indexing="ij")  # (samples, lines)
    q = robot.config(L1.ravel(), np.full(L1.size, l2), A.ravel())
    ijk = ws.tips.ras_to_ijk_points(transform_points(ws.robot_to_ras, robot.fk(q)))
    ok = _cube_inside(np.ascontiguousarray(ijk), 0.5 * step / ws.tips.voxel_size, ws.tips.mask)
    ok[ok] = ws.valid(q[ok])
    ok = ok.reshape(L1.shape)
    found = []
    for j in range(len(alphas)):
        col = np.concatenate([[False], ok[:, j], [False]])
        edges = np.nonzero(np.diff(col.astype(np.int8)))[0]
        for s, e in zip(edges[::2], edges[1::2]):
            found.append([j, float(l1[s]), float(l1[e - 1])])
    # the suction rule on the pass as the robot runs it (its own samples): trim the ends until it holds
    out = []
    for _ in range(4):
        found = [f for f in found if f[2] - f[1] >= MIN_PASS_MM]
        if not found:
            break
        a = alphas[[f[0] for f in found]]
        qa = robot.config(np.array([f[1] for f in found]), np.full(len(found), l2), a)
        qb = robot.config(np.array([f[2] for f in found]), np.full(len(found), l2), a)
        keeps = moves_keep_margin(ws, qa, qb)
        out += [(j, la, lb) for (j, la, lb), k in zip(found, keeps) if k]
        found = [[j, la + step, lb - step] for (j, la, lb), k in zip(found, keeps) if not k]
    # the trimmed passes were found in later rounds: back into line order
    return [(float(alphas[j]), la, lb, l2) for j, la, lb in sorted(out)]


def sweep_path(ws: Workspace, cand: Candidates, radius_mm: float) -> np.ndarray:
    """The coordinated sweep's waypoints (n, 3) (see the module docstring), from the cylinder nearest the
    start outwards and then inwards; empty when no pass is long enough."""
    robot = ws.robot
    s = SPACING * radius_mm
    if len(cand) == 0 or s <= 0:
        return np.zeros((0, 3))
    l1c, _ = robot.lengths(cand.q)
    # the stretch of the axis the reachable tips span, with a margin of one line spacing
    l1_range = (max(0.0, float(l1c.min()) - s), min(float(robot.Ls2), float(l1c.max()) + s))
    radii = cylinder_radii(float(cand.radial.max()), s)
    start_q = cand.start_q if cand.start_q is not None else cand.q[cand.start]
    start_d = float(robot.tip_offset(np.asarray(start_q)[None])[0])
    first = int(np.argmin(np.abs(radii - start_d)))
    order = list(range(first, len(radii))) + list(range(first - 1, -1, -1))
    alpha0 = float(start_q[2])
    waypoints: list[np.ndarray] = []
    turn = 1.0
    up = True
    for k in order:
        d = radii[k]
        n_lines = max(1, int(np.ceil(2 * np.pi * d / s))) if d > 0 else 1
        # the lines that come near a reachable tip of this cylinder's band (the others are empty)
        band = np.abs(cand.radial - d) <= s
        if not band.any():
            continue
        alphas = alpha0 + turn * 2 * np.pi * np.arange(n_lines) / n_lines
        rel = np.mod(cand.q[band, 2][:, None] - alphas[None, :] + np.pi, 2 * np.pi) - np.pi
        near = np.any(np.abs(rel) * d <= s, axis=0) if d > 0 else np.ones(1, bool)
        alphas = alphas[near]
        if not len(alphas):
            continue
        # start the turn at the line nearest where the robot is (the previous cylinder's end)
        here = waypoints[-1][2] if waypoints else alpha0
        gap = np.mod(turn * (alphas - here), 2 * np.pi)
        alphas = alphas[np.argsort(gap, kind="stable")]
        passes = passes_on_cylinder(ws, d, in_alpha_range(robot, alphas), l1_range)
        for a, la, lb, l2 in passes:
            ends = (la, lb) if up else (lb, la)
            for l1 in ends:
                waypoints.append(robot.config(np.array(l1), np.array(l2), np.array(a)).reshape(3))
            up = not up
        turn = -turn
    if not waypoints:
        return np.zeros((0, 3))
    # the quickest order of the passes, each run either way, from the start (the first piece, kept)
    ends = np.concatenate([np.repeat(np.asarray(start_q, float)[None, None], 2, axis=1),
                           np.array(waypoints).reshape(-1, 2, 3)])
    order, flipped = shortest_order(ws, ends, np.zeros(ends.shape[:2], bool), np.inf)
    return ordered_path(ends, order, flipped)[2:]
