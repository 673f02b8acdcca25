"""VCPP, the layer-by-layer baseline, metrics and plan files."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from conftest import PHANTOMS
from vcpp.robot.entry import transform_points
from vcpp.volume.markups import read_control_points, read_trajectory
from vcpp.planning.metrics import swept_mask, tip_path_length
from vcpp.planning.pipeline import PlanRequest, plan_prepared, prepare, run_plan, visited_mask
from vcpp.outputs.files import write_outputs
from vcpp.plan.document import load_plan
from vcpp.plan.document import PlannerParams
from vcpp.robot.kinematics import robot_by_name
from vcpp.planning.tour import greedy_order, greedy_order_reference
from vcpp.volume.io import read_segmentation


def request_for(case: int, tube: str = "r17", **kw) -> PlanRequest:
    e, t = read_trajectory(PHANTOMS / f"case{case}.trajectory.mrk.json")
    return PlanRequest(str(PHANTOMS / f"case{case}.seg.nrrd"), tuple(e), tuple(t), robot=robot_by_name(tube), **kw)


@pytest.fixture(scope="module")
def case6():
    req = request_for(6)
    prep = prepare(req)
    return req, prep, {p: plan_prepared(req, prep, PlannerParams(planner=p)) for p in ("vcpp", "layered")}


@pytest.mark.parametrize("planner", ["vcpp", "layered"])
def test_plan_invariants(case6, planner):
    req, prep, results = case6
    res = results[planner]
    ws, reach, plan = prep.workspace, prep.reach, res.plan
    # every waypoint within the joint limits and valid (tube inside the body)
    assert ws.robot.within_limits(plan.q).all()
    assert ws.valid(plan.q).all()
    # every visit's tip is the centre of a voxel of the shrunk hematoma, and fk agrees
    vis = plan.visit_mask
    assert ws.tips.mask[tuple(plan.voxel[vis].T)].all()
    fk_tips = transform_points(ws.robot_to_ras, ws.robot.fk(plan.q))
    assert np.abs(fk_tips - plan.tip_ras).max() < 1e-9
    assert np.abs(plan.tip_ras[vis] - ws.tips.ijk_to_ras_points(plan.voxel[vis])).max() < 1e-9
    # every move passes the motion check
    assert ws.motions_valid(plan.q[:-1], plan.q[1:]).all()
    # no reachable voxel left unvisited, none visited twice
    visited = {tuple(v) for v in plan.voxel[vis]}
    assert len(visited) == vis.sum() == reach.reachable_voxels
    # moves over the jump threshold only between vias or from/to vias
    jumps = np.linalg.norm(np.diff(plan.tip_ras, axis=0), axis=1) > 15.0
    kinds = np.array(plan.kind)
    assert not np.any(jumps & (kinds[:-1] != "via") & (kinds[1:] != "via"))
    # vias never rotate the curved tube outside: sheathed (l2 = 0) whenever alpha changes
    _, l2 = ws.robot.lengths(plan.q)
    da = np.abs(ws.robot.angle_difference(plan.q[:-1, 2], plan.q[1:, 2]))
    into_via = (kinds[1:] == "via") & (kinds[:-1] == "via")
    assert np.all(l2[1:][into_via] < 1e-9) and np.all(l2[:-1][into_via] < 1e-9)
    assert np.all(da[(kinds[1:] == "via") & (kinds[:-1] != "via")] < 1e-12)


@pytest.mark.parametrize("planner", ["vcpp", "layered"])
def test_reported_metrics_equal_recomputed_ones(case6, planner):
    req, prep, results = case6
    res = results[planner]
    ws, q, m = prep.workspace, res.plan.q, res.metrics
    # distQ and cost, summed in a plain loop from the paper's formulas
    dist_q = cost = 0.0
    for a, b in zip(q[:-1], q[1:]):
        dalpha = (b[2] - a[2] + np.pi) % (2 * np.pi) - np.pi
        dist_q += np.sqrt((b[0] - a[0]) ** 2 + (b[1] - a[1]) ** 2 + dalpha**2)
        _, l2a = ws.robot.lengths(a)
        _, l2b = ws.robot.lengths(b)
        da_ = (1 - np.cos(l2a / ws.robot.r)) * ws.robot.r
        db_ = (1 - np.cos(l2b / ws.robot.r)) * ws.robot.r
        cost += 0.7 * abs(b[0] - a[0]) + 0.15 * abs(b[1] - a[1]) + 0.15 * abs(dalpha) * (da_ + db_) / 2
    assert m["dist_q"] == pytest.approx(dist_q, rel=1e-9)
    assert m["cost_sum"] == pytest.approx(cost, rel=1e-9)
    # distR3 converges: halving and doubling the chord bound change it by < 0.1 %
    fine = tip_path_length(ws, q, step=0.01)
    assert m["dist_r3"] == pytest.approx(fine, rel=1e-3)
    # distR3 is at least the straight-line sum between tips
    assert m["dist_r3"] >= np.linalg.norm(np.diff(res.plan.tip_ras, axis=0), axis=1).sum() - 1e-6
    assert m["visits"] + m["via_points"] == len(q)
    assert m["coverage"] == pytest.approx(visited_mask(res).sum() / ws.hematoma.voxels)
    assert m["reachable_fraction"] == pytest.approx(prep.reach.fraction)
    # the estimated time: the slowest joint at its velocity limit, move by move, and the dwell
    # (1 s by default) at every waypoint that visits a voxel
    t = sum(max(abs(b[0] - a[0]) / 2.5, abs(b[1] - a[1]) / 2.5,
                abs((b[2] - a[2] + np.pi) % (2 * np.pi) - np.pi) / (2.5 / ws.robot.r)) for a, b in zip(q[:-1], q[1:]))
    assert m["est_time_s"] == pytest.approx(t + 1.0 * m["visits"], rel=1e-9)
    assert m["est_time_min"] == pytest.approx(m["est_time_s"] / 60)
    assert set(res.timing) == {"read_s", "grid_s", "reachability_s", "tour_s", "metrics_s"}
    assert m["planning_time_s"] == pytest.approx(sum(res.timing.values()))


def test_swept_coverage_counts_voxels_within_the_radius(case6):
    req, prep, results = case6
    ws = prep.workspace
    res = results["vcpp"]
    pts = res.plan.tip_ras[:50]
    swept = swept_mask(ws, pts, 2.0)
    centers = ws.hematoma.centers_ras()
    d = np.min(np.linalg.norm(centers[:, None, :] - pts[None], axis=2), axis=1)
    expect = np.zeros(ws.hematoma.shape, bool)
    expect[tuple(ws.hematoma.indices()[d <= 2.0 + 1e-9].T)] = True
    # the tips are voxel centres, so the distance transform is exact here
    assert np.array_equal(swept, expect)
    m = res.metrics
    # one piece: the whole clot's residual is the planned piece's
    assert m["residual_ml"] == pytest.approx(ws.hematoma.volume_ml * (1 - m["swept_coverage"]))
    assert m["meets_residual_15ml"] == (m["residual_ml"] <= 15.0)


def test_greedy_kernel_equals_a_full_scan():
    req = request_for(7)
    prep = prepare(req)
    ws, reach = prep.workspace, prep.reach
    cand = np.nonzero(reach.reachable)[0][:600]
    q = reach.q[cand]
    radial = ws.robot.tip_offset(q)
    tips = reach.tips_ras[cand]
    shell = np.minimum((np.linalg.norm(tips - tips[0], axis=1) / 2.0).astype(int), 4)
    prio = np.random.default_rng(1).permutation(len(cand))
    fast, alpha_f = greedy_order(q, radial, radial < 1e-6, shell, prio, 0, (0.7, 0.15, 0.15), True)
    slow, alpha_s = greedy_order_reference(q, radial, radial < 1e-6, shell, prio, 0, (0.7, 0.15, 0.15), True)
    assert np.array_equal(fast, slow) and np.allclose(alpha_f, alpha_s)
    # shells are taken in order, inner first
    assert np.all(np.diff(shell[fast][1:]) >= 0)


def test_same_seed_same_plan_and_ties_follow_the_seed(case6):
    req, prep, results = case6
    again = plan_prepared(req, prep, PlannerParams(planner="vcpp"))
    assert np.array_equal(again.plan.q, results["vcpp"].plan.q)
    other = plan_prepared(req, prep, PlannerParams(planner="vcpp", seed=99))
    assert {tuple(v) for v in other.plan.voxel} == {tuple(v) for v in results["vcpp"].plan.voxel}
    # exact ties (rare on oblique grids, common on symmetric ones) go to the seeded priority:
    # from the middle of three collinear configurations, both neighbours cost the same
    q = np.array([[0.0, 0.0, 0.0], [1.0, 1.0, 0.0], [-1.0, -1.0, 0.0]])
    radial = np.zeros(3)
    firsts = set()
    for seed in range(20):
        prio = np.random.default_rng(seed).permutation(3)
        order, _ = greedy_order(q, radial, np.ones(3, bool), np.zeros(3, int), prio, 0, (0.7, 0.15, 0.15), True)
        again, _ = greedy_order(q, radial, np.ones(3, bool), np.zeros(3, int), prio, 0, (0.7, 0.15, 0.15), True)
        assert np.array_equal(order, again)
        assert order[1] == (1 if prio[1] < prio[2] else 2)
        firsts.add(int(order[1]))
    assert firsts == {1, 2}


def test_vcpp_starts_at_the_centroid_and_can_end_at_a_final_point(case6):
    req, prep, results = case6
    ws, reach = prep.workspace, prep.reach
    c = ws.hematoma.centroid_ras()
    start = results["vcpp"].plan.tip_ras[0]
    ok = reach.reachable
    assert np.linalg.norm(start - c) == pytest.approx(np.linalg.norm(reach.tips_ras[ok] - c, axis=1).min())
    final = reach.tips_ras[ok][-1]
    res = plan_prepared(req, prep, PlannerParams(final_ras=tuple(final)))
    assert res.plan.kind[-1] == "final" and np.allclose(res.plan.tip_ras[-1], final)


def test_layered_goes_layer_by_layer_in_clockwise_spirals(case6):
    req, prep, results = case6
    ws = prep.workspace
    p = results["layered"].plan
    vis = p.visit_mask
    robot_tips = transform_points(np.linalg.inv(ws.robot_to_ras), p.tip_ras[vis])
    layer = np.floor((robot_tips[:, 2] - robot_tips[:, 2].min()) + 0.5)
    assert np.all(np.diff(layer) >= 0)  # from the entry side to the far side
    ring = np.floor(np.hypot(robot_tips[:, 0], robot_tips[:, 1]) + 0.5)
    same_layer = np.diff(layer) == 0
    assert np.all(np.diff(ring)[same_layer] >= 0)  # outward within a layer
    # clockwise on the picture a viewer at the entry sees looking along +z: with the right-handed
    # robot frame, screen right is +x and screen up is -y (right x up must point back at the viewer)
    sx, sy = robot_tips[:, 0], -robot_tips[:, 1]
    from_noon_clockwise = np.mod(np.pi / 2 - np.arctan2(sy, sx), 2 * np.pi)
    same_ring = same_layer & (np.diff(ring) == 0) & (ring[1:] > 0)
    assert same_ring.sum() > 100
    assert np.all(np.diff(from_noon_clockwise)[same_ring] >= -1e-9)


def test_vcpp_distq_is_below_the_baseline_on_every_shipped_case():
    ratios = {}
    for case in range(1, 8):
        req = request_for(case)
        prep = prepare(req)
        v = plan_prepared(req, prep, PlannerParams(planner="vcpp")).metrics["dist_q"]
        b = plan_prepared(req, prep, PlannerParams(planner="layered")).metrics["dist_q"]
        ratios[case] = v / b
    assert all(r < 1 for r in ratios.values()), ratios


def test_nothing_reachable_is_a_result_not_a_crash():
    # aim the trajectory past the hematoma: the axis never enters it
    req = request_for(5)
    e = np.array(req.entry_ras)
    miss = replace(req, target_ras=tuple(e + np.array([0.0, 0.0, 100.0])))
    prep = prepare(miss)
    res = plan_prepared(miss, prep)
    assert len(res.plan) == 0 and res.metrics["coverage"] == 0.0
    assert "axis_misses_volume" in res.plan.notes[0]


def test_plan_files(tmp_path, case6):
    req, prep, results = case6
    res = results["vcpp"]
    files = write_outputs(res, tmp_path)
    raw = json.loads(files["plan"].read_text())
    assert raw["format"] == "vcpp-plan" and raw["version"] == 1
    doc = load_plan(files["plan"])
    assert doc.metrics["visits"] == res.metrics["visits"] == int(np.count_nonzero(doc.visit_mask))
    assert set(doc.timing) >= {"read_s", "grid_s", "reachability_s", "tour_s", "metrics_s"}
    assert doc.request.input == req.input and doc.robot_to_ras.shape == (4, 4)
    assert doc.request == req  # the typed document round-trips the request exactly
    w = raw["waypoints"]
    assert w[0]["kind"] == "start" and {x["kind"] for x in w} <= {"start", "visit", "via", "final"}
    assert np.array_equal(doc.q, res.plan.q) and np.array_equal(doc.tip_ras, res.plan.tip_ras)
    assert np.array_equal(doc.visited_voxels(), res.plan.voxel[res.plan.visit_mask])
    # the curve holds the tips, in RAS after its LPS file
    kind, pts = read_control_points(files["curve"])
    assert kind == "Curve" and np.allclose(pts, res.plan.tip_ras)
    # segments on the planning grid, at the visited voxels' positions
    seg = read_segmentation(files["segments_planning_grid"])
    cov = seg.mask(seg.find("Planned coverage"))
    assert cov.sum() == res.metrics["visits"]
    assert np.allclose(seg.ijk_to_ras, prep.workspace.hematoma.ijk_to_ras)
    # and on the input's own lattice: same axes and spacing as the CT labelmap, voxel centres on its grid
    src = read_segmentation(req.input)
    back = read_segmentation(files["segments"])
    assert np.allclose(back.ijk_to_ras[:3, :3], src.ijk_to_ras[:3, :3])
    offset = np.linalg.solve(src.ijk_to_ras[:3, :3], back.ijk_to_ras[:3, 3] - src.ijk_to_ras[:3, 3])
    assert np.allclose(offset, np.rint(offset), atol=1e-6)
    hem_ml = back.mask(back.find("Hematoma")).sum() * abs(np.linalg.det(back.ijk_to_ras[:3, :3])) / 1000
    assert hem_ml == pytest.approx(prep.loaded.source_volume_ml, rel=0.02)
    cov_ml = back.mask(back.find("Planned coverage")).sum() * abs(np.linalg.det(back.ijk_to_ras[:3, :3])) / 1000
    assert cov_ml == pytest.approx(res.metrics["visits"] / 1000, rel=0.05)
    lines = files["csv"].read_text().splitlines()
    assert len(lines) == len(res.plan) + 1 and lines[0].startswith("index,kind,beta1_mm")
    from vtkmodules.vtkIOXML import vtkXMLPolyDataReader

    rd = vtkXMLPolyDataReader()
    rd.SetFileName(str(files["vtp"]))
    rd.Update()
    poly = rd.GetOutput()  # read by VTK's own reader: our numpy writer makes the format VTK expects
    assert poly.GetNumberOfLines() == 3  # tip path + tube at the first and last waypoints
    from vtkmodules.util.numpy_support import vtk_to_numpy

    assert vtk_to_numpy(poly.GetCellData().GetArray("part")).tolist() == [0, 1, 2]
    assert poly.GetFieldData().GetAbstractArray("part_names").GetValue(0).split(";")[0] == "tip path"
    # the tube at the last waypoint ends at that waypoint's tip (RAS)
    pts = vtk_to_numpy(poly.GetPoints().GetData())
    assert np.allclose(pts[-1], res.plan.tip_ras[-1], atol=1e-6)
    assert files["picture"].stat().st_size > 20_000


def test_markups_curve_loads_in_slicer_markups_storage(tmp_path, case6):
    slicer = pytest.importorskip("slicer")
    req, prep, results = case6
    files = write_outputs(results["layered"], tmp_path, picture=False)
    scene = slicer.vtkMRMLScene()
    node = slicer.vtkMRMLMarkupsCurveNode()
    scene.AddNode(node)
    storage = slicer.vtkMRMLMarkupsJsonStorageNode()
    scene.AddNode(storage)
    storage.SetFileName(str(files["curve"]))
    assert storage.ReadData(node)
    n = node.GetNumberOfControlPoints()
    assert n == len(results["layered"].plan)
    p = [0.0, 0.0, 0.0]
    node.GetNthControlPointPosition(n - 1, p)  # RAS
    assert np.allclose(p, results["layered"].plan.tip_ras[-1], atol=1e-4)


def test_cli_plan_both(tmp_path):
    r = subprocess.run([sys.executable, "-m", "vcpp", "plan", str(PHANTOMS / "case7.seg.nrrd"), "--trajectory",
                        str(PHANTOMS / "case7.trajectory.mrk.json"), "--planner", "both", "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "distQ ratio VCPP / layered" in r.stdout
    v = json.loads((tmp_path / "vcpp_plan.json").read_text())
    b = json.loads((tmp_path / "layered_plan.json").read_text())
    ratio = float(r.stdout.split("distQ ratio VCPP / layered:")[1].split()[0])
    assert ratio == pytest.approx(v["metrics"]["dist_q"] / b["metrics"]["dist_q"], abs=1e-3)
    assert (tmp_path / "planners.png").stat().st_size > 20_000


def test_avoided_structure_is_respected_by_every_move_vias_included(tmp_path):
    from vcpp.volume.grid import VoxelGrid

    """A vessel through the middle of case 3: fewer voxels are reachable, and no backbone point of any
    waypoint or any sampled instant of any move comes within the clearance of it."""
    from vcpp.robot.entry import transform_points

    src = read_segmentation(PHANTOMS / "case3.seg.nrrd")
    hem = src.mask(src.find("Hematoma"))
    idx = np.argwhere(hem)
    c = idx.mean(axis=0).round().astype(int)
    vessel = np.zeros_like(hem)
    vessel[c[0] - 4:c[0] + 4, :, c[2]] = True  # a 4 mm wide band across one slice
    hem_only = hem & ~vessel
    from vcpp.volume.io import SegmentOut, write_segmentation

    path = tmp_path / "two.seg.nrrd"
    write_segmentation(path, src.ijk_to_ras, [SegmentOut("Hematoma", hem_only), SegmentOut("Vessel", vessel)])
    e, t = read_trajectory(PHANTOMS / "case3.trajectory.mrk.json")
    free = run_plan(PlanRequest(str(path), tuple(e), tuple(t), segment="Hematoma"))
    res = run_plan(PlanRequest(str(path), tuple(e), tuple(t), segment="Hematoma", avoid=["Vessel"], clearance_mm=1.0))
    ws = res.prepared.workspace
    assert res.metrics["unreachable"].get("obstacle:Vessel", 0) > 0
    assert res.metrics["visits"] < free.metrics["visits"]
    from scipy.spatial import cKDTree

    # independent check: distance to the vessel's voxels (boxes of the CT grid), by a KD-tree on their centres,
    # on the aspiration planner's plan: its moves are the long ones (passes along the axis, turns, relocations)
    asp = run_plan(PlanRequest(str(path), tuple(e), tuple(t), segment="Hematoma", avoid=["Vessel"], clearance_mm=1.0,
                               params=PlannerParams(planner="aspiration")))
    ws = asp.prepared.workspace
    centres = VoxelGrid(vessel, src.ijk_to_ras).centers_ras()
    half_box = np.linalg.norm(np.linalg.norm(src.ijk_to_ras[:3, :3], axis=0)) / 2
    tree = cKDTree(centres)
    q = asp.plan.q
    qs, _ = ws.robot.sample_moves(q[:-1], q[1:], ws.motion_instants(q[:-1], q[1:]))
    nearest = np.inf
    for chunk in np.array_split(np.vstack([q, qs]), 40):
        pts = transform_points(ws.robot_to_ras, ws.robot.backbone(chunk, step=0.5).reshape(-1, 3))
        nearest = min(nearest, float(tree.query(pts)[0].min()))
    assert nearest - half_box >= 1.0  # the clearance, from the vessel's voxels themselves


def test_plain_python_fallback_of_the_greedy_loop_gives_the_same_order():
    """Without numba the same source runs as plain Python: run it so (``py_func``) and compare."""
    from vcpp.planning import tour

    if not hasattr(tour._greedy, "py_func"):
        pytest.skip("numba is not installed: the plain Python loop is what runs everywhere")
    req = request_for(7)
    prep = prepare(req)
    reach = prep.reach
    cand = np.nonzero(reach.reachable)[0][:400]
    q = np.ascontiguousarray(reach.q[cand])
    radial = prep.workspace.robot.tip_offset(q)
    shell = np.minimum((np.linalg.norm(reach.tips_ras[cand] - reach.tips_ras[cand[0]], axis=1) / 2.0).astype(int), 3)
    prio = np.random.default_rng(3).permutation(len(cand))
    fast, _ = greedy_order(q, radial, radial < 1e-6, shell, prio, 0, (0.7, 0.15, 0.15), True)
    order = np.argsort(shell, kind="stable").astype(np.int64)
    starts = np.searchsorted(shell[order], np.arange(shell.max() + 2)).astype(np.int64)
    slow, _ = tour._greedy.py_func(q, radial, radial < 1e-6, order, starts, prio.astype(np.int64), 0,
                                   np.array([0.7, 0.15, 0.15]), True)
    assert np.array_equal(fast, slow)


def test_coverage_on_the_source_grid_is_the_same_voxels_as_the_per_segment_resampling(case6):
    """The one-pass masked resampling of the coverage segments onto the CT's own grid gives exactly
    what resampling each segment on its own over the whole sub-grid gives (the rule it speeds up)."""
    from vcpp.outputs.files import coverage_segments, on_source_grid, source_subgrid
    from vcpp.volume.grid import LabelImage, sample_onto

    req, prep, results = case6
    res = results["vcpp"]
    segments = coverage_segments(res)
    m, shape = source_subgrid(res)
    fast_m, fast = on_source_grid(res, segments)
    assert np.allclose(fast_m, m)
    plan_m = prep.workspace.hematoma.ijk_to_ras
    for seg, got in zip(segments, fast):
        slow = sample_onto(LabelImage(seg.mask.astype(np.uint8), plan_m), 1, m, shape)
        assert np.array_equal(got.mask, slow) and slow.any()
