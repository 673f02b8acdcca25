"""The aspiration-aware planner (stops and sweeps for the suction radius) and the trajectory search."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage

from conftest import PHANTOMS, ellipsoid, labelmap_of, sphere, write_nrrd_labelmap
from conftest import fine_move_tips as _fine, tips_inside_margin as _inside_margin
from vcpp.plan.document import PlannerParams, PlanRequest
from vcpp.planning.aspiration import LEAVE_FRACTION, move_tips
from vcpp.planning.suction import ball_offsets
from vcpp.planning.pipeline import plan_prepared, prepare, warm_up
from vcpp.volume.markups import read_trajectory

#: one worker runs them all: their module fixture plans once
pytestmark = pytest.mark.xdist_group("case7_plans")



def request_for(case: int, **kw) -> PlanRequest:
    e, t = read_trajectory(PHANTOMS / f"case{case}.trajectory.mrk.json")
    return PlanRequest(str(PHANTOMS / f"case{case}.seg.nrrd"), tuple(e), tuple(t), **kw)


def test_ball_offsets_count_the_lattice_points_of_a_ball():
    # x^2 + y^2 + z^2 <= 4 on the integer lattice: 1 + 6 + 12 + 8 + 6 = 33 points
    assert len(ball_offsets(np.ones(3), 2.0)) == 33
    # anisotropic: 0.5 mm along i doubles the reach in voxels along that axis only
    off = ball_offsets(np.array([0.5, 1.0, 1.0]), 1.0)
    assert off[:, 0].max() == 2 and off[:, 1].max() == 1 and off[:, 2].max() == 1


@pytest.fixture(scope="module")
def case7_plans():
    warm_up()
    req = request_for(7, aspiration_radius_mm=2.0)
    prep = prepare(req)
    return req, prep, {p: plan_prepared(req, prep, PlannerParams(planner=p)) for p in ("vcpp", "aspiration")}


def test_aspiration_plan_keeps_every_rule_and_needs_a_fraction_of_the_stops(case7_plans):
    req, prep, res = case7_plans
    ws = prep.workspace
    p = res["aspiration"].plan
    assert p.kind[0] == "start" and len(p) > 10
    assert ws.robot.within_limits(p.q).all()
    assert ws.valid(p.q).all()
    assert ws.motions_valid(p.q[:-1], p.q[1:]).all()
    # independent count of the target: hematoma voxels within 2 mm of a reachable voxel centre (EDT)
    reach = prep.reach
    mark = np.zeros(ws.hematoma.shape, bool)
    mark[tuple(reach.indices[reach.reachable].T)] = True
    target = (ndimage.distance_transform_edt(~mark, sampling=ws.hematoma.spacing) <= 2.0) & ws.hematoma.mask
    m_a, m_v = res["aspiration"].metrics, res["vcpp"].metrics
    # what the plan sweeps with suction on covers the target but for the share it may leave and for what
    # only moves grazing the margin's edge would sweep (suction off there): within 1.5 points of it,
    # and within 1 point of VCPP's suction-on sweep
    assert m_a["swept_coverage_in_margin"] * ws.hematoma.voxels >= target.sum() - (LEAVE_FRACTION + 0.015) * ws.hematoma.voxels
    assert m_a["swept_coverage_in_margin"] >= m_v["swept_coverage_in_margin"] - 0.0125
    # the rim is a tour of suction stops (one per ball the passes left), VCPP a stop per voxel
    assert m_v["waypoints"] / m_a["waypoints"] >= 4
    assert m_v["est_time_min"] / m_a["est_time_min"] >= 4


def _reachable_target(prep, radius):
    """Hematoma voxels within ``radius`` mm of a reachable voxel centre, by a Euclidean distance transform."""
    ws, reach = prep.workspace, prep.reach
    mark = np.zeros(ws.hematoma.shape, bool)
    mark[tuple(reach.indices[reach.reachable].T)] = True
    return (ndimage.distance_transform_edt(~mark, sampling=ws.hematoma.spacing) <= radius) & ws.hematoma.mask


def _aspiration_inputs(prep, radius=2.0):
    """What the aspiration planner starts from on a prepared case: its parameters, the candidates, the
    suction grid and the target (padded flat voxels within ``radius`` of a reachable centre)."""
    from vcpp.planning.suction import SuctionGrid
    from vcpp.planning.planner import candidates

    params = PlannerParams(planner="aspiration")
    cand = candidates(prep.workspace, prep.reach, params, radius)
    cover = SuctionGrid(prep.workspace.hematoma, radius)
    return params, cand, cover, cover.covered(cover.voxels_of(cand.tips_ras))


@pytest.fixture(scope="module")
def case7_grown(case7_plans):
    from vcpp.planning.aspiration import grow_path

    req, prep, res = case7_plans
    ws = prep.workspace
    params, cand, cover, target = _aspiration_inputs(prep)
    # every other hematoma voxel counts in the gains too (most of them out of any reach): the path
    # still ends once the target is swept
    extra = np.setdiff1d(cover.flat(np.argwhere(ws.hematoma.mask)), target)
    q, relocations = grow_path(ws, cover, cand, target, 0, params, extra)
    return ws, cover, cand, target, q, relocations


def test_a_path_grown_to_the_end_sweeps_every_voxel_the_voxel_plan_sweeps_inside_the_margin(case7_plans, case7_grown):
    from vcpp.planning.metrics import sweep_split

    req, prep, res = case7_plans
    ws, cover, cand, target, q, relocations = case7_grown
    expected = _reachable_target(prep, 2.0)
    assert len(target) == expected.sum()  # the planner's target is this one
    _, in_margin, _ = sweep_split(ws, q, 2.0)
    assert not (expected & ~in_margin).any()
    # and a seventh of the stops did it (grown to the very last voxel, which the exact rule and the
    # margin's edge make the tail's stops sweep one or two at a time)
    assert len(q) < 0.15 * prep.reach.reachable_voxels


def test_grown_moves_keep_the_tip_inside_the_margin_but_for_relocations(case7_grown):
    ws, cover, cand, target, q, relocations = case7_grown
    outside = sum(not _inside_margin(ws, move_tips(ws, a, b)) for a, b in zip(q[:-1], q[1:]))
    assert 0 < relocations < len(q) and outside <= relocations
    assert ws.valid(q).all()


def test_move_gains_count_what_a_move_sweeps_once_and_refuse_moves_leaving_the_margin(case7_grown):
    from scipy.spatial import cKDTree

    from vcpp.planning.aspiration import move_gains

    ws, cover, cand, target, q, relocations = case7_grown
    rng = np.random.default_rng(7)
    need_ijk = np.argwhere(ws.hematoma.mask)
    need_ijk = need_ijk[rng.random(len(need_ijk)) < 0.5]  # half the hematoma, at random
    need = np.zeros(cover.size, bool)
    need[cover.flat(need_ijk)] = True
    need_grid = np.zeros(ws.hematoma.shape, bool)
    need_grid[tuple(need_ijk.T)] = True
    a = cand.q[0]
    ends = cand.q[rng.choice(len(cand), 40, replace=False)]
    gains = move_gains(ws, cover, need, a, ends)
    assert (gains == -1).any() and (gains > 0).any()
    for b, g in zip(ends, gains):
        tips = move_tips(ws, a, b)
        if not _inside_margin(ws, _fine(ws, a, b)):
            assert g == -1  # a move an independent 0.25 mm sampler sees leave the margin is refused
        elif g >= 0:  # a second count: needed voxel centres within 2 mm of a tip sample, by a k-d tree
            d, _ = cKDTree(tips).query(ws.hematoma.ijk_to_ras_points(need_ijk))
            assert g == int((d <= 2.0 + 1e-9).sum())
        # (a move that grazes the margin's edge between two samples may be refused too: the rule is
        # conservative, never the other way)


def test_joining_drops_a_waypoint_on_the_way_and_keeps_a_detour_that_sweeps_alone(case7_grown):
    from vcpp.planning.aspiration import prune_waypoints

    ws, cover, cand, target, q, relocations = case7_grown
    # two consecutive grown waypoints with a direct move inside the margin, and the middle of that move
    i = next(i for i in range(len(q) - 1) if _inside_margin(ws, move_tips(ws, q[i], q[i + 1]))
             and np.linalg.norm(ws.robot.fk(q[i]) - ws.robot.fk(q[i + 1])) > 3.0)
    a, b = q[i], q[i + 1]
    mid = ws.robot.interpolate(a, b, np.array([0.5]))[0]
    assert len(prune_waypoints(ws, cover, np.array([a, mid, b]), target, 15.0)) == 2
    # a stop whose ball holds target voxels the move a -> b misses stays
    swept = cover.swept_by(move_tips(ws, a, b))
    for c in cand.q[np.argsort(np.linalg.norm(cand.q - mid, axis=1))][5:]:
        alone = np.setdiff1d(cover.swept_by(move_tips(ws, c, c)), swept)
        if len(alone) and all(_inside_margin(ws, move_tips(ws, x, y)) for x, y in ((a, c), (c, b))) and \
                ws.motions_valid(np.array([a, c]), np.array([c, b])).all():
            kept = prune_waypoints(ws, cover, np.array([a, c, b]), np.union1d(target, alone), 15.0)
            assert len(kept) == 3
            break
    else:
        pytest.fail("no detour found")


def test_swept_share_per_waypoint_is_what_the_path_cut_there_sweeps(case7_plans):
    from vcpp.planning.metrics import sweep_split

    req, prep, res = case7_plans
    ws = prep.workspace
    for name, out in res.items():
        q, swept = out.plan.q, out.swept_until
        assert len(swept) == len(q) and np.all(np.diff(swept) >= 0)
        assert swept[-1] == pytest.approx(out.metrics["swept_coverage"], abs=1e-12)
        for k in (0, 1, len(q) // 3, len(q) - 2):  # a second method: the metric's sweep of the path up to k
            cut = sweep_split(ws, q[:k + 1], 2.0, suction=out.suction[:k + 1])[0]
            assert swept[k] * ws.hematoma.voxels == pytest.approx(cut.sum(), abs=1e-6)


def test_execution_estimate_is_moves_plus_dwell_where_the_planner_stops(case7_plans):
    req, prep, res = case7_plans
    r = prep.workspace.robot
    for name, out in res.items():
        q = out.plan.q
        moves = sum(max(abs(b[0] - a[0]) / r.v_beta, abs(b[1] - a[1]) / r.v_beta,
                        abs((b[2] - a[2] + np.pi) % (2 * np.pi) - np.pi) / r.v_alpha) for a, b in zip(q[:-1], q[1:]))
        visits = sum(1 for k, v in zip(out.plan.kind, out.plan.voxel) if k != "via" and v[0] >= 0)
        dwell = req.dwell_s if name != "aspiration" else 0.0  # a path that sweeps as it moves does not stop
        assert out.metrics["est_time_s"] == pytest.approx(moves + dwell * visits, rel=1e-9)
        assert out.metrics["dwell_s"] == dwell
        assert out.metrics["est_time_min"] == pytest.approx(out.metrics["est_time_s"] / 60)


def _shape_file(tmp_path, inside, name, half=30.0):
    data, m = labelmap_of(inside, (1.0, 1.0, 1.0), np.eye(3), (0.0, 0.0, 0.0), half)
    path = tmp_path / f"{name}.nrrd"
    write_nrrd_labelmap(path, data, m)
    return path


def test_trajectory_score_is_the_same_for_every_direction_through_a_sphere(tmp_path):
    from vcpp.trajectory import cone_directions, score_candidates

    path = _shape_file(tmp_path, sphere((0, 0, 0), 22.0), "sphere")
    req = PlanRequest(str(path), (0.0, 0.0, 80.0), (0.0, 0.0, 0.0))
    dirs = cone_directions(np.array([0.0, 0.0, -1.0]), 60.0, 12)
    cands, lv = score_candidates(req, -dirs * 80.0, np.zeros(3), ["r17"])
    res = np.array([c.residual_ml for c in cands])
    assert all(c.status == "ok" for c in cands) and res.max() < lv.grid.volume_ml
    # symmetric up to the lattice: one voxel layer over the reachable region's boundary (a sphere
    # of ~17 mm) is ~3.6 ml, 8 % of this volume; the scores agree to within half of that
    assert res.max() - res.min() <= 0.04 * lv.grid.volume_ml


def test_trajectory_along_the_long_axis_is_not_worse_than_the_short_one(tmp_path):
    from vcpp.trajectory import score_candidates

    path = _shape_file(tmp_path, ellipsoid((0, 0, 0), (12.0, 12.0, 26.0), np.eye(3)), "ellipsoid", half=32.0)
    req = PlanRequest(str(path), (0.0, 0.0, 90.0), (0.0, 0.0, 0.0))
    long_axis = np.array([[0.0, 0.0, 90.0]])
    short_axis = np.array([[90.0, 0.0, 0.0]])
    (c_long,), _ = score_candidates(req, long_axis, np.zeros(3), ["r17"])
    (c_short,), _ = score_candidates(req, short_axis, np.zeros(3), ["r17"])
    assert c_long.residual_ml <= c_short.residual_ml


def test_chosen_trajectory_residual_matches_a_full_plan_with_it():
    from vcpp.trajectory import search

    req = request_for(5)
    result = search(req, target=req.target_ras, cone_deg=25.0, candidates=8, tubes=["r17"])
    best = result.best[0]
    assert best.residual_ml <= result.reference.residual_ml + 1e-9 or result.best[0].angle_deg == 0
    from dataclasses import replace

    full = plan_prepared(*(lambda r: (r, prepare(r)))(replace(req, entry_ras=tuple(best.entry_ras),
                                                               target_ras=tuple(best.target_ras))))
    full_residual_in_margin = full.metrics["planned_piece_ml"] * (1 - full.metrics["swept_coverage_in_margin"])
    # the score is what the suction at the reachable voxel centres clears; the plan's path sweeps a
    # little more between them: within 3 % of the hematoma
    # and suction is off on the moves that graze the margin's edge: within 3 % either way
    assert abs(best.residual_ml - full_residual_in_margin) <= 0.03 * full.metrics["planned_piece_ml"]


def test_cli_trajectory_writes_ranking_markups_picture_and_plans(tmp_path):
    e, t = read_trajectory(PHANTOMS / "case7.trajectory.mrk.json")
    r = subprocess.run([sys.executable, "-m", "vcpp", "trajectory", str(PHANTOMS / "case7.seg.nrrd"),
                        "--entry=" + ",".join(map(str, e)), "--target", "auto", "--candidates", "6", "--tubes", "17,21",
                        "--plans", "1", "--out", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = (tmp_path / "ranking.csv").read_text().splitlines()
    assert len(rows) == 1 + 12
    summary = json.loads((tmp_path / "search.json").read_text())
    residuals = [float(x.split(",")[rows[0].split(",").index("residual_ml")]) for x in rows[1:]]
    assert residuals == sorted(residuals) and summary["best"][0]["residual_ml"] == pytest.approx(residuals[0])
    e1, t1 = read_trajectory(tmp_path / "trajectory_1.mrk.json")
    assert np.allclose(t1, summary["target_ras"])
    assert (tmp_path / "directions.png").stat().st_size > 10_000
    assert (tmp_path / "plan_1" / "plan.json").exists()


def test_entry_region_points_are_the_candidates(tmp_path):
    from vcpp.trajectory import search
    from vcpp.volume.markups import write_markups

    req = request_for(6)
    e = np.asarray(req.entry_ras)
    region = np.array([e, e + [8.0, 0, 0], e + [0, 8.0, 0]])
    write_markups(tmp_path / "region.mrk.json", "Fiducial", region, ["a", "b", "c"], "Entry region")
    res = search(req, target=req.target_ras, entry_region=str(tmp_path / "region.mrk.json"), tubes=["r17", "r21"])
    assert len(res.candidates) == 6
    got = {tuple(np.round(c.entry_ras, 6)) for c in res.candidates}
    assert got == {tuple(np.round(p, 6)) for p in region}  # the region's points, read back through LPS
    assert all(c.status == "ok" for c in res.candidates)


def test_suction_is_off_on_moves_that_leave_the_margin_and_only_suction_on_moves_sweep(case7_plans):
    """An independent sampler (0.25 mm) of every move: a move with suction on keeps the tip inside the
    margin-shrunk volume all the way; the swept coverage is what the suction-on moves sweep."""
    from scipy.spatial import cKDTree

    req, prep, res = case7_plans
    ws = prep.workspace
    out = res["aspiration"]
    q, on = out.plan.q, out.suction
    assert not on[0] and on.any()
    assert not on[[k == "via" for k in out.plan.kind]].any()
    kept = []
    for j in range(1, len(q)):
        tips = _fine(ws, q[j - 1], q[j])
        if on[j]:
            assert _inside_margin(ws, tips), f"suction on for move {j}, which leaves the margin"
            kept.append(tips)
    # the swept share counts the suction-on moves only: a k-d tree over their samples agrees within the
    # sampling's own difference (0.25 mm here against half a voxel in the metric)
    d, _ = cKDTree(np.vstack(kept)).query(ws.hematoma.ijk_to_ras_points(ws.hematoma.indices()))
    share = float((d <= 2.0).mean())
    assert abs(share - out.metrics["swept_coverage"]) < 0.01
    assert out.metrics["suction_off_moves"] == int((~on[1:]).sum())


def test_sweep_passes_run_helices_with_both_joints_at_their_limits_inside_the_margin(case7_plans):
    """Each pass of the coordinated sweep keeps l2 and moves l1 and alpha together at their limits: the
    tip on a helix about the entry axis (its distance from the axis and its climb per radian fixed) at
    sqrt(v^2 + (d v_alpha)^2), inside the margin by an independent 0.25 mm sampler."""
    from vcpp.planning.planner import candidates
    from vcpp.planning.sweeps import sweep_path

    req, prep, res = case7_plans
    ws = prep.workspace
    robot = ws.robot
    cand = candidates(ws, prep.reach, PlannerParams(planner="aspiration"), 2.0)
    q = sweep_path(ws, cand, 2.0)
    assert len(q) >= 20 and len(q) % 2 == 0
    a, b = q[0::2], q[1::2]
    la1, la2 = robot.lengths(a)
    lb1, lb2 = robot.lengths(b)
    assert np.allclose(la2, lb2)  # the curve stays
    assert np.all(np.abs(lb1 - la1) >= 1.0 - 1e-9)
    axis = ws.robot_to_ras[:3, 2] / np.linalg.norm(ws.robot_to_ras[:3, 2])
    origin = ws.robot_to_ras[:3, 3]
    helices = 0
    for qa, qb, l2 in zip(a, b, la2):
        tips = _fine(ws, qa, qb)
        assert _inside_margin(ws, tips)
        rel = tips - origin
        along = rel @ axis
        radial = np.linalg.norm(rel - along[:, None] * axis, axis=1)
        d = robot.radial_offset(l2)
        assert np.allclose(radial, d, atol=1e-6)  # on its cylinder all the way
        dl1 = abs(float(robot.lengths(qb)[0] - robot.lengths(qa)[0]))
        dalpha = abs(float(robot.angle_difference(qa[2], qb[2])))
        t = robot.move_time(qa, qb)
        assert t == pytest.approx(dl1 / robot.v_beta, rel=1e-9)  # l1 at its limit
        if d > 1e-6:  # off the axis: alpha at its limit too, and the tip at the helix's speed
            helices += 1
            assert t == pytest.approx(dalpha / robot.v_alpha, rel=1e-9)
            length = float(np.linalg.norm(np.diff(tips, axis=0), axis=1).sum())
            assert length / t == pytest.approx(np.hypot(robot.v_beta, d * robot.v_alpha), rel=1e-3)
        else:  # the axis itself: straight along it
            assert np.linalg.norm(np.cross(tips[-1] - tips[0], axis)) < 1e-9
    assert helices >= 10
    assert ws.motions_valid(a, b).all()


def test_the_coordinated_passes_sweep_faster_than_the_greedy_path_and_the_plan_sweeps_as_much(case7_plans):
    """On case7 at 2 mm: the passes sweep half the target or more at several times the greedy path's rate
    (clot per second of motion), and the plan that starts with them sweeps as much as the greedy path alone."""
    from vcpp.planning.aspiration import AspirationPlanner, beyond_target, grow_path, prune_waypoints, sweep_swept
    from vcpp.planning.sweeps import sweep_path

    req, prep, res = case7_plans
    ws = prep.workspace
    params, cand, cover, target = _aspiration_inputs(prep)
    leave = int(0.005 * ws.hematoma.voxels)
    extra = beyond_target(ws, cover, cand, target)  # as the planner's own greedy path counts them
    alone, _ = grow_path(ws, cover, cand, target, leave, params, extra)
    alone = prune_waypoints(ws, cover, alone, target, params.jump_mm)
    passes = sweep_path(ws, cand, 2.0)
    kept = AspirationPlanner().plan_stops(ws, cand, params).q

    def motion(q):
        return float(ws.robot.move_time(q[:-1], q[1:]).sum())

    def swept(q):
        return int(np.isin(target, sweep_swept(ws, cover, q)).sum())

    assert swept(passes) >= 0.5 * len(target)  # (lines 1.7 r apart: the tail's stops fill the gaps)
    assert swept(passes) / motion(passes) >= 2 * swept(alone) / motion(alone)
    assert swept(kept) >= swept(alone) - 0.005 * len(target)
