"""Aspiration-aware planning: stops chosen for the suction radius, not one per voxel.

The suction clears a ball of radius ``r`` (the request's aspiration radius) around the tip
along its whole path, so the tip need not stop at every voxel centre. This planner covers
the same region the voxel-by-voxel plan sweeps (every hematoma voxel within ``r`` of a
reachable tip) with few waypoints:

* **Sweeps along the tube's own curve.** For a fixed outer-tube position and rotation
  ``(beta2, alpha)``, moving only ``beta1`` slides the inner tube along its own curve: the
  tip traces the curve's arc, and the tube body at every instant is a prefix of the body at
  the longer end, so the whole sweep stays inside whenever its longer end does. Candidate
  sweeps are taken on a lattice of ``(beta2, alpha)``: 1 voxel of ``beta2`` and an angle step
  that moves the farthest tip by at most 1 voxel, one per run of ``beta1`` whose tip stays in
  the margin-shrunk volume (the suction tip keeps the margin) and whose configuration is valid.
  Rotations of the curved tube about the axis and axial sweeps (both tubes moving together, the
  tip on a line parallel to the axis) are candidates too, on lattices of their fixed joints.
  Every reachable voxel is also a candidate stop of its own (a ball), so everything the
  voxel-by-voxel plan sweeps can be covered.
* **A greedy set cover** picks the candidate that covers the most still-uncovered target
  voxels per waypoint it costs (a sweep two, a stop one; ties: the shorter sweep), until at most ``LEAVE_FRACTION`` (0.3 %) of the
  hematoma's voxels are left, to the sweeps of the moves in between. Greedy set cover
  is within a factor ``ln n`` of the fewest sets, needs no solver, and runs in well under a
  second here (lazy evaluation: a candidate's gain only shrinks, so it is re-evaluated only
  when it reaches the top of the queue).
* **Two passes.** The first cover stops at ``FIRST_PASS`` (95 %) of its target: past that,
  greedy gains are a few voxels per waypoint, and the moves of the tour sweep many of those
  voxels on their way. The tour is built and joined (below); then what its path really sweeps
  with the tip inside the margin is measured (only the moves that will run directly: slides,
  and moves within the jump limit that pass the motion check), and a second greedy cover of
  what is still missing adds elements, each inserted into the tour where it adds the least
  move time (never inside a slide), before the joining runs again.
* **The VCPP order.** The chosen sweeps and stops are ordered as VCPP orders voxels: shells
  around the start (the chosen element nearest the start point), inner first, and in each the
  element reached soonest from the current configuration (the move's time at the velocity
  limits: Eq. 10 weighs rotation lightly, yet rotating is what takes the time between sweeps),
  a sweep entered at its nearer end. The motion assembly is the shared one (:mod:`.planner`): the move along a sweep
  is direct (it is the inner tube sliding along its own curve, checked like every move), a
  move between elements that jumps or fails the motion check goes through sheathed vias.

Coverage here means the swept coverage (``swept_coverage`` in the metrics), computed from the
executed tip path by the same code for every planner; ``coverage`` (voxels stopped at) is
small by design.
"""

from __future__ import annotations

import heapq

import numpy as np

from ..plan.document import PlannerParams
from ..robot.entry import transform_points
from .planner import Candidates, VisitOrder
from .wavefront import shell_width_mm
from .workspace import Workspace

#: Sample spacing along a sweep (mm): half a voxel, as the tip path's swept-coverage metric uses.
SAMPLE_MM = 0.5
#: Share of the hematoma's voxels the cover may leave to the moves between its elements: the
#: tail of a greedy cover is one stop per one or two voxels; the moves' own sweeps (measured in
#: the swept coverage) more than make up for it on every shipped case (see the benchmark).
LEAVE_FRACTION = 0.003
#: The first cover stops at this share of its target: the moves of the tour sweep much of the
#: long tail of small gains, and a second cover takes only what the tour really left.
FIRST_PASS = 0.95
#: Longest rotation sweep (rad): a move turns the short way round, so a sweep stays under half a turn.
MAX_TURN = np.deg2rad(150.0)
#: Lattice step of the candidate sweeps, in voxels (of beta2, and of the farthest tip's arc for alpha).
LATTICE = 0.5


