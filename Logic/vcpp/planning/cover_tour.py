"""The aspiration plan's tail: what the coordinated sweep leaves, covered by suction stops in one tour.

What the passes of :mod:`.sweeps` leave lies along the rim of the reachable volume: the clot within
the suction radius beyond the outermost reachable tips (up to the full radius deep), which only a tip
near one particular rim voxel reaches. Growing a path into it move by move (the greedy path of
:mod:`.aspiration`) swept it at a tenth of the passes' rate and turned the inner tube back and forth
(16 full turns on case7 at a 3 mm suction radius). The tail is planned as a whole instead:

* **Stops**: a greedy set cover of what is left by suction balls at reachable voxel centres and, on the
  rim of the reachable set, at configurations off them (:data:`SHIFT_MM` in one or two joints, or
  :data:`CORNER_VOXELS` toward a voxel's edges and corners) that are still inside the margin by the
  rule every move is held to: each stop the one whose ball holds the most still-unswept target
  voxels, until none is left. A stop that sweeps one voxel counts too: the tour reaches
  it in a second or two, the greedy path did not. The shifted stops are what the deepest of the rim
  needs: a voxel the suction radius beyond the outermost reachable centre is in a centre's ball only
  from its own nearest one.
* **Order**: around the axis in one turning direction, a sector at a time (an arc of the suction
  radius at the stops' median distance from the axis), up and down the axis in turn; then 2-opt with
  kicks on the move time (:mod:`.two_opt`).
* **Moved stops** (:func:`relocate_stops`): then each stop goes, where its moves in and out get
  quicker, to the place whose ball holds every voxel no other stop's holds (a stop holding none of
  its own goes); then 2-opt and the moves once more (:data:`CYCLES`). 1.80 -> 1.70x the bound
  (geometric mean over the 14 shipped cases at 2 and 3 mm margins), the worst 2.48 -> 2.32, the
  in-margin sweep within -0.1 to +0.5 points of before.
* **The share left, spent on time** (:func:`drop_costly_stops`): the cover runs until nothing is left;
  in each cycle, after the moves, the stops whose own voxels cost the most seconds each go while at
  most ``leave`` voxels go in all (the greedy cover's last balls are cheap as often as not), each
  move costed as 2-opt costs it (a far stop's retractions count). 1.70 -> 1.66x the bound on the 28
  margin runs, better on all of them, the in-margin sweep -0.4 to +0.1 points.
* **Suction steps**: a stop whose moves in and out both leave the margin runs them with suction off
  and would sweep nothing; it gets a step of :data:`STEP_MM` (in a tube's length, of arc, or in two
  or three of them) inside the margin with suction on. The
  swept coverage counts a voxel once it lies within the suction radius of a suction-on tip sample
  (the metric's rule for every move), so the step sweeps the stop's ball as a pass would.

Measured against the greedy path alone after the same passes (the 14 shipped cases at 2 and 3 mm
suction, docs/notes.md): the time over the sweep bound 3.1-10.9 -> 2.5-7.5 with the stops in sector
order and 2-opt, 2.1-6.3 with the passes in the same order, faster on every one of the 28 runs for
the same in-margin swept coverage or more (within 0.2 points). Since then (helices, shifted stops,
kicks, moved stops, the share spent on time) 1.3-2.7 on those runs (benchmarks/README.md).
"""

from __future__ import annotations

import heapq

import numpy as np
from scipy import ndimage
from scipy.spatial import cKDTree

from ..robot.entry import transform_points
from .interface import Candidates
from .metrics import moves_keep_margin, tips_keep_margin
from .suction import SuctionGrid
from .two_opt import moves_seconds, path_seconds, shortest_order
from .workspace import Workspace

