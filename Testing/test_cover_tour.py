"""The aspiration plan's tail: suction stops covering what the passes leave, in one tour."""

from __future__ import annotations

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial import cKDTree

from conftest import PHANTOMS, fine_move_tips as _fine, tips_inside_margin as _inside_margin
from vcpp.plan.document import PlannerParams, PlanRequest
from vcpp.planning.aspiration import LEAVE_FRACTION, grow_path, passes_swept, prune_waypoints, sweep_swept
from vcpp.planning.cover_tour import (CORNER_VOXELS, SHIFT_MM, STEP_MM, cover_stops, cover_tour, drop_costly_stops,
                                     relocate_stops, sector_order, stop_candidates)
from vcpp.planning.two_opt import moves_seconds, shortest_order
from vcpp.planning.pipeline import prepare, warm_up
from vcpp.planning.planner import candidates
from vcpp.planning.suction import SuctionGrid
from vcpp.planning.sweeps import sweep_path
from vcpp.robot.entry import transform_points
from vcpp.volume.markups import read_trajectory

RADIUS = 3.0  # the suction radius at which the rim holds the most (a quarter of the target on case7)


@pytest.fixture(scope="module")
def case7_tail():
    warm_up()
    e, t = read_trajectory(PHANTOMS / "case7.trajectory.mrk.json")
    req = PlanRequest(str(PHANTOMS / "case7.seg.nrrd"), tuple(e), tuple(t), margin_mm=2.0, aspiration_radius_mm=RADIUS)
    prep = prepare(req)
    ws = prep.workspace
    params = PlannerParams(planner="aspiration")
    cand = candidates(ws, prep.reach, params, RADIUS)
    cover = SuctionGrid(ws.hematoma, RADIUS)
    target = cover.covered(cover.voxels_of(cand.tips_ras))
    passes = sweep_path(ws, cand, RADIUS)
    swept = passes_swept(ws, cover, passes)
    leave = int(LEAVE_FRACTION * ws.hematoma.voxels)
    tour, is_pass, is_step, n_stops = cover_tour(ws, cover, cand, target, swept, passes, cand.q[cand.start], leave,
                                                 params.jump_mm)
    n_steps = int(is_step.sum())
    # what each waypoint is: the start, a pass's end, a stop or a suction step
    pass_end = np.zeros(len(tour), bool)
    pass_end[:-1] |= is_pass
    pass_end[1:] |= is_pass
    at_stop = ~pass_end & ~is_step
    at_stop[0] = False
    return prep, params, cand, cover, target, passes, swept, leave, (tour, is_pass, pass_end, at_stop), n_stops, n_steps


def test_every_pass_runs_once_as_one_move_in_the_joint_order(case7_tail):
    prep, params, cand, cover, target, passes, swept, leave, (tour, is_pass, pass_end, at_stop), n_stops, n_steps = case7_tail
    ran = {tuple(np.round(np.sort(np.stack([tour[i], tour[i + 1]]), axis=0).ravel(), 9)) for i in np.nonzero(is_pass)[0]}
    given = {tuple(np.round(np.sort(p, axis=0).ravel(), 9)) for p in passes.reshape(-1, 2, 3)}
    assert ran == given and is_pass.sum() == len(passes) // 2
    assert np.allclose(tour[0], cand.q[cand.start])


