"""The aspiration plan's tail: what the coordinated sweep leaves, covered by suction stops in one tour.

What the passes of :mod:`.sweeps` leave lies along the rim of the reachable volume: the clot within
the suction radius beyond the outermost reachable tips (up to the full radius deep), which only a tip
near one particular rim voxel reaches. Growing a path into it move by move (the greedy path of
:mod:`.aspiration`) swept it at a tenth of the passes' rate and turned the inner tube back and forth
(16 full turns on case7 at a 3 mm suction radius). The tail is planned as a whole instead:

* **Stops**: a greedy set cover of what is left: each stop the reachable voxel centre whose suction
  ball holds the most still-unswept target voxels, until at most ``leave`` are left. A stop that
  sweeps one voxel counts too: the tour reaches it in a second or two, the greedy path did not.
* **Order**: around the axis in one turning direction, a sector at a time (an arc of the suction
  radius at the stops' median distance from the axis), up and down the axis in turn; then 2-opt on
  the move time at the velocity limits (the slowest joint sets the pace), where a move that the
  motion assembly will send through the retraction path (a tip jump over ``jump_mm`` or a failed
  motion check) costs that path.
* **Suction steps**: a stop whose moves in and out both leave the margin runs them with suction off
  and would sweep nothing; it gets a step of :data:`STEP_MM` inside the margin with suction on. The
  swept coverage counts a voxel once it lies within the suction radius of a suction-on tip sample
  (the metric's rule for every move), so the step sweeps the stop's ball as a pass would.

Measured against the greedy path alone after the same passes (the 14 shipped cases at 2 and 3 mm, see
docs/notes.md): faster on all 28 runs, the in-margin swept coverage within 0.2 points or more.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..jit import njit
from .interface import Candidates
from .metrics import moves_keep_margin
from .suction import SuctionGrid
from .workspace import Workspace

#: The suction step at a stop that is reached and left with suction off (mm of ``l1`` or ``l2``).
STEP_MM = 0.25
#: Rounds of 2-opt at most (each one pass over every stop; it ends when none improves).
TWO_OPT_ROUNDS = 60
#: 2-opt joins each stop only to this many of its nearest stops in move time (a longer move never pays).
NEIGHBOURS = 32


def cover_stops(cover: SuctionGrid, cand: Candidates, need: np.ndarray, is_target: np.ndarray,
                leave: int) -> np.ndarray:
    """Candidate indices of the stops: greedy set cover of the target voxels still marked in ``need``
    (padded flat mask, updated in place) by suction balls at reachable voxel centres, until at most
    ``leave`` target voxels are left or no ball holds one."""
    density = cover.density(np.nonzero(need & is_target)[0])
    cand_flat = cover.flat(np.clip(cover.nearest(cand.tips_ras), 0, cover.shape - 1))
    left = int(np.count_nonzero(need & is_target))
    stops = []
    while left > leave:
        here = density[cand_flat]
        k = int(np.argmax(here))
        if here[k] < 1:
            break
        vox = cover.swept_by(cand.tips_ras[k][None])
        got = vox[need[vox] & is_target[vox]]
        need[got] = False
        np.subtract.at(density, (got[:, None] - cover.dflat[None]).ravel(), 1)
        left -= len(got)
        stops.append(k)
    return np.array(stops, np.int64)


def sector_order(ws: Workspace, cand: Candidates, stops: np.ndarray, alpha0: float, radius_mm: float) -> np.ndarray:
    """``stops`` ordered around the axis from rotation ``alpha0`` (rad) in one direction, a sector at a
    time, the tips' position along the axis up and down in turn."""
    d = cand.radial[stops]
    off = d > 1e-6
    width = radius_mm / (float(np.median(d[off])) if off.any() else 1.0)
    sector = np.floor(np.mod(cand.q[stops, 2] - alpha0, 2 * np.pi) / width).astype(np.int64)
    z = ws.robot.fk(cand.q[stops])[:, 2]
    return stops[np.lexsort((np.where(sector % 2 == 0, z, -z), sector))]