#: The suction step at a stop that is reached and left with suction off (mm of ``l1``, ``l2`` or arc).
STEP_MM = 0.25
#: How far a stop may sit off a reachable voxel centre on the rim (mm of ``l1``, of ``l2``, or of arc in
#: the rotation, in one of them or two at once), where it is still inside the margin by the rule every
#: move is held to (its cube's corners in margin voxels: up to 0.375 voxel past a centre). Over the 14
#: shipped cases at 2 and 3 mm margins, one joint at a time, the time over the bound went 2.43 -> 2.09
#: (geometric mean), the worst 3.51 -> 3.18, with 0.2 mm no change (the ball's lattice counts do not
#: move), 0.3 mm 2.14; two at once as well (and the kicked 2-opt) 1.95 -> 1.86, the worst 2.95 -> 2.61.
SHIFT_MM = 0.35
#: How far (voxels, along each image axis) a stop may sit off a rim voxel's centre toward a neighbour
#: outside the reachable set: the cube rule's limit (0.375 voxel) but a hair. With the joint shifts,
#: 1.86 -> 1.80, the worst 2.61 -> 2.54 (the deepest rim lies toward a voxel's edges and corners).
CORNER_VOXELS = 0.37
#: Stop candidates whose balls are found at once (the search's scratch: about 1 kB each at 2 mm).
COUNT_CHUNK = 20000
#: Rounds of 2-opt and moving the stops (a third: no change on the 28 runs).
CYCLES = 2
#: Places tried per moved stop, quickest first (24: no change).
TRIES = 8


def _offsets(most: int) -> np.ndarray:
    """The unit offsets (n, 3) in {-1, 0, 1} with 1 to ``most`` of them not 0 (of a voxel, or of ``l1``,
    ``l2`` and the rotation): with 3, toward the 26 faces, edges and corners of a cube about a point."""
    e = np.array(list(np.ndindex(3, 3, 3))) - 1
    nonzero = np.count_nonzero(e, axis=1)
    return e[(nonzero >= 1) & (nonzero <= most)]


def _joint_shifts(ws: Workspace, q: np.ndarray, radial: np.ndarray) -> np.ndarray:
    """Configurations :data:`SHIFT_MM` off ``q`` in ``l1``, ``l2`` or the rotation (arc at the tip offset
    ``radial``), one of them or two at once."""
    robot = ws.robot
    l1, l2 = robot.lengths(q)
    arc = SHIFT_MM / np.maximum(radial, SHIFT_MM)  # rad: SHIFT_MM of arc, at most a radian
    return np.vstack([robot.config(l1 + d1 * SHIFT_MM, l2 + d2 * SHIFT_MM, q[:, 2] + da * arc)
                      for d1, d2, da in _offsets(2)])  # 6 single, 12 paired


def _corner_shifts(ws: Workspace, voxel: np.ndarray, q: np.ndarray, mark: np.ndarray) -> np.ndarray:
    """Configurations with the tip :data:`CORNER_VOXELS` off each rim voxel's centre (``voxel``, image
    indices; ``q`` its configuration) toward each of its 26 neighbours outside the reachable ``mark``."""
    e = _offsets(3)
    nb = voxel[:, None, :] + e[None]
    inside = np.all((nb >= 0) & (nb < np.array(mark.shape)), axis=2)
    out = ~inside
    out[inside] = ~mark[tuple(nb[inside].T)]
    who, k = np.nonzero(out)
    ras = ws.hematoma.ijk_to_ras_points((voxel[who] + CORNER_VOXELS * e[k]).astype(float))
    shifted, ok = ws.robot.ik(transform_points(np.linalg.inv(ws.robot_to_ras), ras), alpha_ref=q[who, 2])
    return shifted[ok]


def stop_candidates(ws: Workspace, cand: Candidates) -> np.ndarray:
    """Where a stop may be (configurations (n, 3)): every reachable voxel centre, and for those on the rim
    of the reachable set (a face neighbour not reachable) configurations off it that stay inside the
    margin by the cube rule and valid (:func:`_joint_shifts`, :func:`_corner_shifts`): a stop there
    reaches deeper into the clot beyond the rim, where a ball at the centre only grazes it."""
    robot = ws.robot
    mark = np.zeros(ws.hematoma.shape, bool)
    mark[tuple(cand.voxel.T)] = True
    rim = np.nonzero((mark & ~ndimage.binary_erosion(mark, border_value=0))[tuple(cand.voxel.T)])[0]
    shifted = np.vstack([_joint_shifts(ws, cand.q[rim], cand.radial[rim]),
                         _corner_shifts(ws, cand.voxel[rim], cand.q[rim], mark)])
    shifted = shifted[robot.within_limits(shifted)]
    shifted = shifted[tips_keep_margin(ws, shifted)]
    return np.vstack([cand.q, shifted[ws.valid(shifted)]])