def test_the_stops_cover_what_the_passes_left_but_for_the_share_the_plan_may_leave(case7_tail):
    prep, params, cand, cover, target, passes, swept, leave, (tour, is_pass, pass_end, at_stop), n_stops, n_steps = case7_tail
    ws = prep.workspace
    # the target by a distance transform: hematoma voxels within the radius of a reachable voxel centre
    mark = np.zeros(ws.hematoma.shape, bool)
    mark[tuple(prep.reach.indices[prep.reach.reachable].T)] = True
    expected = (ndimage.distance_transform_edt(~mark, sampling=ws.hematoma.spacing) <= RADIUS) & ws.hematoma.mask
    # what the passes swept, by the independent sampler of their suction-on moves and a k-d tree
    voxels = ws.hematoma.ijk_to_ras_points(np.argwhere(expected))
    samples = [_fine(ws, a, b) for a, b in zip(passes[0::2], passes[1::2]) if _inside_margin(ws, _fine(ws, a, b))]
    by_passes = cKDTree(np.vstack(samples)).query(voxels)[0] <= RADIUS
    left = ~by_passes
    assert left.sum() > 0.15 * len(voxels)  # the rim: what the passes leave is worth a tail of its own
    # the stops are reachable voxel centres or off one, inside the margin (nearest voxels): by SHIFT_MM in
    # one or two joints (the tip moves at most the sum: l1 and l2 by their length, the rotation by its arc)
    # or by CORNER_VOXELS toward a voxel's corner (at most its diagonal), beyond SHIFT_MM for some
    tips = transform_points(ws.robot_to_ras, ws.robot.fk(tour))
    assert at_stop.sum() == n_stops and n_steps == len(tour) - 1 - n_stops - pass_end[1:].sum()
    off = cKDTree(cand.tips_ras).query(tips[at_stop])[0]
    farthest = max(2 * SHIFT_MM, np.sqrt(3) * CORNER_VOXELS * ws.hematoma.voxel_size)
    assert off.max() <= farthest + 1e-9 and (off > SHIFT_MM + 1e-6).any() and (off < 1e-6).any()
    assert all(_inside_margin(ws, t[None]) for t in tips[at_stop]) and ws.valid(tour[at_stop]).all()
    # and their balls hold all of what the passes left but for the plan's share
    by_stops = cKDTree(tips[at_stop]).query(voxels[left])[0] <= RADIUS + 1e-9
    assert (~by_stops).sum() <= leave + 0.002 * len(voxels)  # (the sampler's 0.25 mm against the plan's)


def test_every_stop_sweeps_its_ball_with_suction_on_and_a_step_is_a_quarter_millimetre_inside(case7_tail):
    prep, params, cand, cover, target, passes, swept, leave, (tour, is_pass, pass_end, at_stop), n_stops, n_steps = case7_tail
    ws = prep.workspace
    robot = ws.robot
    inside = [_inside_margin(ws, _fine(ws, a, b)) for a, b in zip(tour[:-1], tour[1:])]
    assert all(inside[i] for i in np.nonzero(is_pass)[0])
    for i in range(1, len(tour)):
        if pass_end[i]:
            continue
        if at_stop[i]:  # a stop: a move in or out of it keeps the margin (suction on there)
            assert inside[i - 1] or (i < len(inside) and inside[i]), f"stop {i} is swept with suction off only"
        else:  # a suction step from the stop before it: a quarter millimetre in a tube's length or of arc
            assert at_stop[i - 1] and inside[i - 1]
            d1, d2 = (np.abs(x - y) for x, y in zip(robot.lengths(tour[i]), robot.lengths(tour[i - 1])))
            arc = robot.tip_offset(tour[i - 1][None])[0] * abs(tour[i, 2] - tour[i - 1, 2])
            assert all(min(abs(d), abs(d - STEP_MM)) < 1e-9 for d in (d1, d2)) and arc <= STEP_MM + 1e-9
            assert max(d1, d2, arc) > 0.9 * STEP_MM
    assert n_steps > 0 and robot.within_limits(tour).all() and ws.valid(tour).all()