def ball_offsets(spacing: np.ndarray, radius_mm: float) -> np.ndarray:
    """Integer voxel offsets whose centre lies within ``radius_mm`` of the origin voxel's centre."""
    n = np.floor(radius_mm / np.asarray(spacing, float)).astype(int)
    g = np.stack(np.meshgrid(*(np.arange(-k, k + 1) for k in n), indexing="ij"), axis=-1).reshape(-1, 3)
    return g[np.linalg.norm(g * spacing, axis=1) <= radius_mm + 1e-9]


class _Cover:
    """Target voxels and what each candidate covers of them.

    Sets are flat indices into the hematoma grid padded by the ball's reach, so a ball is one
    vector of index offsets (no bounds checks, no 3-D index arithmetic per candidate)."""

    def __init__(self, ws: Workspace, radius_mm: float):
        self.shape = np.array(ws.hematoma.shape)
        self.spacing = np.asarray(ws.hematoma.spacing, float)
        self.radius = float(radius_mm)
        self.offsets = ball_offsets(self.spacing, radius_mm)
        self.pad = np.abs(self.offsets).max(axis=0) if len(self.offsets) else np.zeros(3, int)
        self.pshape = self.shape + 2 * self.pad
        self.pmask = np.pad(ws.hematoma.mask, [(int(p), int(p)) for p in self.pad]).ravel()
        strides = np.array([self.pshape[1] * self.pshape[2], self.pshape[2], 1], np.int64)
        self.strides = strides
        self.dflat = self.offsets @ strides
        self.size = int(np.prod(self.pshape))
        self.ras_to_ijk = ws.hematoma.ras_to_ijk
        self._seen = np.zeros(self.size, np.int64)  # scratch for de-duplicating without sorting

    def voxels_of(self, ras: np.ndarray) -> np.ndarray:
        """Nearest-voxel indices (n, 3) of RAS points, those inside the grid."""
        ijk = np.rint(ras @ self.ras_to_ijk[:3, :3].T + self.ras_to_ijk[:3, 3]).astype(np.int64)
        return ijk[np.all((ijk >= 0) & (ijk < self.shape), axis=1)]

    def flat(self, ijk: np.ndarray) -> np.ndarray:
        return (np.asarray(ijk, np.int64) + self.pad) @ self.strides

    def centres(self, flat: np.ndarray) -> np.ndarray:
        """Unpadded voxel indices (n, 3) of padded flat indices."""
        return np.stack(np.unravel_index(flat, tuple(self.pshape)), axis=1) - self.pad

    def covered(self, ijk: np.ndarray) -> np.ndarray:
        """Hematoma voxels (padded flat indices) within the radius of the voxels ``ijk`` (the metric's rule)."""
        if not len(ijk):
            return np.zeros(0, np.int64)
        c = (self.flat(ijk)[:, None] + self.dflat[None]).ravel()
        c = c[self.pmask[c]]
        # one of each index: the last write of its position wins (linear, where np.unique sorts)
        pos = np.arange(len(c))
        self._seen[c] = pos
        return np.sort(c[self._seen[c] == pos])

    def covered_each(self, ijk: np.ndarray) -> list[np.ndarray]:
        """:meth:`covered` of each single voxel of ``ijk``, vectorized."""
        c = self.flat(ijk)[:, None] + self.dflat[None]
        keep = self.pmask[c]
        return [row[k] for row, k in zip(c, keep)]