def cover_stops(ws: Workspace, cover: SuctionGrid, q: np.ndarray, need: np.ndarray, is_target: np.ndarray,
                leave: int) -> np.ndarray:
    """Indices into ``q`` (where stops may be) of the stops: greedy set cover of the target voxels still
    marked in ``need`` (padded flat mask, updated in place) by the suction balls at ``q`` (the exact rule),
    until at most ``leave`` target voxels are left or no ball holds one. Lazy: a ball's count is brought
    up to date only when it comes to the top (a count only falls)."""
    want = need & is_target
    if not want.any():
        return np.zeros(0, np.int64)
    tips = transform_points(ws.robot_to_ras, ws.robot.fk(q))
    # only the balls that hold something left are counted (the passes sweep most of the target)
    left_ras = ws.hematoma.ijk_to_ras_points(cover.centres(np.nonzero(want)[0]).astype(float))
    reach = cover.radius + 1e-9
    q_index = np.nonzero(cKDTree(left_ras).query(tips, distance_upper_bound=reach)[0] <= reach)[0]
    tips = tips[q_index]
    # each ball's voxels and count, a chunk of balls at a time, the voxels kept in 32 bits where the grid
    # allows (all at once in 64 bits: a 200 MB peak on a 150 ml clot)
    small = np.int32 if cover.size < 2 ** 31 else np.int64
    parts, sizes, counts = [], [], []
    for lo in range(0, len(tips), COUNT_CHUNK):
        chunk = tips[lo:lo + COUNT_CHUNK]
        at, flat = cover.swept_each(chunk, np.arange(len(chunk)), len(chunk))
        per = np.diff(at)
        counts.append(np.bincount(np.repeat(np.arange(len(chunk)), per)[want[flat]], minlength=len(chunk)))
        parts.append(flat.astype(small))
        sizes.append(per)
    vox = np.concatenate(parts) if parts else np.zeros(0, small)
    starts = np.concatenate([[0], np.cumsum(np.concatenate(sizes))]) if sizes else np.zeros(1, np.int64)
    counts = np.concatenate(counts) if counts else np.zeros(0, np.int64)
    heap = [(-int(c), i) for i, c in enumerate(counts) if c > 0]
    heapq.heapify(heap)
    left = int(np.count_nonzero(want))
    stops = []
    while heap and left > leave:
        _, i = heapq.heappop(heap)
        ball = vox[starts[i]:starts[i + 1]]
        now = int(np.count_nonzero(want[ball]))
        if now == 0:
            continue
        if heap and now < -heap[0][0]:
            heapq.heappush(heap, (-now, i))  # another ball holds more now: look again later
            continue
        want[ball] = False
        need[ball] = False
        left -= now
        stops.append(q_index[i])
    return np.array(stops, np.int64)


def sector_order(ws: Workspace, q: np.ndarray, alpha0: float, radius_mm: float) -> np.ndarray:
    """The order (indices into the stops ``q``) around the axis from rotation ``alpha0`` (rad) in one
    direction, a sector at a time, the tips' position along the axis up and down in turn."""
    d = ws.robot.tip_offset(q)
    off = d > 1e-6
    width = radius_mm / (float(np.median(d[off])) if off.any() else 1.0)
    sector = np.floor(np.mod(q[:, 2] - alpha0, 2 * np.pi) / width).astype(np.int64)
    z = ws.robot.fk(q)[:, 2]
    return np.lexsort((np.where(sector % 2 == 0, z, -z), sector))