def test_the_tour_is_two_opt_optimal_in_move_time_and_no_slower_than_its_sector_order(case7_tail):
    prep, params, cand, cover, target, passes, swept, leave, tour, n_stops, n_steps = case7_tail
    ws = prep.workspace
    robot = ws.robot
    rng = np.random.default_rng(5)
    # 24 stops within 6 mm of a reachable tip: every move between them is direct (the jump limit is 15 mm)
    for centre in rng.permutation(len(cand))[:50]:
        near = np.nonzero(np.linalg.norm(cand.tips_ras - cand.tips_ras[centre], axis=1) <= 6.0)[0]
        if len(near) < 24:
            continue
        q = cand.q[rng.choice(near, 24, replace=False)]
        i, j = np.triu_indices(len(q), 1)
        if ws.motions_valid(q[i], q[j]).all() and not (cand.radial[near] < 1e-6).any():
            break
    else:
        pytest.fail("no set of stops with direct moves found")

    def total(p):
        return float(robot.move_time(p[:-1], p[1:]).sum())

    order, _ = shortest_order(ws, np.stack([q, q], axis=1), np.zeros((len(q), 2), bool), params.jump_mm)
    assert order[0] == 0 and sorted(order) == list(range(len(q)))
    best = q[order]
    assert total(best) <= total(q) + 1e-9
    # local optimality, by brute force over every reversal of the open path (the first stop fixed)
    for a in range(len(q) - 2):
        for b in range(a + 2, len(q)):
            trial = np.concatenate([best[:a + 1], best[a + 1:b + 1][::-1], best[b + 1:]])
            assert total(trial) >= total(best) - 1e-9


def test_the_kicks_never_lose_time_and_keep_every_stop_once(case7_tail, monkeypatch):
    """The kicked 2-opt keeps an order only when it is quicker: over subsets of the case's stops, each
    started from a shuffled order, it is never slower than 2-opt alone (the same moves, timed by the
    robot), and quicker on some."""
    import vcpp.planning.two_opt as two_opt

    prep, params, cand, cover, target, passes, swept, leave, (tour, is_pass, pass_end, at_stop), n_stops, n_steps = case7_tail
    ws = prep.workspace
    rng = np.random.default_rng(11)
    stops = np.nonzero(at_stop)[0]
    gains = []
    for size in (20, 40, 80, 160, len(stops)):
        q = tour[np.r_[0, rng.permutation(stops)[:size]]]
        ends = np.stack([q, q], axis=1)
        none = np.zeros((len(q), 2), bool)

        def total(order):
            p = q[order]
            return float(ws.robot.move_time(p[:-1], p[1:]).sum())

        monkeypatch.setattr(two_opt, "KICKS", 1000)
        kicked, _ = shortest_order(ws, ends, none, np.inf)
        monkeypatch.setattr(two_opt, "KICKS", 0)
        plain, _ = shortest_order(ws, ends, none, np.inf)
        assert sorted(kicked) == sorted(plain) == list(range(len(q))) and kicked[0] == 0
        assert total(kicked) <= total(plain) + 1e-9
        gains.append(total(plain) - total(kicked))
    assert max(gains) > 0


def test_the_joint_order_takes_less_time_than_the_passes_and_a_greedy_path_and_sweeps_as_much(case7_tail):
    """The passes in their order and the greedy path grown from their end (the plan before the tour) as
    the second method."""
    prep, params, cand, cover, target, passes, swept, leave, (tour, *_), n_stops, n_steps = case7_tail
    ws = prep.workspace
    greedy, _ = grow_path(ws, cover, cand, target, leave, params, start=passes[-1], swept=swept)
    before = np.vstack([cand.q[cand.start][None], passes, prune_waypoints(ws, cover, greedy, target, params.jump_mm)[1:]])
    rest, _ = grow_path(ws, cover, cand, target, leave, params, start=tour[-1], swept=sweep_swept(ws, cover, tour))
    now = np.vstack([tour, rest[1:]])

    def total(p):
        return float(ws.robot.move_time(p[:-1], p[1:]).sum())

    def covered(p):
        return int(np.isin(target, sweep_swept(ws, cover, p)).sum())

    assert total(now) < 0.75 * total(before)
    assert covered(now) >= covered(before) - 0.002 * len(target)


