"""The aspiration-aware planner (stops and sweeps for the suction radius) and the trajectory search."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage

from conftest import PHANTOMS, ellipsoid, labelmap_of, sphere, write_nrrd_labelmap
from vcpp.plan.document import PlannerParams, PlanRequest
from vcpp.planning.aspiration import ball_offsets, greedy_cover, move_tips
from vcpp.planning.pipeline import plan_prepared, prepare, warm_up
from vcpp.volume.markups import read_trajectory


def request_for(case: int, **kw) -> PlanRequest:
    e, t = read_trajectory(PHANTOMS / f"case{case}.trajectory.mrk.json")
    return PlanRequest(str(PHANTOMS / f"case{case}.seg.nrrd"), tuple(e), tuple(t), **kw)


def test_ball_offsets_count_the_lattice_points_of_a_ball():
    # x^2 + y^2 + z^2 <= 4 on the integer lattice: 1 + 6 + 12 + 8 + 6 = 33 points
    assert len(ball_offsets(np.ones(3), 2.0)) == 33
    # anisotropic: 0.5 mm along i doubles the reach in voxels along that axis only
    off = ball_offsets(np.array([0.5, 1.0, 1.0]), 1.0)
    assert off[:, 0].max() == 2 and off[:, 1].max() == 1 and off[:, 2].max() == 1


def test_greedy_cover_takes_the_largest_sets_and_stops_when_covered():
    sets = [np.array([0, 1, 2, 3]), np.array([3, 4]), np.array([4, 5]), np.array([0, 5])]
    chosen = greedy_cover(sets, np.zeros(4), np.arange(6))
    assert chosen[0] == 0 and set(chosen) == {0, 2}
    assert greedy_cover(sets, np.zeros(4), np.arange(6), leave=2) == [0]


def test_an_element_is_inserted_where_it_adds_the_least_time_and_never_inside_a_sweep():
    from vcpp.planning.aspiration import insert_element
    from vcpp.robot.kinematics import robot_by_name

    robot = robot_by_name("r17")
    q = np.array([[-200.0, -150.0, 0.0], [-190.0, -150.0, 0.0], [-190.0, -140.0, 0.5]])
    tips = robot.fk(q)
    direct = np.array([True, False])  # 0 -> 1 slides along a sweep, 1 -> 2 is a free move
    # a stop halfway along the free move costs no time there: synchronous moves add up along a line
    stop = (q[1] + q[2]) / 2
    q2, t2, d2 = insert_element(robot, q, tips, direct, stop[None], robot.fk(stop)[None])
    assert np.allclose(q2, [q[0], q[1], stop, q[2]]) and d2.tolist() == [True, False, False]
    # the same stop at the middle of the sweep would add no time either, but would cut the sweep
    mid_sweep = (q[0] + q[1]) / 2
    q3, _, d3 = insert_element(robot, q, tips, direct, mid_sweep[None], robot.fk(mid_sweep)[None])
    assert not np.allclose(q3[1], mid_sweep) and d3[0]
    # a sweep appended after the last waypoint: into it free, along it a slide
    ends = np.array([[-185.0, -140.0, 0.5], [-170.0, -140.0, 0.5]])
    q4, _, d4 = insert_element(robot, q, tips, direct, ends, robot.fk(ends))
    assert len(q4) == 5 and len(d4) == 4 and d4[-1] and not d4[-2]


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
    # what the plan sweeps with the tip inside the margin covers the target but for the 0.3 % it may leave
    assert m_a["swept_coverage_in_margin"] * ws.hematoma.voxels >= target.sum() - 0.003 * ws.hematoma.voxels - 1
    assert abs(m_a["swept_coverage_in_margin"] - m_v["swept_coverage_in_margin"]) <= 0.01
    assert m_v["waypoints"] / m_a["waypoints"] >= 8
    assert m_v["est_time_min"] / m_a["est_time_min"] >= 4


def test_aspiration_sweeps_keep_the_tip_inside_the_margin(case7_plans):
    from vcpp.planning.aspiration import AspirationPlanner
    from vcpp.planning.planner import candidates

    req, prep, res = case7_plans
    ws = prep.workspace
    vo = AspirationPlanner().order(ws, candidates(ws, prep.reach, PlannerParams(planner="aspiration"), 2.0),
                                   PlannerParams(planner="aspiration"))
    sweeps = np.nonzero(vo.direct)[0]
    assert len(sweeps) > 5
    m = ws.tips.ras_to_ijk
    for i in sweeps:
        tips = move_tips(ws, vo.q[i], vo.q[i + 1])
        ijk = np.rint(tips @ m[:3, :3].T + m[:3, 3]).astype(int)  # nearest voxel, as the margin rule
        assert ws.tips.mask[tuple(ijk.T)].all()


def test_axial_sweeps_move_the_tip_parallel_to_the_axis_inside_the_margin(case7_plans):
    from vcpp.planning.aspiration import axial_candidates
    from vcpp.planning.planner import candidates
    from vcpp.robot.entry import transform_points

    req, prep, res = case7_plans
    ws = prep.workspace
    sweeps = axial_candidates(ws, candidates(ws, prep.reach, PlannerParams(planner="aspiration"), 2.0))
    assert len(sweeps) > 10
    inv = np.linalg.inv(ws.robot_to_ras)
    m = ws.tips.ras_to_ijk
    for qs, tips in sweeps:
        l1, l2 = ws.robot.lengths(qs)
        assert np.ptp(l2) < 1e-9 and np.ptp(qs[:, 2]) < 1e-12 and np.all(np.diff(l1) > 0)
        local = transform_points(inv, tips)  # robot frame: only z changes along the sweep
        assert np.ptp(local[:, 0]) < 1e-6 and np.ptp(local[:, 1]) < 1e-6
        assert np.allclose(np.diff(local[:, 2]), np.diff(l1))
        ijk = np.rint(tips @ m[:3, :3].T + m[:3, 3]).astype(int)
        assert ws.tips.mask[tuple(ijk.T)].all() and ws.valid(qs).all()


def test_execution_estimate_is_moves_plus_dwell(case7_plans):
    req, prep, res = case7_plans
    r = prep.workspace.robot
    for name, out in res.items():
        q = out.plan.q
        moves = sum(max(abs(b[0] - a[0]) / r.v_beta, abs(b[1] - a[1]) / r.v_beta,
                        abs((b[2] - a[2] + np.pi) % (2 * np.pi) - np.pi) / r.v_alpha) for a, b in zip(q[:-1], q[1:]))
        visits = sum(1 for k, v in zip(out.plan.kind, out.plan.voxel) if k != "via" and v[0] >= 0)
        assert out.metrics["est_time_s"] == pytest.approx(moves + req.dwell_s * visits, rel=1e-9)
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
    full_residual_in_margin = full.metrics["hematoma_ml"] * (1 - full.metrics["swept_coverage_in_margin"])
    # the score is what the suction at the reachable voxel centres clears; the plan's path sweeps a
    # little more between them: within 3 % of the hematoma
    assert best.residual_ml >= full_residual_in_margin - 1e-6
    assert best.residual_ml - full_residual_in_margin <= 0.03 * full.metrics["hematoma_ml"]


def test_cli_trajectory_writes_ranking_markups_picture_and_plans(tmp_path):
    e, t = read_trajectory(PHANTOMS / "case7.trajectory.mrk.json")
    r = subprocess.run([sys.executable, "-m", "vcpp", "trajectory", str(PHANTOMS / "case7.seg.nrrd"),
                        "--entry=" + ",".join(map(str, e)), "--target", "auto", "--candidates", "6", "--tubes", "17,21",
                        "--plans", "1", "--out", str(tmp_path)], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = (tmp_path / "ranking.csv").read_text().splitlines()
    assert len(rows) == 1 + 12
    summary = json.loads((tmp_path / "search.json").read_text())
    residuals = [float(x.split(",")[rows[0].split(",").index("predicted_residual_ml")]) for x in rows[1:]]
    assert residuals == sorted(residuals) and summary["best"][0]["predicted_residual_ml"] == pytest.approx(residuals[0])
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