def suction_steps(ws: Workspace, q: np.ndarray, is_pass: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``q`` (the first the configuration the path starts from) with a suction step after every waypoint
    whose moves in and out both leave the margin: a move of :data:`STEP_MM` in ``l2`` inwards, or in
    ``l1``, or of arc, or in two or three of them (a stop shifted to a voxel's corner may have no other
    way in), that keeps the margin and passes the motion check. ``is_pass`` (per move) marks the passes
    (a step never splits one: a pass keeps the margin). Returns the path, its ``is_pass`` and per
    waypoint whether it is a step."""
    robot = ws.robot
    keeps = moves_keep_margin(ws, q[:-1], q[1:])
    arrive_off = np.concatenate([[False], ~keeps])
    leave_off = np.append(~keeps, True)
    need = np.nonzero(arrive_off & leave_off)[0]  # waypoint indices into q
    if not len(need):
        return q, is_pass, np.zeros(len(q), bool)
    l1, l2 = robot.lengths(q[need])
    found = np.zeros(len(need), bool)
    steps = np.zeros((len(need), 3))
    arc = STEP_MM / np.maximum(robot.tip_offset(q[need]), STEP_MM)  # rad: STEP_MM of arc, at most a radian
    first = [(0, -1, 0), (-1, 0, 0), (1, 0, 0), (0, 1, 0), (0, 0, 1), (0, 0, -1)]  # l2 inwards first, l1, arc
    dirs = first + [tuple(d) for d in _offsets(3) if tuple(d) not in first]
    for d1, d2, da in dirs:
        todo = np.nonzero(~found)[0]
        if not len(todo):
            break
        trial = robot.config(l1[todo] + d1 * STEP_MM, l2[todo] + d2 * STEP_MM, q[need[todo], 2] + da * arc[todo])
        ok = robot.within_limits(trial)
        ok[ok] = moves_keep_margin(ws, q[need[todo[ok]]], trial[ok])
        ok[ok] = ws.motions_valid(q[need[todo[ok]]], trial[ok])
        steps[todo[ok]] = trial[ok]
        found[todo[ok]] = True
    at = need[found]
    is_step = np.insert(np.zeros(len(q), bool), at + 1, True)
    return np.insert(q, at + 1, steps[found], axis=0), np.insert(is_pass, at, False), is_step


def _exit(piece: np.ndarray) -> np.ndarray:
    """Where the robot leaves a piece of a tour: a stop's configuration, a pass's exit."""
    return piece if piece.ndim == 1 else piece[1]


def _entry(piece: np.ndarray) -> np.ndarray:
    """Where the robot reaches a piece of a tour: a stop's configuration, a pass's entry."""
    return piece if piece.ndim == 1 else piece[0]


def _stop_balls(ws: Workspace, cover: SuctionGrid, path: list, want: np.ndarray) -> tuple[list, np.ndarray]:
    """Per piece of the tour ``path``: the ``want`` voxels (padded flat) its stop's ball holds (None for a
    pass), and per voxel how many stops' balls hold it."""
    balls = [None] * len(path)
    at = [i for i, p in enumerate(path) if p.ndim == 1]
    if at:
        tips = transform_points(ws.robot_to_ras, ws.robot.fk(np.array([path[i] for i in at])))
        starts, flat = cover.swept_each(tips, np.arange(len(at)), len(at))
        for n, i in enumerate(at):
            ball = flat[starts[n]:starts[n + 1]]
            balls[i] = ball[want[ball]]
    count = np.zeros(cover.size, np.int32)
    for ball in balls:
        if ball is not None:
            count[ball] += 1
    return balls, count


