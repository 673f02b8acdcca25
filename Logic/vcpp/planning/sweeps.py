"""Coordinated sweeps: passes that keep the tip moving at full speed through unswept clot.

The reachable tips lie on cylinders about the entry axis, one per exposed curved length ``l2``
(radius ``d(l2)``). A move that slides both tubes together at ``v`` and turns the inner tube at its
limit ``v_alpha`` at the same time (``l2`` fixed) takes the tip along a helix on its cylinder at
``sqrt(v^2 + (d v_alpha)^2)``: faster than the tubes alone wherever the tip is off the axis (by 16 %
at 10 mm, 33 % at 15 mm for the paper's tube), every joint but ``l2`` at its limit. The sweep works
cylinder by cylinder with such helices:

* **Cylinders** ``d_k = k s`` with ``s`` = :data:`SPACING` x the suction radius (the first the axis
  itself, one straight line); on each, parallel helices ``s`` apart (measured across them on the
  unrolled cylinder), rising ``v / v_alpha`` mm of ``l1`` per radian. Where the rotation has a range
  (not free), the lines run parallel to the axis instead (``l1`` alone), so that no pass leaves it.
* **Passes** are the stretches of a helix along which the tip stays inside the margin-shrunk volume
  and the robot stays valid (limits, tube inside the allowed volume, obstacles), by the suction
  rule of :func:`.metrics.moves_keep_margin` (a quarter voxel apart, each sample's cube inside): one
  synchronous move between its two ends (linear in joint space, so the robot executes exactly the
  checked helix).
* **Order**: 2-opt on the time of the moves between passes (:mod:`.two_opt`, each pass run either
  way; no jump limit: these moves are direct and motion-checked), from the plan's start. (The
  boustrophedon it replaced, lines in one turning direction per cylinder, turned the inner tube a
  full turn per cylinder, 43 s whatever its radius; 2-opt took the moves between passes from 1.8 to
  1.1 min on case7 at a 3 mm radius and from 16.4 to 4.3 min on real1 at 2 mm.)

Helices against axis-parallel lines (the 14 shipped cases at 2 and 3 mm margins, 2 mm suction): the
time over the sweep bound 2.52 -> 2.43 (geometric mean), better on 23 of 28, the swept coverage
within 0.2 points; a helix at half the rotation limit 2.46.

What the passes leave (the clot beyond their ends, pieces between lines near the volume's edges) is
swept by the suction stops of :mod:`.cover_tour`.
"""

from __future__ import annotations

import numpy as np

from .interface import Candidates
from .metrics import moves_keep_margin, tips_keep_margin
from .two_opt import ordered_path, shortest_order
from .workspace import Workspace

#: Line spacing over the suction radius: sqrt(2) leaves no gap between four lines' balls. Wider
#: leaves gaps that the tail's suction stops fill: with them (axis-parallel lines), 1.7 was quicker
#: than 1.3, 1.5, 1.9 and 2.1 over the 14 shipped cases at 2 and 3 mm suction (geometric mean of the
#: time over the bound 2.63 against 2.84, 2.74, 2.71, 2.70), for the same swept coverage within 0.1
#: points; with helices 1.5 and 1.9 came within 1 % of 1.7 either way.
SPACING = 1.7
#: A pass shorter than this (mm of ``l1``) is left to the suction stops: a short line costs its moves.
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


def helix_pitch(robot) -> float:
    """Rotation per mm of ``l1`` (rad/mm) of the sweep's helices: both joints at their limits, or 0 (lines
    parallel to the axis) where the rotation has a range."""
    return robot.v_alpha / robot.v_beta if robot.alpha_range is None else 0.0