def _valid_runs(ws: Workspace, q: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
    """Runs of at least two consecutive samples of each row of ``q`` (rows, samples, 3) whose tip is in
    the margin-shrunk volume and whose configuration is valid: ``(q_samples, tips_ras)`` each."""
    robot = ws.robot
    rows, n_s = q.shape[:2]
    flat = q.reshape(-1, 3)
    tips = transform_points(ws.robot_to_ras, robot.fk(flat))
    ijk = np.rint(tips @ ws.tips.ras_to_ijk[:3, :3].T + ws.tips.ras_to_ijk[:3, 3]).astype(np.int64)
    in_grid = np.all((ijk >= 0) & (ijk < np.array(ws.tips.shape)), axis=1)
    ok = np.zeros(len(flat), bool)
    ok[in_grid] = ws.tips.mask[tuple(ijk[in_grid].T)]
    ok[ok] = ws.valid(flat[ok])
    ok = ok.reshape(rows, n_s)
    tips = tips.reshape(rows, n_s, 3)
    out = []
    for p in np.nonzero(ok.any(axis=1))[0]:
        edges = np.diff(np.concatenate([[0], ok[p].astype(np.int8), [0]]))
        for s, e in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
            if e - s >= 2:
                out.append((q[p, s:e], tips[p, s:e]))
    return out


def sweep_candidates(ws: Workspace, cand: Candidates) -> list[tuple[np.ndarray, np.ndarray]]:
    """Candidate sweeps ``(q_samples (m, 3), tips_ras (m, 3))`` along the tube's curve, from the shorter
    to the longer end."""
    robot = ws.robot
    if not len(cand):
        return []
    vs = ws.hematoma.voxel_size
    d_max = max(float(cand.radial.max()), vs)
    d_alpha = vs / d_max
    # one sweep per lattice cell of (beta2, alpha), through the cell's first reachable voxel itself
    # (its own beta2 and alpha: the sweep passes exactly through that voxel centre)
    cell = np.stack([np.round(cand.q[:, 1] / (LATTICE * vs)), np.round(cand.q[:, 2] / (LATTICE * d_alpha))], axis=1)
    _, first = np.unique(cell, axis=0, return_index=True)
    pairs = cand.q[np.sort(first)][:, 1:3]
    l2 = np.linspace(0.0, robot.Lc, int(np.ceil(robot.Lc / SAMPLE_MM)) + 1)
    l1 = pairs[:, 0] + robot.Ls2
    return _valid_runs(ws, robot.config(l1[:, None], l2[None, :], pairs[:, 1][:, None]))


def axial_candidates(ws: Workspace, cand: Candidates) -> list[tuple[np.ndarray, np.ndarray]]:
    """Candidate sweeps that move both tubes together along the axis (the outer tube's length, at fixed
    exposed curve and rotation): the tip traces a line parallel to the axis. One per lattice cell of
    ``(l2, alpha)``, through that cell's first reachable voxel; every sample is a valid configuration
    and the assembled move is motion-checked again, like every move."""
    robot = ws.robot
    if not len(cand):
        return []
    vs = ws.hematoma.voxel_size
    d_alpha = vs / max(float(cand.radial.max()), vs)
    _, l2c = robot.lengths(cand.q)
    cell = np.stack([np.round(l2c / (LATTICE * vs)), np.round(cand.q[:, 2] / (LATTICE * d_alpha))], axis=1)
    _, first = np.unique(cell, axis=0, return_index=True)
    rep = cand.q[np.sort(first)]
    keep = robot.tip_offset(rep) >= vs  # on the axis the beta1 sweeps already trace this line
    rep, l2r = rep[keep], robot.lengths(rep[keep])[1]
    l1 = np.linspace(0.0, robot.Ls2, int(np.ceil(robot.Ls2 / SAMPLE_MM)) + 1)
    l1 = l1[(l1 >= robot.lengths(cand.q)[0].min() - vs) & (l1 <= robot.lengths(cand.q)[0].max() + vs)]
    if len(l1) < 2:
        return []
    return _valid_runs(ws, robot.config(l1[None, :], l2r[:, None], rep[:, 2][:, None]))


def rotation_candidates(ws: Workspace, cand: Candidates) -> list[tuple[np.ndarray, np.ndarray]]:
    """Candidate sweeps that rotate the curved tube about the axis at fixed ``(beta1, beta2)``:
    the tip traces a circle around the axis. One per lattice cell of the two tube lengths (through
    that cell's first reachable voxel), split into runs of at most ``MAX_TURN`` rad whose tip stays
    in the margin-shrunk volume and whose configuration is valid (the move is motion-checked again
    when the plan is assembled, like every move)."""
    robot = ws.robot
    if not len(cand):
        return []
    vs = ws.hematoma.voxel_size
    l1, l2 = robot.lengths(cand.q)
    cell = np.stack([np.round(l1 / (LATTICE * vs)), np.round(l2 / (LATTICE * vs))], axis=1)
    _, first = np.unique(cell, axis=0, return_index=True)
    rep = cand.q[np.sort(first)]
    d = np.maximum(robot.tip_offset(rep), 1e-6)
    keep = d >= vs  # tips on or near the axis barely move when turning
    rep, d = rep[keep], d[keep]
    out = []
    for q0, dist in zip(rep, d):
        n = int(np.ceil(2 * np.pi * dist / SAMPLE_MM))
        alpha = q0[2] + np.linspace(-np.pi, np.pi, n, endpoint=False)
        qs = np.repeat(q0[None], n, axis=0)
        qs[:, 2] = robot.angle_difference(0.0, alpha) if robot.free_rotation else alpha
        tips = transform_points(ws.robot_to_ras, robot.fk(qs))
        ijk = np.rint(tips @ ws.tips.ras_to_ijk[:3, :3].T + ws.tips.ras_to_ijk[:3, 3]).astype(np.int64)
        ok = np.all((ijk >= 0) & (ijk < np.array(ws.tips.shape)), axis=1)
        ok[ok] = ws.tips.mask[tuple(ijk[ok].T)]
        ok[ok] = ws.valid(qs[ok])
        if ok.all():  # a whole circle: cut it where it started
            ok[0] = False
        if not ok.any():
            continue
        shift = int(np.argmin(ok))  # start at an invalid sample so no run wraps around
        ok, qs, tips = np.roll(ok, -shift), np.roll(qs, -shift, axis=0), np.roll(tips, -shift, axis=0)
        edges = np.diff(np.concatenate([[0], ok.astype(np.int8), [0]]))
        per = max(2, int(MAX_TURN / (2 * np.pi / n)))
        for s0, e0 in zip(np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]):
            for s1 in range(s0, e0 - 1, per):
                e1 = min(s1 + per + 1, e0)
                if e1 - s1 >= 2:
                    out.append((qs[s1:e1], tips[s1:e1]))
    return out