@njit(cache=True)
def _edge_s(q, tips, l1, l2, on_axis, bad, i, j, v_beta, v_alpha, free, jump):  # pragma: no cover - compiled
    """Seconds of the move between nodes ``i`` and ``j``: direct at the velocity limits, or through the
    retraction path (sheath, move, unsheath) when it jumps too far or is known to fail the motion check."""
    da = q[j, 2] - q[i, 2]
    if free:
        da = (da + np.pi) % (2.0 * np.pi) - np.pi
    if on_axis[i] or on_axis[j]:
        da = 0.0
    rot = abs(da) / v_alpha
    n = q.shape[0]
    key = min(i, j) * n + max(i, j)
    known_bad = False
    if bad.shape[0] > 0:
        p = np.searchsorted(bad, key)
        known_bad = p < bad.shape[0] and bad[p] == key
    dist = np.sqrt(((tips[j] - tips[i]) ** 2).sum())
    if known_bad or dist > jump:
        return (l2[i] + l2[j]) / v_beta + max(abs(l1[j] - l1[i]) / v_beta, rot)
    return max(max(abs(q[j, 0] - q[i, 0]), abs(q[j, 1] - q[i, 1])) / v_beta, rot)


@njit(cache=True)
def _two_opt(order, neighbours, q, tips, l1, l2, on_axis, bad, v_beta, v_alpha, free, jump, rounds):  # pragma: no cover
    """2-opt on the open path ``order`` (node indices, the first fixed), tried between each node and its
    ``neighbours``: reverse the stretch after a node up to a neighbour wherever that shortens the total
    move time; at most ``rounds`` passes."""
    n = order.shape[0]
    pos = np.empty(n, np.int64)
    for p in range(n):
        pos[order[p]] = p
    for _ in range(rounds):
        improved = False
        for a in range(n - 1):
            i = order[a]
            for nb in neighbours[i]:
                b = pos[nb]
                if b <= a + 1:
                    continue
                i1 = order[a + 1]
                old = _edge_s(q, tips, l1, l2, on_axis, bad, i, i1, v_beta, v_alpha, free, jump)
                new = _edge_s(q, tips, l1, l2, on_axis, bad, i, nb, v_beta, v_alpha, free, jump)
                if b < n - 1:
                    j1 = order[b + 1]
                    old += _edge_s(q, tips, l1, l2, on_axis, bad, nb, j1, v_beta, v_alpha, free, jump)
                    new += _edge_s(q, tips, l1, l2, on_axis, bad, i1, j1, v_beta, v_alpha, free, jump)
                if new < old - 1e-9:
                    lo, hi = a + 1, b
                    while lo < hi:
                        order[lo], order[hi] = order[hi], order[lo]
                        pos[order[lo]] = lo
                        pos[order[hi]] = hi
                        lo += 1
                        hi -= 1
                    improved = True
        if not improved:
            break
    return order


def shortest_tour(ws: Workspace, q: np.ndarray, on_axis: np.ndarray, jump_mm: float) -> np.ndarray:
    """The order (indices into ``q``, the first kept first) that 2-opt finds from the given one; moves
    that fail the motion check are found after each run and costed as the retraction path in the next
    (three runs at most)."""
    robot = ws.robot
    q = np.ascontiguousarray(q, float)
    tips = np.ascontiguousarray(robot.fk(q))
    l1, l2 = (np.ascontiguousarray(x) for x in robot.lengths(q))
    on_axis = np.ascontiguousarray(on_axis, np.bool_)
    order = np.arange(len(q), dtype=np.int64)
    bad = np.zeros(0, np.int64)
    n = len(q)
    # neighbours by time: joint positions in seconds at the velocity limits, the rotation on a circle
    a = q[:, 2] / robot.v_alpha
    r_s = 1.0 / robot.v_alpha
    feats = np.c_[q[:, 0] / robot.v_beta, q[:, 1] / robot.v_beta, r_s * np.cos(q[:, 2]), r_s * np.sin(q[:, 2])]
    if not robot.free_rotation:
        feats = np.c_[feats[:, :2], a]
    k = min(NEIGHBOURS + 1, n)
    neighbours = np.ascontiguousarray(cKDTree(feats).query(feats, k=k)[1][:, 1:], dtype=np.int64)
    for _ in range(3):
        order = _two_opt(order, neighbours, q, tips, l1, l2, on_axis, bad, robot.v_beta, robot.v_alpha, robot.free_rotation,
                         float(jump_mm), TWO_OPT_ROUNDS)
        a, b = order[:-1], order[1:]
        near = np.linalg.norm(tips[b] - tips[a], axis=1) <= jump_mm
        fails = np.zeros(len(a), bool)
        fails[near] = ~ws.motions_valid(q[a[near]], q[b[near]])
        if not fails.any():
            break
        keys = np.minimum(a[fails], b[fails]) * n + np.maximum(a[fails], b[fails])
        new = np.setdiff1d(keys, bad)
        if not len(new):
            break
        bad = np.union1d(bad, new)
    return order