def relocate_stops(ws: Workspace, cover: SuctionGrid, where: np.ndarray, path: list, want: np.ndarray,
                   jump_mm: float, rounds: int = 3) -> list:
    """The tour ``path`` (pieces in order: a configuration (3,) per stop, an entry and exit (2, 3) per
    pass and for the start) with each stop moved where its moves in and out are quicker: to the
    configuration of ``where`` whose ball holds every ``want`` voxel (padded flat mask) that no other
    stop's holds, the moves passing the jump limit and the motion check; dropped when there is no such
    voxel."""
    robot = ws.robot
    to_ras = ws.robot_to_ras
    w_tips = transform_points(to_ras, robot.fk(where))
    tree = cKDTree(w_tips)
    path = list(path)
    balls, count = _stop_balls(ws, cover, path, want)

    def seconds(a, c, b, has_b):  # the moves a[k] -> c[k] -> b[k] (where ``has_b``; else the path ends at c)
        return robot.move_time(a, c) + np.where(has_b, robot.move_time(c, b), 0.0)

    def around(i):  # the configurations before and after stop ``i`` (None after the path's end)
        return _exit(path[i - 1]), _entry(path[i + 1]) if i + 1 < len(path) else None

    for _ in range(rounds):
        # every stop's quicker places first (their moves checked in one batch), then taken one by one
        # where the stop's own voxels and its neighbours are still what they were
        at = [i for i in range(1, len(path)) if path[i].ndim == 1]
        if not at:
            break
        stop_q = np.array([path[i] for i in at])
        a_q = np.array([around(i)[0] for i in at])
        b_q = [around(i)[1] for i in at]
        has_b = np.array([b is not None for b in b_q])
        b_q = np.array([b if b is not None else s for b, s in zip(b_q, stop_q)])
        now = seconds(a_q, stop_q, b_q, has_b)
        owns = [balls[i][count[balls[i]] == 1] for i in at]
        sizes = np.array([len(o) for o in owns])
        # the places whose ball holds a stop's own voxels (near its first one, then all of them) and that are
        # quicker, the TRIES quickest of each stop
        some = np.nonzero(sizes)[0]
        alts = {}
        if len(some):
            centres = ws.hematoma.ijk_to_ras_points(cover.centres(np.concatenate([owns[j] for j in some])).astype(float))
            first = np.concatenate([[0], np.cumsum(sizes[some])[:-1]])
            near = tree.query_ball_point(centres[first], cover.radius + 1e-9, return_sorted=True)
            owner = np.repeat(np.arange(len(some)), [len(x) for x in near])
            alt = np.concatenate([np.array(x, np.int64) for x in near]) if len(owner) else np.zeros(0, np.int64)
            per = sizes[some][owner]  # each (stop, place) pair against each of the stop's own voxels
            pair = np.repeat(np.arange(len(owner)), per)
            vox = first[owner][pair] + np.arange(len(pair)) - np.repeat(np.cumsum(per) - per, per)
            inside = ((w_tips[alt[pair]] - centres[vox]) ** 2).sum(-1) <= cover.radius ** 2 + 1e-9
            holds = np.logical_and.reduceat(inside, np.cumsum(per) - per) if len(pair) else np.zeros(0, bool)
            j = some[owner]
            t = seconds(a_q[j], where[alt], b_q[j], has_b[j])
            keep = holds & (t < now[j] - 1e-9)
            j, alt, t = j[keep], alt[keep], t[keep]
            order = np.lexsort((t, j))
            j, alt = j[order], alt[order]
            rank = np.arange(len(j)) - np.searchsorted(j, j)
            for jj, k in zip(j[rank < TRIES], alt[rank < TRIES]):
                alts.setdefault(int(jj), []).append(int(k))
        offers = [(at[n], float(now[n]), np.array(alts.get(n, []), np.int64)) for n in range(len(at))
                  if not sizes[n] or n in alts]
        pairs = [(i, k, side) for i, _, alt in offers for k in alt for side in (0, 1)]
        pairs = [(i, k, side) for i, k, side in pairs if around(i)[side] is not None]
        ok = {}
        if pairs:
            x = np.array([around(i)[side] for i, _, side in pairs])
            y = where[np.array([k for _, k, _ in pairs])]
            fine = ws.moves_run_directly(x, y, jump_mm)
            ok = {key[:2]: ok.get(key[:2], True) and bool(f) for key, f in zip(pairs, fine)}
        changed = False
        drop = set()
        moved = set()
        for i, now, alt in offers:
            if i - 1 in moved or i + 1 in moved or i - 1 in drop:
                continue  # a neighbour changed: the next round looks again
            mine = balls[i][count[balls[i]] == 1]
            if not len(mine):
                a, b = around(i)
                joined = b is None or (float(robot.move_time(a, b)) <= now + 1e-9 and ws.moves_run_directly(a, b, jump_mm)[0])
                if joined:  # the move that replaces its two runs directly (no retraction path)
                    count[balls[i]] -= 1
                    drop.add(i)
                    changed = True
                continue
            for k in alt:
                if not ok.get((i, k), False):
                    continue
                ball = cover.swept_by(w_tips[k][None])
                ball = ball[want[ball]]
                if np.isin(mine, ball).all():  # the exact rule (the distances above are its prefilter)
                    count[balls[i]] -= 1
                    count[ball] += 1
                    path[i], balls[i] = where[k], ball
                    moved.add(i)
                    changed = True
                    break
        if drop:
            keep = [j for j in range(len(path)) if j not in drop]
            path, balls = [path[j] for j in keep], [balls[j] for j in keep]
        if not changed:
            break
    return path