def greedy_cover(sets: list[np.ndarray], costs: np.ndarray, universe: np.ndarray, leave: int = 0,
                 weights: np.ndarray | None = None) -> list[int]:
    """Greedy set cover of ``universe`` (flat indices): the set with the most uncovered elements
    per unit of ``weights`` (default 1 each) first (ties: the smaller cost), lazily re-evaluated;
    stops when at most ``leave`` elements are uncovered or nothing more can be covered."""
    need = np.zeros(int(universe.max()) + 1 if len(universe) else 1, bool)
    need[universe] = True
    members = [s[s < len(need)] for s in sets]
    w = np.ones(len(sets)) if weights is None else np.asarray(weights, float)
    heap = [(-int(need[m].sum()) / w[i], float(c), i) for i, (m, c) in enumerate(zip(members, costs))]
    heapq.heapify(heap)
    chosen = []
    left = int(need.sum())
    while heap and left > leave:
        neg, c, i = heapq.heappop(heap)
        gain = int(need[members[i]].sum())
        if gain == 0:
            continue
        if gain / w[i] < -neg - 1e-12:  # stale: its gain shrank since it was queued
            heapq.heappush(heap, (-gain / w[i], c, i))
            continue
        chosen.append(i)
        need[members[i]] = False
        left -= gain
    return chosen