def suction_steps(ws: Workspace, q: np.ndarray) -> tuple[np.ndarray, int]:
    """``q`` (the first the configuration the tour starts from) with a suction step after every stop
    whose moves in and out both leave the margin: a move of :data:`STEP_MM` in ``l2`` inwards, or in
    ``l1``, that keeps the margin and passes the motion check. Returns the path and how many steps."""
    robot = ws.robot
    keeps = moves_keep_margin(ws, q[:-1], q[1:])
    arrive_off = ~keeps
    leave_off = np.append(~keeps[1:], True)
    need = np.nonzero(arrive_off & leave_off)[0] + 1  # stop indices into q
    if not len(need):
        return q, 0
    l1, l2 = robot.lengths(q[need])
    step = np.full(len(need), -1)
    tried = np.zeros((len(need), 3))
    for k, (d1, d2) in enumerate(((0.0, -STEP_MM), (-STEP_MM, 0.0), (STEP_MM, 0.0), (0.0, STEP_MM))):
        todo = np.nonzero(step < 0)[0]
        if not len(todo):
            break
        cand_q = robot.config(l1[todo] + d1, l2[todo] + d2, q[need[todo], 2])
        ok = robot.within_limits(cand_q)
        ok[ok] = moves_keep_margin(ws, q[need[todo[ok]]], cand_q[ok])
        ok[ok] = ws.motions_valid(q[need[todo[ok]]], cand_q[ok])
        tried[todo[ok]] = cand_q[ok]
        step[todo[ok]] = k
    has = step >= 0
    out = np.insert(q, need[has] + 1, tried[has], axis=0)
    return out, int(has.sum())


def cover_tour(ws: Workspace, cover: SuctionGrid, cand: Candidates, target: np.ndarray, swept: np.ndarray,
               start: np.ndarray, leave: int, jump_mm: float) -> tuple[np.ndarray, int, int]:
    """The tail (see the module docstring) from configuration ``start``: its waypoints (n, 3), the
    start first, how many stops and how many suction steps. ``target``: padded flat voxels to sweep;
    ``swept``: those already swept; the tour leaves at most ``leave`` of them."""
    is_target = np.zeros(cover.size, bool)
    is_target[target] = True
    need = is_target.copy()
    need[np.asarray(swept, np.int64)] = False
    stops = cover_stops(cover, cand, need, is_target, leave)
    start = np.asarray(start, float)
    if not len(stops):
        return start[None], 0, 0
    stops = sector_order(ws, cand, stops, float(start[2]), cover.radius)
    q = np.vstack([start[None], cand.q[stops]])
    on_axis = np.concatenate([[False], cand.on_axis[stops]])
    q = q[shortest_tour(ws, q, on_axis, jump_mm)]
    on_axis = ws.robot.tip_offset(q) < 1e-6
    for i in np.nonzero(on_axis)[0]:
        if i:
            q[i, 2] = q[i - 1, 2]  # a tip on the axis has no rotation of its own: do not turn
    q, n_steps = suction_steps(ws, q)
    return q, len(stops), n_steps
