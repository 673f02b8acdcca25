"""The quickest order of an open path of pieces, by 2-opt on the robot's move time.

A piece is a stop (one configuration) or a pass (a move from one configuration to another that may
run either way). The path starts at the first piece, which stays first; between pieces the robot
makes one synchronous move at the velocity limits (the slowest joint sets the pace, the rotation
wrapped when it is free). 2-opt reverses a stretch of the path (and so the direction of every pass in
it) wherever that shortens the total time of the moves between pieces; the passes' own time does not
change. Then kicks (a double bridge: two neighbouring stretches swapped, which no reversal undoes),
each followed by 2-opt about it and kept when quicker, and a last full 2-opt. Each piece's end is
tried only against the :data:`NEIGHBOURS` configurations nearest in time (a stop's two ends are one:
counted once, 32 distinct stops instead of 16 twice took the 14 shipped cases at 2 and 3 mm margins
from 2.08 to 2.07x the sweep bound, the worst 3.18 -> 3.06).

A move that the motion assembly will send through the retraction path (a tip jump over ``jump_mm``,
or a motion that fails the motion check) costs that path: sheathe, move, unsheathe. The moves between
neighbours are motion-checked first; other failed checks are found after each run and costed in the
next (:data:`FAILED_CHECK_RUNS` runs at most; on the thin real6, three runs left 13 retractions).
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ..jit import njit
from .workspace import Workspace

#: Rounds of 2-opt at most (each one pass over every piece; it ends when none improves).
ROUNDS = 60
#: Runs of 2-opt at most, each costing the moves the last one found failing the motion check as the
#: retraction path (the moves between neighbours are checked before the first).
FAILED_CHECK_RUNS = 10
#: Kicks of the iterated 2-opt (each swaps two neighbouring stretches of at most :data:`KICK_REACH`
#: pieces, 2-opts about them and keeps the result if quicker). Over the 14 shipped cases at 2 and 3 mm
#: margins, when they came: none 2.02x the bound (geometric mean), 300 1.98, 1000 1.95, 3000 1.94
#: (planning 18.7, 21.8, 28.5, 44.1 s for the 28 runs); a full 2-opt after each of 50 kicks 1.95 in
#: 58 s. With the rim stops of today and each kick costed by its own moves: 1000 1.796 in 23.7 s, 2000
#: 1.786 in 28.5 s, 5000 1.775 in 41.6 s.
KICKS = 1000
KICK_REACH = 20
#: The kicks' seed (the same plan every run).
SEED = 0
#: Piece ends each end is tried against (nearest in move time: a longer move never pays).
NEIGHBOURS = 32


@njit(cache=True)
def _move_s(q, tips, l1, l2, on_axis, config, bad, x, y, v_beta, v_alpha, free, jump):  # pragma: no cover - compiled
    """Seconds of the move between piece ends ``x`` and ``y``: direct at the velocity limits, or through
    the retraction path when it jumps too far or is known to fail the motion check."""
    da = q[y, 2] - q[x, 2]
    if free:
        da = (da + np.pi) % (2.0 * np.pi) - np.pi
    if on_axis[x] or on_axis[y]:
        da = 0.0  # a tip on the axis takes whatever rotation it is given
    rot = abs(da) / v_alpha
    n = q.shape[0]
    cx, cy = config[x], config[y]  # failed checks are known by configuration
    key = min(cx, cy) * n + max(cx, cy)
    known_bad = False
    if bad.shape[0] > 0:
        p = np.searchsorted(bad, key)
        known_bad = p < bad.shape[0] and bad[p] == key
    dist = np.sqrt(((tips[y] - tips[x]) ** 2).sum())
    if known_bad or dist > jump:
        return (l2[x] + l2[y]) / v_beta + max(abs(l1[y] - l1[x]) / v_beta, rot)
    return max(max(abs(q[y, 0] - q[x, 0]), abs(q[y, 1] - q[x, 1])) / v_beta, rot)


@njit(cache=True)
def _two_opt(order, flip, neighbours, single, q, tips, l1, l2, on_axis, config, bad, v_beta, v_alpha, free, jump,
             rounds, active, lazy):  # pragma: no cover - compiled
    """2-opt in place on pieces ``order`` (piece indices, the first fixed) run ``flip``-ped or not; piece
    ``i``'s ends are ``2 i`` and ``2 i + 1`` (entry and exit unflipped); a ``single`` piece (a stop) has
    one configuration, either end of it stands for the piece. ``lazy``: only the pieces marked ``active``
    are tried, a piece that finds nothing is unmarked and the ends of a reversal are marked (after a
    kick: 2-opt about the kick)."""
    m = order.shape[0]
    pos = np.empty(m, np.int64)
    for p in range(m):
        pos[order[p]] = p
    saved = 0.0
    for _ in range(rounds):
        improved = False
        for a in range(m - 1):
            i = order[a]
            if lazy and not active[i]:
                continue
            found = False
            x = 2 * i + 1 - flip[i]  # the exit of the piece at a
            for y in neighbours[x]:
                j = y // 2
                if single[j]:
                    y = 2 * j + 1 - flip[j]
                b = pos[j]
                if b <= a + 1 or y != 2 * j + 1 - flip[j]:
                    continue  # only the exit of a later piece becomes the next entry by a reversal
                k = order[a + 1]
                entry_k = 2 * k + flip[k]
                old = _move_s(q, tips, l1, l2, on_axis, config, bad, x, entry_k, v_beta, v_alpha, free, jump)
                new = _move_s(q, tips, l1, l2, on_axis, config, bad, x, y, v_beta, v_alpha, free, jump)
                if b < m - 1:
                    h = order[b + 1]
                    entry_h = 2 * h + flip[h]
                    old += _move_s(q, tips, l1, l2, on_axis, config, bad, y, entry_h, v_beta, v_alpha, free, jump)
                    new += _move_s(q, tips, l1, l2, on_axis, config, bad, entry_k, entry_h, v_beta, v_alpha, free, jump)
                if new < old - 1e-9:
                    saved += old - new
                    lo, hi = a + 1, b
                    while lo <= hi:
                        if lo < hi:
                            order[lo], order[hi] = order[hi], order[lo]
                            flip[order[hi]] = 1 - flip[order[hi]]
                            pos[order[hi]] = hi
                        flip[order[lo]] = 1 - flip[order[lo]]
                        pos[order[lo]] = lo
                        lo += 1
                        hi -= 1
                    improved = found = True
                    active[order[a + 1]] = active[order[b]] = True
                    if b < m - 1:
                        active[order[b + 1]] = True
            if lazy and not found:
                active[i] = False
        if not improved:
            break
    return saved


@njit(cache=True)
def _link_s(i, k, flip, q, tips, l1, l2, on_axis, config, bad, v_beta, v_alpha, free, jump):  # pragma: no cover
    """Seconds of the move from piece ``i``'s exit to piece ``k``'s entry as they are flipped."""
    return _move_s(q, tips, l1, l2, on_axis, config, bad, 2 * i + 1 - flip[i], 2 * k + flip[k], v_beta, v_alpha,
                   free, jump)


@njit(cache=True)
def _kicked_two_opt(order, flip, neighbours, single, q, tips, l1, l2, on_axis, config, bad, v_beta, v_alpha, free,
                    jump, rounds, kicks, reach, seed):  # pragma: no cover - compiled
    """Iterated 2-opt in place: ``kicks`` times swap two neighbouring stretches of at most ``reach``
    pieces each (a double bridge, which 2-opt cannot undo), 2-opt about them, keep the quicker order.
    A kick's cost is its three new moves less the three it replaced, less what the 2-opt saved after it."""
    np.random.seed(seed)
    m = order.shape[0]
    if m < 5:
        return
    active = np.zeros(m, np.bool_)
    o, f = order.copy(), flip.copy()
    for _ in range(kicks):
        a = np.random.randint(1, m - 2)
        b = min(a + np.random.randint(1, reach + 1), m - 1)
        c = min(b + np.random.randint(1, reach + 1), m)
        if b >= c:
            continue
        x, a0, a1, b0, b1 = order[a - 1], order[a], order[b - 1], order[b], order[c - 1]
        args = (flip, q, tips, l1, l2, on_axis, config, bad, v_beta, v_alpha, free, jump)
        before = _link_s(x, a0, *args) + _link_s(a1, b0, *args)
        after = _link_s(x, b0, *args) + _link_s(b1, a0, *args)
        if c < m:
            before += _link_s(b1, order[c], *args)
            after += _link_s(a1, order[c], *args)
        o[:] = order
        f[:] = flip
        o[a:a + c - b] = order[b:c]
        o[a + c - b:c] = order[a:b]
        active[:] = False
        for p in (a - 1, a, a + c - b - 1, a + c - b, c - 1):
            active[o[p]] = True
        saved = _two_opt(o, f, neighbours, single, q, tips, l1, l2, on_axis, config, bad, v_beta, v_alpha, free,
                         jump, rounds, active, True)
        if after - before - saved < -1e-9:
            order[:] = o
            flip[:] = f