def test_passes_keep_their_ends_and_two_opt_finds_no_quicker_reversal(case7_tail):
    """The passes in 2-opt order: each still a pass (one piece, run either way), and on nine of them
    no reversal of a stretch (every pass in it run the other way) shortens the moves between them."""
    prep, params, cand, cover, target, passes, swept, leave, tour, n_stops, n_steps = case7_tail
    ws = prep.workspace
    robot = ws.robot
    pieces = passes.reshape(-1, 2, 3)
    l1, l2 = robot.lengths(passes)
    assert np.allclose(l2[0::2], l2[1::2])  # each pass on its cylinder
    start = cand.q[cand.start]
    chosen = [np.stack([start, start])]
    for piece in pieces:  # up to nine whose moves between ends all pass the motion check (no retraction costs)
        have = np.concatenate(chosen)
        a, b = np.repeat(have, 2, axis=0), np.tile(piece, (len(have), 1))
        if len(chosen) < 10 and ws.motions_valid(a, b).all():
            chosen.append(piece)
    ends = np.stack(chosen)
    assert len(ends) >= 7
    order, flipped = shortest_order(ws, ends, np.zeros(ends.shape[:2], bool), np.inf)
    assert order[0] == 0 and not flipped[0] and sorted(order) == list(range(len(ends)))

    def between(seq):  # seq: (m, 2, 3) in running order
        return float(robot.move_time(seq[:-1, 1], seq[1:, 0]).sum())

    best = ends[order].copy()
    best[flipped] = best[flipped][:, ::-1]
    assert between(best) <= between(ends) + 1e-9
    for a in range(len(best) - 2):
        for b in range(a + 2, len(best)):
            trial = np.concatenate([best[:a + 1], best[a + 1:b + 1][::-1, ::-1], best[b + 1:]])
            assert between(trial) >= between(best) - 1e-9


def _stops_in_sector_order(case7_tail, leave: int):
    """What the passes left (padded flat mask), where stops may be, and the set cover's stops leaving at
    most ``leave`` voxels, in sector order from the start (the tour before 2-opt)."""
    prep, params, cand, cover, target, passes, swept = case7_tail[:7]
    ws = prep.workspace
    want = np.zeros(cover.size, bool)
    want[target] = True
    want[swept] = False
    where = stop_candidates(ws, cand)
    stops = where[cover_stops(ws, cover, where, want.copy(), want, leave)]
    return want, where, stops[sector_order(ws, stops, float(cand.q[cand.start][2]), RADIUS)]


def test_moving_the_stops_keeps_every_voxel_they_held_and_only_saves_time(case7_tail):
    """Stops of the set cover in sector order (the tour before 2-opt), moved by relocate_stops: the
    moved stops still hold every voxel the first ones held (a k-d tree over the voxel centres, the
    metric's distance rule), the moves take less time than before, each within the jump limit and
    passing the motion check, and every stop is one of the places a stop may be."""
    prep, params, cand, cover, target, passes, swept, leave, tour, n_stops, n_steps = case7_tail
    ws, robot = prep.workspace, prep.workspace.robot
    want, where, stops = _stops_in_sector_order(case7_tail, leave)
    start = cand.q[cand.start]
    moved = relocate_stops(ws, cover, where, [np.stack([start, start])] + list(stops), want, params.jump_mm)
    assert np.allclose(moved[0], start) and all(p.ndim == 1 for p in moved[1:])
    after = np.array(moved[1:])
    before_q, after_q = np.vstack([start[None], stops]), np.vstack([start[None], after])

    def total(p):
        return float(robot.move_time(p[:-1], p[1:]).sum())

    assert total(after_q) < 0.97 * total(before_q) and len(after) <= len(stops)
    # every voxel the first stops held (of those wanted), within the radius of a moved stop
    voxels = ws.hematoma.ijk_to_ras_points(cover.centres(np.nonzero(want)[0]).astype(float))
    held = cKDTree(transform_points(ws.robot_to_ras, robot.fk(stops))).query(voxels)[0] <= RADIUS + 1e-9
    still = cKDTree(transform_points(ws.robot_to_ras, robot.fk(after))).query(voxels[held])[0] <= RADIUS + 1e-9
    assert held.sum() > 100 and still.all()
    # every move the path did not have (into and out of a moved stop, past a dropped one): within the jump
    # limit, passing the motion check
    new = cKDTree(stops).query(after)[0] > 1e-12
    assert new.sum() > 10 and (cKDTree(where).query(after)[0] < 1e-12).all()
    had = {(tuple(a), tuple(b)) for a, b in zip(before_q[:-1], before_q[1:])}
    into = np.array([i for i in range(len(after_q) - 1) if (tuple(after_q[i]), tuple(after_q[i + 1])) not in had])
    tips = transform_points(ws.robot_to_ras, robot.fk(after_q))
    assert (np.linalg.norm(tips[into + 1] - tips[into], axis=1) <= params.jump_mm).all()
    assert ws.motions_valid(after_q[into], after_q[into + 1]).all()