def drop_costly_stops(ws: Workspace, cover: SuctionGrid, path: list, want: np.ndarray, leave: int,
                      jump_mm: float) -> list:
    """The tour ``path`` (pieces as :func:`relocate_stops` takes them) without the stops whose own voxels
    (``want`` voxels, padded flat mask, that no other stop's ball holds) cost the most seconds of motion
    each, while at most ``leave`` of the ``want`` voxels are in no stop's ball: the share the plan may
    leave spent where it saves the most time, not on the greedy cover's last balls. Each move is costed
    as 2-opt costs it (:func:`.two_opt.moves_seconds`: a move that jumps too far or fails the motion check
    runs through the retraction path), so dropping a stop far off saves its two retractions."""
    at = [i for i in range(1, len(path)) if path[i].ndim == 1]
    if not at:
        return path
    balls, count = _stop_balls(ws, cover, path, want)
    budget = leave - int(np.count_nonzero(want & (count == 0)))  # what the stops leave already
    prv = list(range(-1, len(path) - 1))
    nxt = list(range(1, len(path) + 1))
    seconds = {}  # (from piece, to piece) -> seconds of the move, as 2-opt costs it

    def move_s(pairs):  # the seconds of the moves between pieces (j, k), exit of j to entry of k
        todo = [pk for pk in pairs if pk not in seconds]
        if todo:
            t = moves_seconds(ws, np.array([_exit(path[j]) for j, _ in todo]),
                              np.array([_entry(path[k]) for _, k in todo]), jump_mm)
            seconds.update(zip(todo, t))
        return [seconds[pk] for pk in pairs]

    def offer(i):  # (seconds saved per own voxel, own voxels, seconds saved) of dropping stop i
        own = int(np.count_nonzero(count[balls[i]] == 1))
        a, b = prv[i], nxt[i]
        if b >= len(path):
            saved = move_s([(a, i)])[0]
        else:
            t_in, t_out, t_join = move_s([(a, i), (i, b), (a, b)])
            saved = t_in + t_out - t_join
        return saved / max(own, 0.5), own, saved

    # every stop's three moves in one batch first (the motion checks), then one by one as neighbours change
    move_s([(prv[i], i) for i in at] + [(i, nxt[i]) for i in at if nxt[i] < len(path)]
           + [(prv[i], nxt[i]) for i in at if nxt[i] < len(path)])
    heap = []
    for i in at:
        rate, own, saved = offer(i)
        if saved > 0 and own <= budget:
            heap.append((-rate, i))
    heapq.heapify(heap)
    dropped = set()
    while heap:
        _, i = heapq.heappop(heap)
        if i in dropped:
            continue
        rate, own, saved = offer(i)
        if saved <= 0 or own > budget:
            continue
        if heap and rate < -heap[0][0] - 1e-12:
            heapq.heappush(heap, (-rate, i))  # its neighbours or voxels changed: look again later
            continue
        count[balls[i]] -= 1
        budget -= own
        dropped.add(i)
        a, b = prv[i], nxt[i]
        nxt[a] = b
        if b < len(path):
            prv[b] = a
    return [p for j, p in enumerate(path) if j not in dropped]