def move_tips(ws: Workspace, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """RAS tip samples of the synchronous move ``qa -> qb``, at most ``SAMPLE_MM`` apart."""
    from .metrics import tip_path_points

    return transform_points(ws.robot_to_ras, tip_path_points(ws.robot, np.stack([qa, qb]), SAMPLE_MM))


def move_voxels_inside(ws: Workspace, cover: "_Cover", qa: np.ndarray, qb: np.ndarray) -> tuple[bool, np.ndarray]:
    """The nearest voxels of the move's tip samples, and whether every sample lies in the grid and in
    the margin-shrunk volume (the move keeps the tip inside the margin)."""
    path = move_tips(ws, qa, qb)
    vox = cover.voxels_of(path)
    return len(vox) == len(path) and bool(ws.tips.mask[tuple(vox.T)].all()), vox


def prune_waypoints(ws: Workspace, cover: "_Cover", q: np.ndarray, tips: np.ndarray, direct: np.ndarray,
                    target: np.ndarray, jump_mm: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Drop every waypoint whose neighbours can be joined directly without losing a target voxel.

    A waypoint ``k`` goes when the move ``k-1 -> k+1`` passes the motion check, keeps the tip in
    the margin-shrunk volume, jumps no farther than ``jump_mm`` or the longer sweep it replaces
    (so no move jumps farther than one the plan already makes directly), and sweeps every target
    voxel that only the two moves through ``k`` swept. Counts of how many moves sweep each voxel make each test local."""
    n = len(q)
    if n < 3:
        return q, tips, direct
    flat_target = np.zeros(cover.size, bool)
    flat_target[target] = True
    seg = [cover.covered(cover.voxels_of(move_tips(ws, q[i], q[i + 1]))) for i in range(n - 1)]
    counts = np.zeros(len(flat_target), np.int32)
    for sset in seg:
        counts[sset] += 1
    nxt, prv = list(range(1, n + 1)), list(range(-1, n - 1))
    cover_of = {(i, i + 1): seg[i] for i in range(n - 1)}
    slide = {(i, i + 1): bool(direct[i]) for i in range(n - 1)}
    alive = np.ones(n, bool)
    for _ in range(3):
        changed = False
        k = nxt[0]
        while k < n - 1:
            a, b = prv[k], nxt[k]
            old1, old2 = cover_of[(a, k)], cover_of[(k, b)]
            both = np.union1d(old1, old2)
            after = counts[both] - np.isin(both, old1) - np.isin(both, old2)
            lost = both[(after <= 0) & flat_target[both]]
            same_sweep = slide[(a, k)] and slide[(k, b)] and np.allclose(q[a, 1:], q[b, 1:], atol=1e-9)
            # the joined move may jump as far as the longer direct move it replaces, or jump_mm
            limit = max([jump_mm] + [float(np.linalg.norm(tips[y] - tips[x])) for x, y in ((a, k), (k, b))
                                     if slide[(x, y)]])
            ok = same_sweep or np.linalg.norm(tips[b] - tips[a]) <= limit
            if ok:
                ok, vox = move_voxels_inside(ws, cover, q[a], q[b])
            if ok and len(lost):
                new_vox = np.unique(vox, axis=0)
                d = ((cover.centres(lost)[:, None, :] - new_vox[None]) * cover.spacing).reshape(len(lost), -1, 3)
                ok = bool((np.linalg.norm(d, axis=2).min(axis=1) <= cover.radius + 1e-9).all())
            if ok:
                ok = bool(ws.motions_valid(q[a][None], q[b][None])[0])
            if ok:
                new = cover.covered(vox)
                counts[old1] -= 1
                counts[old2] -= 1
                counts[new] += 1
                cover_of[(a, b)] = new
                slide[(a, b)] = same_sweep
                nxt[a], prv[b] = b, a
                alive[k] = False
                changed = True
            k = b
        if not changed:
            break
    idx = np.nonzero(alive)[0]
    new_direct = np.array([slide[(idx[i], idx[i + 1])] for i in range(len(idx) - 1)], bool)
    return q[idx], tips[idx], new_direct


def path_cover(ws: Workspace, cover: "_Cover", q: np.ndarray, tips: np.ndarray, direct: np.ndarray,
               jump_mm: float) -> np.ndarray:
    """Hematoma voxels (padded flat indices) the suction sweeps along the path ``q`` with the tip inside
    the margin, counting only the moves that will run directly: slides along a sweep, and moves that
    jump at most ``jump_mm`` and pass the motion check (the others go through vias, which sweep
    elsewhere)."""
    if len(q) < 2:
        return cover.covered(cover.voxels_of(tips))
    direct = np.asarray(direct, bool)
    free = ~direct & (np.linalg.norm(tips[1:] - tips[:-1], axis=1) <= jump_mm)
    runs = direct.copy()
    runs[free] = ws.motions_valid(q[:-1][free], q[1:][free])
    vox = [cover.voxels_of(tips)]
    for i in np.nonzero(runs)[0]:
        v = cover.voxels_of(move_tips(ws, q[i], q[i + 1]))
        vox.append(v[ws.tips.mask[tuple(v.T)]])
    return cover.covered(np.concatenate(vox))


def insert_element(robot, q: np.ndarray, tips: np.ndarray, direct: np.ndarray, eq: np.ndarray, et: np.ndarray,
                   inside=None, tries: int = 8) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Insert an element (a stop, or a sweep's two ends in either direction) where it adds the least
    move time: between two waypoints not joined by a slide along a sweep (that would cut the sweep),
    or after the last one. With ``inside(qa, qb)`` (does the move keep the tip inside the margin?),
    the cheapest of the ``tries`` cheapest places whose new moves keep it inside is taken, if any."""
    n = len(q)
    ks = np.append(np.nonzero(~np.asarray(direct, bool))[0], n - 1)  # after waypoint k
    inner = ks < n - 1
    a, b = q[ks], q[np.minimum(ks + 1, n - 1)]
    options = []  # (added time, k, ends in the order they are run)
    for ends_q, ends_t in ((eq, et), (eq[::-1], et[::-1]))[:1 if len(eq) == 1 else 2]:
        head, tail = ends_q[0], ends_q[-1]
        added = robot.move_time(a, np.broadcast_to(head, a.shape)) + \
            np.where(inner, robot.move_time(np.broadcast_to(tail, b.shape), b) - robot.move_time(a, b), 0.0)
        options += [(float(t), int(k), ends_q, ends_t) for t, k in zip(added, ks)]
    options.sort(key=lambda o: o[0])
    best = options[0]
    if inside is not None:
        for opt in options[:tries]:
            _, k, ends_q, _ = opt
            if inside(q[k], ends_q[0]) and (k == n - 1 or inside(ends_q[-1], q[k + 1])):
                best = opt
                break
    _, k, ends_q, ends_t = best
    into_along = [False] + [True] * (len(ends_q) - 1)  # into the element, along it (a slide)
    q = np.concatenate([q[:k + 1], ends_q, q[k + 1:]])
    tips = np.concatenate([tips[:k + 1], ends_t, tips[k + 1:]])
    if k == n - 1:
        direct = np.concatenate([direct, into_along])
    else:  # the move k -> k + 1 becomes: into it, along it, out of it
        direct = np.concatenate([direct[:k], into_along, [False], direct[k + 1:]])
    return q, tips, np.asarray(direct, bool)


class AspirationPlanner:
    """Sweeps and stops chosen for the suction radius by greedy set cover, in VCPP order."""

    name = "aspiration"

    @staticmethod
    def _tour(ws: Workspace, cand: Candidates, params: PlannerParams, elems: list, width: float):
        """The elements in VCPP order: shells of ``width`` mm around the start, inner first, and in each
        the element reached soonest, a sweep entered at its nearer end. Returns the waypoints, their
        tips and which moves are slides along a sweep."""
        robot = ws.robot
        mid = np.array([e[1].mean(axis=0) for e in elems])
        if cand.start_q is not None:
            q_cur = np.asarray(cand.start_q, float)
            start_tip = transform_points(ws.robot_to_ras, robot.fk(q_cur))
        else:
            start_tip = cand.tips_ras[cand.start]
            q_cur = None
        shell = np.minimum((np.linalg.norm(mid - start_tip, axis=1) / width).astype(int), params.shells - 1)
        if q_cur is None:  # the element nearest the start point comes first
            first = int(np.argmin(np.linalg.norm(mid - start_tip, axis=1)))
            shell[first] = -1
        priority = np.random.default_rng(params.seed).permutation(len(elems))
        left = np.ones(len(elems), bool)
        q_out, tip_out, direct = [], [], []
        while left.any():
            sh = shell[left].min()
            pool = np.nonzero(left & (shell == sh))[0]
            if q_cur is None:
                best, flip = int(pool[0]), False
            else:
                heads = np.array([elems[e][0][0] for e in pool])
                tails = np.array([elems[e][0][-1] for e in pool])
                # the cost of a move here is its time at the velocity limits: rotations, slow at
                # 2.5 mm/s of the tip, weigh as much as they take (Eq. 10 barely counts them)
                c_head = robot.move_time(np.broadcast_to(q_cur, heads.shape), heads)
                c_tail = robot.move_time(np.broadcast_to(q_cur, tails.shape), tails)
                c = np.minimum(c_head, c_tail)
                ties = np.nonzero(c <= c.min() + 1e-9)[0]
                k = ties[np.argmin(priority[pool[ties]])]
                best, flip = int(pool[k]), bool(c_tail[k] < c_head[k] - 1e-9)
            qs, ts = elems[best]
            if flip:
                qs, ts = qs[::-1], ts[::-1]
            for n in range(len(qs)):
                q_out.append(qs[n])
                tip_out.append(ts[n])
                direct.append(n > 0)  # the slide along the sweep needs no vias
            q_cur = qs[-1]
            left[best] = False
        return np.array(q_out), np.array(tip_out), np.array(direct, bool)[1:]

    def order(self, ws: Workspace, cand: Candidates, params: PlannerParams) -> VisitOrder:
        robot = ws.robot
        cover = _Cover(ws, cand.aspiration_radius_mm)
        cand_vox = cover.voxels_of(cand.tips_ras)
        universe = cover.covered(cand_vox)
        sweeps = sweep_candidates(ws, cand) + rotation_candidates(ws, cand) + axial_candidates(ws, cand)
        sets = [cover.covered(cover.voxels_of(t)) for _, t in sweeps]
        # every reachable voxel (its centre is a voxel of the grid) as a stop of its own
        cand_ijk = np.rint(cand.tips_ras @ cover.ras_to_ijk[:3, :3].T + cover.ras_to_ijk[:3, 3]).astype(np.int64)
        sets += cover.covered_each(np.clip(cand_ijk, 0, cover.shape - 1))
        costs = np.array([len(t) for _, t in sweeps] + [0] * len(cand), float)
        # the last few target voxels would each need a stop of their own: leave up to
        # LEAVE_FRACTION of the hematoma's voxels to the sweeps of the moves in between
        # a sweep costs two waypoints, a stop one: cover the most voxels per waypoint
        wp = np.array([2.0] * len(sweeps) + [1.0] * len(cand))
        leave = int(LEAVE_FRACTION * ws.hematoma.voxels)
        # first pass: the bulk of the target; its tour's moves sweep much of the tail on their way
        chosen = greedy_cover(sets, costs, universe, leave=max(leave, int((1 - FIRST_PASS) * len(universe))), weights=wp)

        def element(i: int) -> tuple[np.ndarray, np.ndarray]:
            """A sweep (its two ends) or a stop at a reachable voxel (one configuration)."""
            if i < len(sweeps):
                qs, ts = sweeps[i]
                return qs[[0, -1]], ts[[0, -1]]
            j = i - len(sweeps)
            return cand.q[j][None], cand.tips_ras[j][None]

        width = shell_width_mm(ws, params.shells)
        q_arr, tip_arr, direct_arr = self._tour(ws, cand, params, [element(i) for i in chosen], width)
        q_arr, tip_arr, direct_arr = prune_waypoints(ws, cover, q_arr, tip_arr, direct_arr, universe, params.jump_mm)
        # second pass: cover what the tour's path really leaves, each element inserted where it costs least
        missing = np.setdiff1d(universe, path_cover(ws, cover, q_arr, tip_arr, direct_arr, params.jump_mm),
                               assume_unique=True)
        added = 0
        if len(missing) > leave:
            extra = greedy_cover(sets, costs, missing, leave=leave, weights=wp)
            def inside(qa: np.ndarray, qb: np.ndarray) -> bool:
                return move_voxels_inside(ws, cover, qa, qb)[0]

            for i in extra:
                q_arr, tip_arr, direct_arr = insert_element(robot, q_arr, tip_arr, direct_arr, *element(i), inside=inside)
            added = len(extra)
            q_arr, tip_arr, direct_arr = prune_waypoints(ws, cover, q_arr, tip_arr, direct_arr, universe,
                                                         params.jump_mm)
            chosen = chosen + extra
        ijk = np.rint(tip_arr @ ws.hematoma.ras_to_ijk[:3, :3].T + ws.hematoma.ras_to_ijk[:3, 3]).astype(np.int64)
        ijk = np.clip(ijk, 0, np.array(ws.hematoma.shape) - 1)
        n_sweeps = sum(1 for i in chosen if i < len(sweeps))
        notes = [f"aspiration planner: {n_sweeps} sweeps and {len(chosen) - n_sweeps} stops cover the "
                 f"{len(universe)} voxels within {cand.aspiration_radius_mm:g} mm of a reachable tip ({added} of them "
                 f"added for what the first tour's moves left); {len(q_arr)} waypoints after joining"]
        return VisitOrder(np.zeros(0, np.int64), cand.q[:, 2].copy(), width, notes,
                          q=q_arr, tips_ras=tip_arr, voxel=ijk, direct=direct_arr)
