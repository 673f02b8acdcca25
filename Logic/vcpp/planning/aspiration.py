"""Aspiration-aware planning: passes and stops for the suction radius, not a stop at every voxel.

The suction clears a ball of radius ``r`` (the request's aspiration radius) around the tip along its
whole path, so the tip need not stop at every voxel centre, and a move sweeps as it goes. The plan:

* **The target** is what the voxel-by-voxel plan sweeps with the tip inside the margin: every
  hematoma voxel within ``r`` of a reachable voxel centre (the VCPP plan stops at all of them).
  VCPP's moves between neighbouring voxels also pass through in-margin voxels next to reachable
  ones that are not reachable themselves and sweep a little beyond the target from there (up to
  4 % of it on the small realistic phantoms): those voxels count in a greedy move's gain too, but
  the plan does not go on for them.
* **Passes** (:mod:`.sweeps`): helices about the axis, the tubes sliding and the inner tube turning
  at their limits together, cylinder by cylinder, inside the margin; they sweep half to four fifths
  of the target at the highest rate any move here has.
* **Stops for the rest** (:mod:`.cover_tour`): what the passes leave lies along the rim of the
  reachable volume; a set cover of it by suction balls at reachable voxel centres (on the rim also
  off them toward the rim, still inside the margin), with a suction step where a stop is reached and
  left outside the margin.
* **One order** (:mod:`.two_opt`): the passes (each run either way) and the stops together, by
  2-opt with kicks on the move time at the velocity limits from the plan's start.
* **Greedy moves for what is still left** (usually none or a few; the moves into suction steps and
  joins can leave a voxel): from the tour's end, each step the direct move to a reachable voxel
  centre within ``jump_mm`` that keeps the tip inside the margin and sweeps the most still-unswept
  voxels per second of motion; when none sweeps ``MIN_GAIN`` voxels, a relocation to the ball with
  the most clot per second of the move to it. The plan ends when at most ``LEAVE_FRACTION`` (0.5 %)
  of the hematoma's voxels of the target are left: the last ones would each need a stop of their own.
* **Joining.** Every waypoint but a pass's ends whose two neighbours can be joined by one direct
  move (inside the margin, within the jump limit, passing the motion check) without losing a swept
  target voxel is dropped.

Before the stops and the one order (a greedy path alone after axis-parallel passes, in their
boustrophedon order) the plans took 3.1-10.9x the sweep bound on the shipped cases at 2 and 3 mm
suction; now 1.3-2.7x, the in-margin sweep within 0.12 points of VCPP's or above it; at the 2 and 3 mm
margins with 2 mm suction 1.36-2.32x (docs/notes.md).

The motion assembly is the shared one (:mod:`.planner`): the passes run directly, other moves
within the jump limit that pass the motion check too, the rest go through sheathed vias.

Coverage here means the swept coverage (``swept_coverage`` in the metrics), computed from the
executed tip path by the same code for every planner; ``coverage`` (voxels stopped at) is
small by design.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from ..plan.document import PlannerParams
from ..robot.entry import transform_points
from .metrics import moves_keep_margin, tip_path_points
from .interface import Candidates, Stops
from .cover_tour import cover_tour
from .suction import SuctionGrid
from .sweeps import sweep_path
from .workspace import Workspace, motion_instants

#: Sample spacing along a move (mm): half a voxel, as the tip path's swept-coverage metric uses.
SAMPLE_MM = 0.5
#: Share of the hematoma's voxels of the target the path may leave: the tail of a greedy cover is
#: one stop per voxel or two (measured at 1.5 to 3 mm: swept coverage with the tip in the margin
#: within 0.53 percentage points of VCPP's on the seven phantoms, within 1 on the realistic ones
#: but the 5.5 ml real5 at 3 mm, 1.28 below; half of it leaves case7 at 3 mm 17.5x VCPP's stops).
LEAVE_FRACTION = 0.005
#: Candidate moves per step ranked by the unswept voxels near their end (a cheap first cut) ...
NEAR_END_CANDIDATES = 300
#: ... of which this many, ranked by the unswept voxels along the move, are counted exactly.
EXACT_CANDIDATES = 50
#: A step that would sweep fewer new target voxels than this relocates instead.
MIN_GAIN = 4
#: Moves are ranked by clot per second; a move shorter than this (s) counts as this long.
MIN_MOVE_S = 0.5


def move_tips(ws: Workspace, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """RAS tip samples of the synchronous move ``qa -> qb``, at most ``SAMPLE_MM`` apart."""
    return transform_points(ws.robot_to_ras, tip_path_points(ws.robot, np.stack([qa, qb]), SAMPLE_MM))


def move_inside(ws: Workspace, cover: SuctionGrid, qa: np.ndarray, qb: np.ndarray) -> tuple[bool, np.ndarray]:
    """Whether the move keeps the tip inside the margin-shrunk volume all the way (the rule of the
    plan's suction flags, :func:`.metrics.moves_keep_margin`), and its tip samples (RAS mm)."""
    return bool(moves_keep_margin(ws, qa[None], qb[None])[0]), move_tips(ws, qa, qb)


def sample_moves(ws: Workspace, cover: SuctionGrid, qa: np.ndarray, qb: np.ndarray, step: float):
    """The moves ``qa -> qb[i]`` sampled at most ``step`` mm apart: the samples' nearest voxels (padded
    flat indices), how many samples each move has, where each move's samples start, and whether each
    move keeps the tip inside the margin-shrunk volume at every sample."""
    robot = ws.robot
    qa = np.broadcast_to(qa, qb.shape)
    counts = np.maximum(motion_instants(robot, qa, qb, step), 2)
    qs, starts = robot.sample_moves(qa, qb, counts)
    samples = transform_points(ws.robot_to_ras, robot.fk(qs))
    ijk = cover.nearest(samples)
    in_grid = np.all((ijk >= 0) & (ijk < cover.shape), axis=1)
    inside = np.zeros(len(ijk), bool)
    inside[in_grid] = ws.tips.mask[tuple(ijk[in_grid].T)]
    return (cover.flat(np.clip(ijk, 0, cover.shape - 1)), counts, starts, np.logical_and.reduceat(inside, starts),
            samples)


def move_gains(ws: Workspace, cover: SuctionGrid, need: np.ndarray, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """How many voxels marked in ``need`` (padded flat) each move ``qa -> qb[i]`` sweeps, each counted
    once; -1 for a move whose tip leaves the margin-shrunk volume."""
    _, counts, _, _, samples = sample_moves(ws, cover, qa, qb, SAMPLE_MM)
    inside = moves_keep_margin(ws, np.broadcast_to(qa, qb.shape), qb)  # suction stays on all the way
    owner = np.repeat(np.arange(len(qb)), counts)
    keep = inside[owner]
    own, vox = cover.swept_by(samples[keep], owner[keep])  # each move's swept voxels once (the exact rule)
    gain = np.bincount(own[need[vox]], minlength=len(qb))
    gain[~inside] = -1
    return gain


def grow_path(ws: Workspace, cover: SuctionGrid, cand: Candidates, target: np.ndarray, leave: int,
              params: PlannerParams, extra: np.ndarray | None = None, start: np.ndarray | None = None,
              swept: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """The grown path (see the module docstring): waypoint configurations (n, 3), the first the start,
    and how many of its steps were relocations. ``target``: padded flat voxel indices, the path ends
    when at most ``leave`` of them are unswept; ``extra``: voxels that count in a move's gain too,
    but not in that end. ``start``: the configuration to grow
    from (default: the plan's start) and ``swept``: voxels swept before it (the coordinated sweep's)."""
    robot = ws.robot
    if start is not None:
        cur = np.asarray(start, float)
    else:
        cur = np.asarray(cand.start_q, float) if cand.start_q is not None else cand.q[cand.start]
    start_tip = transform_points(ws.robot_to_ras, robot.fk(cur[None]))[0]
    is_target = np.zeros(cover.size, bool)
    is_target[target] = True
    need = is_target.copy()  # voxels worth sweeping not swept yet
    if extra is not None:
        need[extra] = True
    density = cover.density(np.nonzero(need)[0])  # unswept voxels within the radius of each voxel

    def sweep(vox: np.ndarray) -> int:
        got = vox[need[vox]]
        need[got] = False
        np.subtract.at(density, (got[:, None] - cover.dflat[None]).ravel(), 1)
        return int(is_target[got].sum())

    cand_flat = cover.flat(np.clip(cover.nearest(cand.tips_ras), 0, cover.shape - 1))
    on_axis = cand.on_axis
    left = len(target) - sweep(cover.swept_by(start_tip[None]))
    if swept is not None and len(swept):
        left -= sweep(np.asarray(swept, np.int64))
    path, relocations = [cur], 0
    while left > leave:
        tip = transform_points(ws.robot_to_ras, robot.fk(cur[None]))[0]
        dist = np.linalg.norm(cand.tips_ras - tip, axis=1)
        near = np.nonzero((dist <= params.jump_mm) & (dist > 1e-6))[0]
        if len(near) > NEAR_END_CANDIDATES:
            near = near[np.argsort(-density[cand_flat[near]], kind="stable")[:NEAR_END_CANDIDATES]]
        qb = cand.q[near].copy()
        qb[on_axis[near], 2] = cur[2]  # a tip on the axis has no rotation of its own: do not turn
        if len(near) > EXACT_CANDIDATES:
            flat, _, starts, inside, _ = sample_moves(ws, cover, cur, qb, 2 * SAMPLE_MM)
            estimate = np.where(inside, np.add.reduceat(density[flat], starts), -1)
            best = np.argsort(-estimate, kind="stable")[:EXACT_CANDIDATES]
            near, qb = near[best], qb[best]
        nxt = None
        if len(near):
            gain = move_gains(ws, cover, need, cur, qb)
            if gain.max() >= MIN_GAIN:
                t = robot.move_time(np.broadcast_to(cur, qb.shape), qb)
                # the most clot per second of motion (a move's time is mostly its rotation)
                rate = np.where(gain >= MIN_GAIN, gain / np.maximum(t, MIN_MOVE_S), -1.0)
                tries = list(np.argsort(-rate, kind="stable")[:10])
                for k in tries:
                    if gain[k] >= MIN_GAIN and ws.motions_valid(cur[None], qb[k][None])[0]:
                        nxt = qb[k]
                        break
        if nxt is not None:
            left -= sweep(cover.swept_by(move_tips(ws, cur, nxt)))
        else:
            here = density[cand_flat]
            if here.max() < 1:
                break
            # the ball with the most clot per second of the move to it
            here = np.where(here >= min(MIN_GAIN, here.max()), here, 0)
            t = robot.move_time(np.broadcast_to(cur, cand.q.shape), cand.q)
            k = int(np.argmax(here / np.maximum(t, MIN_MOVE_S)))
            nxt = cand.q[k].copy()
            if on_axis[k]:
                nxt[2] = cur[2]
            left -= sweep(cover.swept_by(cand.tips_ras[k][None]))
            relocations += 1
        cur = nxt
        path.append(cur)
    return np.array(path), relocations


def beyond_target(ws: Workspace, cover: SuctionGrid, cand: Candidates, target: np.ndarray) -> np.ndarray:
    """What VCPP's moves between neighbouring voxels sweep beyond the target (around the in-margin
    voxels next to a reachable one): worth sweeping too, but the path does not go on for it."""
    near = np.zeros(ws.tips.shape, bool)
    near[tuple(cover.voxels_of(cand.tips_ras).T)] = True
    near = ndimage.binary_dilation(near, np.ones((3, 3, 3), bool)) & ws.tips.mask
    return np.setdiff1d(cover.covered(np.argwhere(near)), target, assume_unique=True)


def moves_swept(ws: Workspace, cover: SuctionGrid, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """The voxels (padded flat) the moves ``qa[i] -> qb[i]`` sweep with suction on (the tip inside the margin)."""
    keeps = moves_keep_margin(ws, qa, qb) if len(qa) else np.zeros(0, bool)
    parts = [cover.swept_by(move_tips(ws, qa[i], qb[i])) for i in np.nonzero(keeps)[0]]
    return np.unique(np.concatenate(parts)) if parts else np.zeros(0, np.int64)


def sweep_swept(ws: Workspace, cover: SuctionGrid, q: np.ndarray) -> np.ndarray:
    """The voxels (padded flat) the moves of the path ``q`` sweep with suction on."""
    return moves_swept(ws, cover, q[:-1], q[1:])


def passes_swept(ws: Workspace, cover: SuctionGrid, passes: np.ndarray) -> np.ndarray:
    """The voxels the passes (waypoints (2 k, 3), entry and exit of each) sweep with suction on: the passes
    alone, not the moves between them (the tour orders the passes afresh; counting those moves left
    up to 13 voxels over the leave share to a slow greedy tail)."""
    return moves_swept(ws, cover, passes[0::2], passes[1::2])


def move_covers(ws: Workspace, cover: SuctionGrid, q: np.ndarray, tips: np.ndarray, jump_mm: float,
                direct: np.ndarray | None = None) -> list[np.ndarray]:
    """Per move of the path: the hematoma voxels (padded flat indices) it sweeps with the tip inside the
    margin if it runs directly (within ``jump_mm`` or marked ``direct``, passing the motion check);
    nothing for a move that will go through vias (they sweep elsewhere)."""
    runs = np.linalg.norm(tips[1:] - tips[:-1], axis=1) <= jump_mm
    if direct is not None:
        runs |= np.asarray(direct, bool)
    runs[runs] = ws.motions_valid(q[:-1][runs], q[1:][runs])
    keeps = moves_keep_margin(ws, q[:-1], q[1:])
    out = []
    for i in range(len(q) - 1):
        if not runs[i]:
            out.append(np.zeros(0, np.int64))
            continue
        # a move that leaves the margin runs with suction off: it sweeps nothing
        out.append(cover.swept_by(move_tips(ws, q[i], q[i + 1])) if keeps[i] else np.zeros(0, np.int64))
    return out


def first_joins(ws: Workspace, cover: SuctionGrid, q: np.ndarray, tips: np.ndarray, jump_mm: float,
                fixed: np.ndarray | None = None) -> dict:
    """For every waypoint ``k`` (not ``fixed``) the direct move ``k-1 -> k+1``, checked in one batch as
    :func:`prune_indices` checks a join: ``{(k-1, k+1): swept voxels}`` (padded flat) where it keeps the
    margin, jumps at most ``jump_mm`` and passes the motion check, ``None`` where not."""
    k = np.arange(1, len(q) - 1)
    if fixed is not None:
        k = k[~np.asarray(fixed, bool)[k]]
    a, b = k - 1, k + 1
    ok = np.linalg.norm(tips[b] - tips[a], axis=1) <= jump_mm
    ok[ok] = moves_keep_margin(ws, q[a[ok]], q[b[ok]])
    ok[ok] = ws.motions_valid(q[a[ok]], q[b[ok]])
    out: dict = {(int(x), int(y)): None for x, y in zip(a, b)}
    idx = np.nonzero(ok)[0]
    if len(idx):
        _, counts, _, _, samples = sample_moves(ws, cover, q[a[idx]], q[b[idx]], SAMPLE_MM)  # move_tips' samples
        starts, vox = cover.swept_each(samples, np.repeat(np.arange(len(idx)), counts), len(idx))
        for n, j in enumerate(idx):
            out[(int(a[j]), int(b[j]))] = np.sort(vox[starts[n]:starts[n + 1]])
    return out


def prune_waypoints(ws: Workspace, cover: SuctionGrid, q: np.ndarray, target: np.ndarray,
                    jump_mm: float) -> np.ndarray:
    """The waypoints :func:`prune_indices` keeps."""
    return q[prune_indices(ws, cover, q, target, jump_mm)]


def prune_indices(ws: Workspace, cover: SuctionGrid, q: np.ndarray, target: np.ndarray, jump_mm: float,
                  fixed: np.ndarray | None = None, direct: np.ndarray | None = None,
                  covers: list[np.ndarray] | None = None) -> np.ndarray:
    """Drop every waypoint whose neighbours can be joined directly without losing a target voxel.

    A waypoint ``k`` (not marked ``fixed``) goes when the move ``k-1 -> k+1`` jumps at most ``jump_mm``,
    keeps the tip in the margin-shrunk volume, passes the motion check, and sweeps every target voxel
    that only the two moves through ``k`` swept (with the tip inside the margin). Counts of how many
    moves sweep each voxel make each test local. ``direct`` (per move): moves that run directly whatever their length.
    ``covers``: :func:`move_covers` of ``q`` with ``direct`` where the caller has it already.
    Returns the indices of the waypoints kept."""
    n = len(q)
    if n < 3:
        return np.arange(n)
    tips = transform_points(ws.robot_to_ras, ws.robot.fk(q))
    is_target = np.zeros(cover.size, bool)
    is_target[target] = True
    seg = covers if covers is not None else move_covers(ws, cover, q, tips, jump_mm, direct)
    counts = np.zeros(cover.size, np.int32)
    for s in seg:
        counts[s] += 1
    nxt, prv = list(range(1, n + 1)), list(range(-1, n - 1))
    cover_of = {(i, i + 1): seg[i] for i in range(n - 1)}
    alive = np.ones(n, bool)
    joins = first_joins(ws, cover, q, tips, jump_mm, fixed)  # most joins are tried with the first neighbours
    for _ in range(3):
        changed = False
        k = nxt[0]
        while k < n - 1:
            a, b = prv[k], nxt[k]
            if fixed is not None and fixed[k]:
                k = b
                continue
            old1, old2 = cover_of[(a, k)], cover_of[(k, b)]
            if (a, b) in joins:
                new = joins[(a, b)]  # None: the join leaves the margin, jumps too far or fails the motion check
                ok = new is not None
            else:
                ok = np.linalg.norm(tips[b] - tips[a]) <= jump_mm
                if ok:
                    ok, path = move_inside(ws, cover, q[a], q[b])
                if ok:
                    ok = bool(ws.motions_valid(q[a][None], q[b][None])[0])
                new = cover.swept_by(path) if ok else None
            if ok:
                both = np.union1d(old1, old2)
                only_here = both[(counts[both] - np.isin(both, old1) - np.isin(both, old2) <= 0) & is_target[both]]
                ok = bool(np.isin(only_here, new, assume_unique=True).all())
            if ok:
                counts[old1] -= 1
                counts[old2] -= 1
                counts[new] += 1
                cover_of[(a, b)] = new
                nxt[a], prv[b] = b, a
                alive[k] = False
                changed = True
            k = b
        if not changed:
            break
    return np.nonzero(alive)[0]


class AspirationPlanner:
    """Helical passes and suction stops for what they leave, in the quickest order 2-opt finds, then greedy
    moves for anything still left (see the module docstring)."""

    name = "aspiration"
    dwells = False  # the path sweeps while it moves: a stop buys nothing

    def plan_stops(self, ws: Workspace, cand: Candidates, params: PlannerParams) -> Stops:
        cover = SuctionGrid(ws.hematoma, cand.aspiration_radius_mm)
        target = cover.covered(cover.voxels_of(cand.tips_ras))
        leave = int(LEAVE_FRACTION * ws.hematoma.voxels)
        extra = beyond_target(ws, cover, cand, target)
        # the coordinated sweep's passes and the suction stops for what they leave, in one order
        # (cover_tour), then greedy moves from its end for what its moves did not sweep
        passes = sweep_path(ws, cand, cand.aspiration_radius_mm)
        start = cand.start_q if cand.start_q is not None else cand.q[cand.start]
        q, is_pass, is_step, n_stops = cover_tour(ws, cover, cand, target, passes_swept(ws, cover, passes), passes,
                                                  start, leave, params.jump_mm)
        n_steps = int(is_step.sum())
        tips = transform_points(ws.robot_to_ras, ws.robot.fk(q))
        covers = move_covers(ws, cover, q, tips, params.jump_mm, is_pass)
        swept = np.unique(np.concatenate(covers)) if covers else np.zeros(0, np.int64)
        grown, relocations = grow_path(ws, cover, cand, target, leave, params, extra, start=q[-1], swept=swept)
        if len(grown) > 1:  # the greedy moves' covers, after the tour's (each move's computed once)
            covers += move_covers(ws, cover, grown, transform_points(ws.robot_to_ras, ws.robot.fk(grown)),
                                  params.jump_mm)
        q = np.vstack([q, grown[1:]])
        is_pass = np.concatenate([is_pass, np.zeros(len(grown) - 1, bool)])
        fixed = np.zeros(len(q), bool)
        fixed[0] = True
        fixed[:-1] |= is_pass
        fixed[1:] |= is_pass  # the passes' ends stay: a pass is one move
        kept = prune_indices(ws, cover, q, target, params.jump_mm, fixed=fixed, direct=is_pass, covers=covers)
        q, direct = q[kept], is_pass[kept[:-1]] & (np.diff(kept) == 1)
        if cand.start_q is not None:  # the plan puts the robot's configuration first itself
            q, direct = q[1:], direct[1:]  # (nothing left to do: no stops, the plan is the start alone)
        tips = transform_points(ws.robot_to_ras, ws.robot.fk(q))
        ijk = np.clip(cover.nearest(tips), 0, np.array(ws.hematoma.shape) - 1)
        # a pass is long by design (it runs directly); every move is still motion-checked
        how = (f"{len(passes) // 2} passes of the coordinated sweep and {n_stops} suction stops ({n_steps} with a "
               f"suction step of their own) in one order")
        if len(grown) > 1:
            how += f", then {len(grown) - 1} greedy moves ({relocations} of them relocations),"
        notes = [f"aspiration planner: {how} sweep the {len(target)} voxels within {cand.aspiration_radius_mm:g} mm "
                 f"of a reachable tip but for at most {leave}; {len(q)} waypoints after joining"]
        return Stops(q, tips, ijk, direct=direct if len(q) else None, notes=notes)