def cover_tour(ws: Workspace, cover: SuctionGrid, cand: Candidates, target: np.ndarray, swept: np.ndarray,
               passes: np.ndarray, start: np.ndarray, leave: int, jump_mm: float
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """The passes (waypoints (2 k, 3), entry and exit of each, from :func:`.sweeps.sweep_path`) and the
    stops for what they leave (see the module docstring), in one order from configuration ``start``:
    the waypoints (n, 3), ``start`` first; per move whether it is a pass; per waypoint whether it is a
    suction step; how many stops. ``target``: padded flat voxels to sweep, ``swept`` those the passes
    sweep; the stops leave at most ``leave`` of them."""
    is_target = np.zeros(cover.size, bool)
    is_target[target] = True
    need = is_target.copy()
    need[np.asarray(swept, np.int64)] = False
    where = stop_candidates(ws, cand)
    want = need & is_target
    stops = where[cover_stops(ws, cover, where, need, is_target, 0)]
    start = np.asarray(start, float)
    pieces = np.asarray(passes, float).reshape(-1, 2, 3)
    alpha_end = float(pieces[-1, 1, 2]) if len(pieces) else float(start[2])
    if len(stops):
        stops = stops[sector_order(ws, stops, alpha_end, cover.radius)]
    # pieces: the start, the passes in their order, the stops in theirs; then 2-opt over all of them,
    # the stops moved or dropped where that is quicker, the share left spent where it saves the most
    # time, and 2-opt again
    path = [np.stack([start, start])] + list(pieces) + list(stops)
    best, best_s = None, np.inf
    for _ in range(CYCLES):
        ends = np.stack([p if p.ndim == 2 else np.stack([p, p]) for p in path])
        is_stop = np.array([p.ndim == 1 for p in path])
        on_axis = np.repeat((is_stop & (ws.robot.tip_offset(ends[:, 0]) < 1e-6))[:, None], 2, axis=1)
        order, flipped = shortest_order(ws, ends, on_axis, jump_mm)
        path = [ends[p, 0] if is_stop[p] else ends[p][::-1] if f else ends[p] for p, f in zip(order, flipped)]
        path = relocate_stops(ws, cover, where, path, want, jump_mm)
        path = drop_costly_stops(ws, cover, path, want, leave, jump_mm)
        # the quickest cycle's path (2-opt from moved stops may meet motion checks that cost a retraction)
        flat = np.vstack([p[None] if p.ndim == 1 else p[1:] if i == 0 else p for i, p in enumerate(path)])
        at_stop = np.concatenate([[p.ndim == 1] * (1 if p.ndim == 1 or i == 0 else 2) for i, p in enumerate(path)])
        s = path_seconds(ws, flat, at_stop & (ws.robot.tip_offset(flat) < 1e-6), jump_mm)
        if s < best_s - 1e-9:
            best, best_s = path, s
    path = best
    n_stops = sum(p.ndim == 1 for p in path)
    q, is_pass = [], []
    for i, piece in enumerate(path):
        if piece.ndim == 2 and i > 0:
            q += list(piece)
            is_pass += [True, False]  # the pass, then the move to the next piece
        else:
            q.append(piece if piece.ndim == 1 else piece[0])
            is_pass.append(False)
    q, is_pass = np.array(q), np.array(is_pass[:-1], bool)
    on_axis = ws.robot.tip_offset(q) < 1e-6
    for i in np.nonzero(on_axis)[0]:
        if i and not (is_pass[i - 1] or (i < len(is_pass) and is_pass[i])):
            q[i, 2] = q[i - 1, 2]  # a stop on the axis has no rotation of its own: do not turn
    q, is_pass, is_step = suction_steps(ws, q, is_pass)
    return q, is_pass, is_step, n_stops