def test_dropping_the_costliest_stops_spends_only_the_share_and_only_saves_time(case7_tail):
    """A full set cover (nothing left) in sector order, then drop_costly_stops with the plan's share: what no
    stop holds any more (a k-d tree over the voxel centres) is at most the share, the stops kept are the
    first ones in their order, and the path takes less time as the motion assembly runs it (a move within
    the jump limit that passes the motion check directly, any other through the retraction path: sheathe
    the curve, move the outer tube and turn, unsheathe). With no share, nothing is lost."""
    prep, params, cand, cover, target, passes, swept, leave, tour, n_stops, n_steps = case7_tail
    ws, robot = prep.workspace, prep.workspace.robot
    want, where, stops = _stops_in_sector_order(case7_tail, 0)
    start = cand.q[cand.start]
    path = [np.stack([start, start])] + list(stops)
    kept = np.array(drop_costly_stops(ws, cover, path, want, leave, params.jump_mm)[1:])
    voxels = ws.hematoma.ijk_to_ras_points(cover.centres(np.nonzero(want)[0]).astype(float))

    def unheld(q):
        return int((cKDTree(transform_points(ws.robot_to_ras, robot.fk(q))).query(voxels)[0] > RADIUS + 1e-9).sum())

    assert unheld(stops) == 0 and 0 < unheld(kept) <= leave and len(kept) < len(stops)
    # with no share to spend only stops that hold nothing of their own go
    assert unheld(np.array(drop_costly_stops(ws, cover, path, want, 0, params.jump_mm)[1:])) == 0
    index = cKDTree(stops).query(kept)
    assert (index[0] < 1e-12).all() and (np.diff(index[1]) > 0).all()  # a subsequence of the first stops

    def each(p):
        tips = transform_points(ws.robot_to_ras, robot.fk(p))
        direct = (np.linalg.norm(np.diff(tips, axis=0), axis=1) <= params.jump_mm) & ws.motions_valid(p[:-1], p[1:])
        (l1a, l2a), (l1b, l2b) = robot.lengths(p[:-1]), robot.lengths(p[1:])
        turn = np.abs(robot.angle_difference(p[:-1, 2], p[1:, 2])) / robot.v_alpha
        retract = (l2a + l2b) / robot.v_beta + np.maximum(np.abs(l1b - l1a) / robot.v_beta, turn)
        return np.where(direct, robot.move_time(p[:-1], p[1:]), retract), direct

    before_q, after_q = np.vstack([start[None], stops]), np.vstack([start[None], kept])
    assert each(after_q)[0].sum() < each(before_q)[0].sum() - 1.0
    # the cost the drops were weighed by is the same, move by move (off the axis, where a turn costs time),
    # on the tour and on moves between stops in a shuffled order (most of them too long to run directly)
    shuffled = stops[np.random.default_rng(0).permutation(len(stops))]
    for p in (after_q, shuffled):
        t, direct = each(p)
        off = (robot.tip_offset(p[:-1]) > 1e-6) & (robot.tip_offset(p[1:]) > 1e-6)
        assert np.allclose(moves_seconds(ws, p[:-1], p[1:], params.jump_mm)[off], t[off])
    assert (~direct).sum() > 10