def shortest_order(ws: Workspace, ends: np.ndarray, on_axis: np.ndarray, jump_mm: float) -> tuple[np.ndarray, np.ndarray]:
    """The order 2-opt finds for the pieces ``ends`` ((m, 2, 3): each piece's entry and exit
    configuration, equal for a stop), the first kept first and unflipped: the piece indices in order
    and whether each runs exit to entry. ``on_axis`` (m, 2): ends with the tip on the axis."""
    robot = ws.robot
    m = len(ends)
    q = np.ascontiguousarray(np.asarray(ends, float).reshape(2 * m, 3))
    tips = np.ascontiguousarray(robot.fk(q))
    l1, l2 = (np.ascontiguousarray(x) for x in robot.lengths(q))
    axis = np.ascontiguousarray(np.asarray(on_axis, bool).reshape(2 * m))
    # neighbours by time: joint positions in seconds at the velocity limits, the rotation on a circle
    r_s = 1.0 / robot.v_alpha
    feats = np.c_[q[:, 0] / robot.v_beta, q[:, 1] / robot.v_beta]
    if robot.free_rotation:
        feats = np.c_[feats, r_s * np.cos(q[:, 2]), r_s * np.sin(q[:, 2])]
    else:
        feats = np.c_[feats, q[:, 2] * r_s]
    # a stop's two ends are one configuration: neighbours are distinct configurations (either end of a stop)
    same = np.all(q[0::2] == q[1::2], axis=1)
    config = np.arange(2 * m)
    config[1::2][same] -= 1
    reps, index = np.unique(config, return_inverse=True)
    k = min(NEIGHBOURS + 1, len(reps))
    near = cKDTree(feats[reps]).query(feats[reps], k=k)[1].reshape(len(reps), k)
    # each end's own configuration is its nearest; drop it (an exact tie may put it second)
    own = near == np.arange(len(reps))[:, None]
    own[~own.any(axis=1), -1] = True
    near = near[~own].reshape(len(reps), k - 1)
    neighbours = np.ascontiguousarray(reps[near][index], dtype=np.int64)
    order = np.arange(m, dtype=np.int64)
    flip = np.zeros(m, np.int64)
    # the motion check of every move 2-opt will try (each configuration to its neighbours), once: 200 000
    # a second; failed checks are kept by configuration (a stop's either end)
    x = np.repeat(np.arange(2 * m), neighbours.shape[1])
    x, y = config[x], config[neighbours.ravel()]
    keys = np.unique(np.minimum(x, y) * (2 * m) + np.maximum(x, y))
    x, y = keys // (2 * m), keys % (2 * m)
    tried = (x // 2 != y // 2) & (np.linalg.norm(tips[y] - tips[x], axis=1) <= jump_mm)
    bad = keys[tried][~ws.motions_valid(q[x[tried]], q[y[tried]])]
    for _ in range(FAILED_CHECK_RUNS):
        _two_opt(order, flip, neighbours, same, q, tips, l1, l2, axis, config, bad, robot.v_beta, robot.v_alpha,
                 robot.free_rotation, float(jump_mm), ROUNDS, np.ones(m, np.bool_), False)
        _kicked_two_opt(order, flip, neighbours, same, q, tips, l1, l2, axis, config, bad, robot.v_beta,
                        robot.v_alpha, robot.free_rotation, float(jump_mm), ROUNDS, KICKS, KICK_REACH, SEED)
        _two_opt(order, flip, neighbours, same, q, tips, l1, l2, axis, config, bad, robot.v_beta, robot.v_alpha,
                 robot.free_rotation, float(jump_mm), ROUNDS, np.ones(m, np.bool_), False)
        x = config[2 * order[:-1] + 1 - flip[order[:-1]]]  # exits
        y = config[2 * order[1:] + flip[order[1:]]]  # the next entries
        near = np.linalg.norm(tips[y] - tips[x], axis=1) <= jump_mm
        fails = np.zeros(len(x), bool)
        fails[near] = ~ws.motions_valid(q[x[near]], q[y[near]])
        keys = np.minimum(x[fails], y[fails]) * (2 * m) + np.maximum(x[fails], y[fails])
        new = np.setdiff1d(keys, bad)
        if not len(new):
            break
        bad = np.union1d(bad, new)
    return order, flip[order].astype(bool)


@njit(cache=True)
def _pairs_s(q, tips, l1, l2, on_axis, config, bad, v_beta, v_alpha, free, jump):  # pragma: no cover - compiled
    """Seconds of the moves ``q[2 i] -> q[2 i + 1]``, each as :func:`_move_s` costs it."""
    out = np.empty(q.shape[0] // 2)
    for i in range(out.shape[0]):
        out[i] = _move_s(q, tips, l1, l2, on_axis, config, bad, 2 * i, 2 * i + 1, v_beta, v_alpha, free, jump)
    return out


def moves_seconds(ws: Workspace, q_from: np.ndarray, q_to: np.ndarray, jump_mm: float,
                  on_axis: np.ndarray | None = None) -> np.ndarray:
    """Seconds of each move ``q_from[i] -> q_to[i]`` as 2-opt costs it (:func:`_move_s`): direct at the
    velocity limits, or the retraction path where it jumps over ``jump_mm`` or fails the motion check.
    ``on_axis`` (n, 2): whether each move's start and end take any rotation (a tip on the axis; default:
    every end whose tip is on the axis)."""
    robot = ws.robot
    q_from, q_to = np.atleast_2d(q_from), np.atleast_2d(q_to)
    q = np.ascontiguousarray(np.stack([q_from, q_to], axis=1).reshape(-1, 3), dtype=float)
    i = np.arange(len(q_from))
    bad = (2 * i * len(q) + 2 * i + 1)[~ws.moves_run_directly(q_from, q_to, jump_mm)]  # keys as _move_s reads them
    l1, l2 = (np.ascontiguousarray(x) for x in robot.lengths(q))
    free_turn = robot.tip_offset(q) < 1e-6 if on_axis is None else np.asarray(on_axis, bool).reshape(-1)
    return _pairs_s(q, np.ascontiguousarray(robot.fk(q)), l1, l2, np.ascontiguousarray(free_turn), np.arange(len(q)),
                    bad.astype(np.int64), robot.v_beta, robot.v_alpha, robot.free_rotation, float(jump_mm))


def path_seconds(ws: Workspace, q: np.ndarray, on_axis: np.ndarray, jump_mm: float) -> float:
    """Seconds of the moves of the path ``q`` (n, 3) as 2-opt costs them (:func:`moves_seconds`);
    ``on_axis`` (n,): configurations whose tip is on the axis (their rotation is free)."""
    if len(q) < 2:
        return 0.0
    on_axis = np.asarray(on_axis, bool)
    return float(moves_seconds(ws, q[:-1], q[1:], jump_mm, np.stack([on_axis[:-1], on_axis[1:]], axis=1)).sum())


def ordered_path(ends: np.ndarray, order: np.ndarray, flipped: np.ndarray) -> np.ndarray:
    """The configurations of the pieces ``ends`` (m, 2, 3) in ``order``, each flipped piece exit first:
    (2 m, 3), entry and exit of each piece in turn."""
    out = np.asarray(ends, float)[order].copy()
    out[flipped] = out[flipped][:, ::-1]
    return out.reshape(-1, 3)