def passes_on_cylinder(ws: Workspace, d_mm: float, alphas: np.ndarray, l1_range: tuple[float, float],
                       turn: float = 0.0) -> list:
    """The passes on the cylinder of radius ``d_mm`` along the helices ``alpha = alphas[j] + turn (l1 -
    l1_range[0])`` (rad; ``turn`` in rad/mm, 0: lines parallel to the axis): ``(alpha_start, alpha_end,
    l1_start, l1_end, l2)`` (rad, rad, mm, mm, mm) per stretch of consecutive valid samples, in line
    order."""
    robot = ws.robot
    k = robot.kappa
    if d_mm * k >= 2.0:
        return []
    l2 = float(np.arccos(1.0 - k * d_mm) / k)
    if d_mm < 1e-9:
        alphas, turn = alphas[:1], 0.0  # the axis: one straight line, its rotation free
    if l2 > robot.Lc:
        return []
    lo, hi = l1_range
    if hi - lo < MIN_PASS_MM:
        return []
    step = ws.hematoma.voxel_size / 4  # the suction rule's sampling (metrics.moves_keep_margin)
    stretch = float(np.hypot(1.0, turn * d_mm))  # tip mm per mm of l1 along the helix
    l1 = np.linspace(lo, hi, int(np.ceil((hi - lo) * stretch / step)) + 1)
    L1, A0 = np.meshgrid(l1, alphas, indexing="ij")  # (samples, lines)
    q = robot.config(L1.ravel(), np.full(L1.size, l2), (A0 + turn * (L1 - lo)).ravel())
    ok = tips_keep_margin(ws, q)
    ok[ok] = ws.valid(q[ok])
    ok = ok.reshape(L1.shape)
    found = []
    for j in range(len(alphas)):
        col = np.concatenate([[False], ok[:, j], [False]])
        edges = np.nonzero(np.diff(col.astype(np.int8)))[0]
        for s, e in zip(edges[::2], edges[1::2]):
            found.append([j, float(l1[s]), float(l1[e - 1])])

    def at(j, l1_mm):
        return alphas[j] + turn * (l1_mm - lo)

    # the suction rule on the pass as the robot runs it (its own samples): trim the ends until it holds
    out = []
    trim = step / stretch
    for _ in range(4):
        found = [f for f in found if f[2] - f[1] >= MIN_PASS_MM]
        if not found:
            break
        j = np.array([f[0] for f in found])
        la, lb = np.array([f[1] for f in found]), np.array([f[2] for f in found])
        qa = robot.config(la, np.full(len(found), l2), at(j, la))
        qb = robot.config(lb, np.full(len(found), l2), at(j, lb))
        keeps = moves_keep_margin(ws, qa, qb)
        out += [(jj, a, b) for (jj, a, b), kk in zip(found, keeps) if kk]
        found = [[jj, a + trim, b - trim] for (jj, a, b), kk in zip(found, keeps) if not kk]
    # the trimmed passes were found in later rounds: back into line order
    return [(float(at(j, la)), float(at(j, lb)), la, lb, l2) for j, la, lb in sorted(out)]


def sweep_path(ws: Workspace, cand: Candidates, radius_mm: float) -> np.ndarray:
    """The coordinated sweep's waypoints (n, 3) (see the module docstring): each pass's two ends, the
    passes in the order 2-opt finds from the plan's start; empty when no pass is long enough."""
    robot = ws.robot
    s = SPACING * radius_mm
    if len(cand) == 0 or s <= 0:
        return np.zeros((0, 3))
    turn = helix_pitch(robot)
    l1c, _ = robot.lengths(cand.q)
    # the stretch of the axis the reachable tips span, with a margin of one line spacing
    l1_range = (max(0.0, float(l1c.min()) - s), min(float(robot.Ls2), float(l1c.max()) + s))
    start_q = cand.start_q if cand.start_q is not None else cand.q[cand.start]
    alpha0 = float(start_q[2])
    waypoints: list[np.ndarray] = []
    for d in cylinder_radii(float(cand.radial.max()), s):
        # helices s apart across them: along the circumference s / cos(helix angle) apart
        cos_t = 1.0 / np.hypot(1.0, turn * d)
        n_lines = max(1, int(np.ceil(2 * np.pi * d * cos_t / s))) if d > 0 else 1
        band = np.abs(cand.radial - d) <= s
        if not band.any():
            continue
        # the lines that come near a reachable tip of this cylinder's band (the others are empty):
        # each tip against each line at the tip's own l1
        alphas = alpha0 + 2 * np.pi * np.arange(n_lines) / n_lines
        line_at_tip = alphas[None, :] + turn * (l1c[band][:, None] - l1_range[0])
        rel = np.mod(cand.q[band, 2][:, None] - line_at_tip + np.pi, 2 * np.pi) - np.pi
        near = np.any(np.abs(rel) * d * cos_t <= s, axis=0) if d > 0 else np.ones(1, bool)
        if not near.any():
            continue
        for a_start, a_end, la, lb, l2 in passes_on_cylinder(ws, d, in_alpha_range(robot, alphas[near]), l1_range,
                                                             turn):
            waypoints.append(robot.config(np.array(la), np.array(l2), np.array(a_start)).reshape(3))
            waypoints.append(robot.config(np.array(lb), np.array(l2), np.array(a_end)).reshape(3))
    if not waypoints:
        return np.zeros((0, 3))
    # the quickest order of the passes, each run either way, from the start (the first piece, kept)
    ends = np.concatenate([np.repeat(np.asarray(start_q, float)[None, None], 2, axis=1),
                           np.array(waypoints).reshape(-1, 2, 3)])
    order, flipped = shortest_order(ws, ends, np.zeros(ends.shape[:2], bool), np.inf)
    return ordered_path(ends, order, flipped)[2:]
