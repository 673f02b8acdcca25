"""The intraoperative loop: the margin kept from brain after evacuation, the brain-shift model,
re-planning that keeps every rule, and `vcpp procedure` on a real controller process."""

from __future__ import annotations

import csv
import json
import subprocess
import sys

import numpy as np
import pytest
from scipy import ndimage

from conftest import PHANTOMS
from test_whole_clot import two_spheres  # noqa: F401  (the fixture)
from vcpp.outputs.files import write_outputs
from vcpp.plan.document import PlanRequest, load_plan
from vcpp.planning.pipeline import run_plan, warm_up
from vcpp.postop.aspiration import aspirate, brain_shift, tip_path_ras, write_scan
from vcpp.postop.replan import replan
from vcpp.volume.grid import VoxelGrid
from vcpp.volume.io import load_hematoma
from vcpp.volume.markups import read_trajectory


def planned_case(n: int, tmp_path, **kw):
    warm_up()
    e, t = read_trajectory(PHANTOMS / f"case{n}.trajectory.mrk.json")
    res = run_plan(PlanRequest(str(PHANTOMS / f"case{n}.seg.nrrd"), tuple(e), tuple(t), **kw))
    from vcpp.outputs.files import plan_document

    doc = load_plan(plan_document(res).write(tmp_path / "plan.json"))
    return res, doc


@pytest.mark.parametrize("n", range(1, 8))
def test_replan_after_a_partial_run_includes_what_the_first_plan_had_left(n, tmp_path):
    """No deformation: >= 90 % of the voxels the first plan had yet to visit and that are still
    residual are in the re-plan (counted independently on the first plan's grid)."""
    res, doc = planned_case(n, tmp_path)
    grid = res.prepared.workspace.hematoma
    upto = len(doc) // 4
    post = aspirate(grid, tip_path_ras(doc, upto), 2.0)
    write_scan(tmp_path / "post.seg.nrrd", post)
    rr = replan(doc, tmp_path / "post.seg.nrrd", doc.q[upto], survey_tubes=False)
    assert rr.status == "planned"
    vox = doc.voxel[upto + 1:]
    vox = vox[vox[:, 0] >= 0]
    left = vox[post.mask[tuple(vox.T)]]  # yet to visit and still residual (truth on the first grid)
    p = rr.result.plan
    new = np.rint(grid.ras_to_ijk_points(p.tip_ras[p.visit_mask])).astype(int)
    got = np.zeros(grid.shape, bool)
    inside = np.all((new >= 0) & (new < np.array(grid.shape)), axis=1)
    got[tuple(new[inside].T)] = True
    share = got[tuple(left.T)].mean()
    assert share >= 0.90, (n, share, len(left))
    # and every move of the re-plan passes the motion check, every waypoint the joint limits
    ws = rr.result.prepared.workspace
    assert ws.motions_valid(p.q[:-1], p.q[1:]).all() and ws.robot.within_limits(p.q).all()


def partly_aspirated(n: int, tmp_path):
    """Case ``n`` planned, aspirated (2 mm) along the first third of its plan: the plan, its grid,
    where the robot stopped, the residual and the cavity."""
    res, doc = planned_case(n, tmp_path)
    grid = res.prepared.workspace.hematoma
    upto = len(doc) // 3
    post = aspirate(grid, tip_path_ras(doc, upto), 2.0)
    return doc, grid, upto, post, grid.mask & ~post.mask


def test_cavity_given_or_derived_gives_the_same_targets_without_deformation(tmp_path):
    doc, grid, upto, post, cavity = partly_aspirated(7, tmp_path)
    write_scan(tmp_path / "post.seg.nrrd", post, extra=[("Cavity", cavity)], oblique=False)
    derived = replan(doc, tmp_path / "post.seg.nrrd", doc.q[upto], segment="Hematoma")
    given = replan(doc, tmp_path / "post.seg.nrrd", doc.q[upto], segment="Hematoma", cavity_segment="Cavity")
    a = derived.result.prepared.workspace.tips.mask
    b = given.result.prepared.workspace.tips.mask
    assert a.sum() > 0 and np.array_equal(a, b)
    assert any("derived" in n for n in derived.result.plan.notes) and any("new scan shows" in n for n in given.result.plan.notes)
    # the old rule (margin from the residual's own wall) keeps far fewer targets: the cavity side is not brain
    own_wall = ndimage.distance_transform_edt(post.mask) >= 5.0
    assert b.sum() > 1.5 * (own_wall & post.mask).sum()


def test_with_deformation_targets_keep_the_margin_from_brain(tmp_path):
    doc, grid, upto, post, cavity = partly_aspirated(3, tmp_path)
    moved_res, moved_cav = brain_shift(post, [post.mask, cavity], cavity, 0.5)
    moved_cav &= ~moved_res
    write_scan(tmp_path / "post.seg.nrrd", post.with_mask(moved_res), extra=[("Cavity", moved_cav)], oblique=False)
    rr = replan(doc, tmp_path / "post.seg.nrrd", doc.q[upto], segment="Hematoma", cavity_segment="Cavity")
    ws = rr.result.prepared.workspace
    not_brain = moved_res | moved_cav
    depth = ndimage.distance_transform_edt(not_brain, sampling=grid.spacing)
    tips = np.rint(grid.ras_to_ijk_points(ws.tips.ijk_to_ras_points(ws.tips.indices()))).astype(int)
    assert len(tips) and (depth[tuple(tips.T)] >= 5.0 - 1e-6).all()  # every target 5 mm from brain
    assert moved_res[tuple(tips.T)].all()  # and in the residual clot


def test_brain_shift_keeps_the_clot_volume_and_closes_the_cavity():
    n = 61
    m = np.eye(4)
    m[:3, 3] = -30
    g = VoxelGrid(np.zeros((n, n, n), bool), m)
    r = np.linalg.norm(g.ijk_to_ras_points(np.argwhere(np.ones(g.shape, bool))), axis=1).reshape(g.shape)
    cavity = r <= 10
    clot = (r > 10) & (r <= 16)
    moved_clot, moved_cav = brain_shift(g, [clot, cavity], cavity, 0.4)
    # shells keep their volume (up to the 1 mm lattice: a sub-voxel shift of a 6 mm shell's two
    # surfaces is resolved to a few per cent only)
    assert moved_clot.sum() == pytest.approx(clot.sum(), rel=0.06)
    assert moved_cav.sum() == pytest.approx(0.6 * cavity.sum(), rel=0.05)  # 40 % of the cavity closes
    # the clot moved inward: its inner radius is now (10^3 - 0.4 * 10^3)^(1/3) = 8.43 mm
    assert r[moved_clot].min() == pytest.approx(8.43, abs=0.8)
    with pytest.raises(Exception, match="brain-shift share"):
        brain_shift(g, [clot], cavity, 1.2)


def test_replan_keeps_the_structures_to_avoid(tmp_path):
    from vcpp.volume.io import SegmentOut, write_segmentation

    lv = load_hematoma(PHANTOMS / "case7.seg.nrrd")
    e, t = read_trajectory(PHANTOMS / "case7.trajectory.mrk.json")
    g = lv.grid
    # a small 'vessel' inside the hematoma, away from the axis
    c = g.centroid_ras() + np.array([6.0, 0.0, 0.0])
    vessel = np.linalg.norm(g.ijk_to_ras_points(np.argwhere(np.ones(g.shape, bool))) - c, axis=1).reshape(g.shape) <= 2
    write_segmentation(tmp_path / "vessel.seg.nrrd", g.ijk_to_ras, [SegmentOut("Vessel", vessel)])
    res = run_plan(PlanRequest(str(PHANTOMS / "case7.seg.nrrd"), tuple(e), tuple(t),
                               avoid_files=[str(tmp_path / "vessel.seg.nrrd")]))
    doc = load_plan(write_outputs(res, tmp_path, picture=False)["plan"])
    post = aspirate(g, tip_path_ras(doc, len(doc) // 4), 2.0)
    write_scan(tmp_path / "post.seg.nrrd", post)
    rr = replan(doc, tmp_path / "post.seg.nrrd", doc.q[len(doc) // 4])
    ws = rr.result.prepared.workspace
    assert [o.name for o in ws.obstacles] == ["Vessel"]
    # no sampled instant of the re-plan brings the tube within the clearance of the vessel
    from scipy.spatial import cKDTree

    tree = cKDTree(g.ijk_to_ras_points(np.argwhere(vessel)))
    qs, _ = ws.robot.sample_moves(rr.result.plan.q[:-1], rr.result.plan.q[1:],
                                  np.maximum(ws.motion_instants(rr.result.plan.q[:-1], rr.result.plan.q[1:]), 2))
    from vcpp.robot.entry import transform_points

    pts = np.vstack([transform_points(ws.robot_to_ras, ws.robot.backbone(q, step=0.5)) for q in qs[::7]])
    d, _ = tree.query(pts)
    assert d.min() >= 1.0 - 1e-6


def _rounds(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_procedure_without_deformation_converges_to_what_the_trajectory_reaches(tmp_path):
    r = subprocess.run([sys.executable, "-m", "vcpp", "procedure", str(PHANTOMS / "case7.seg.nrrd"), "--trajectory",
                        str(PHANTOMS / "case7.trajectory.mrk.json"), "--rounds", "3", "--stop-ml", "0",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = _rounds(tmp_path / "rounds.csv")
    proc = json.loads((tmp_path / "procedure.json").read_text())
    first_plan = load_plan(tmp_path / "round1" / "plan.json")
    # round 1 executes all of its plan; what it removes is what the plan predicted (same suction model)
    assert int(rows[0]["executed"]) == int(rows[0]["waypoints"]) == len(first_plan)
    assert float(rows[0]["residual_ml"]) == pytest.approx(first_plan.metrics["residual_ml"], abs=0.05)
    # then the trajectory reaches (almost) nothing more: the loop stops with that reason
    assert all(float(x["removed_ml"]) < 0.5 for x in rows[1:])
    assert "reaches no more" in proc["stop_reason"] or "removed only" in proc["stop_reason"]
    # the new CT measured the residual within 3 % of the truth (oblique thick slices)
    assert float(rows[0]["measured_residual_ml"]) == pytest.approx(float(rows[0]["residual_ml"]), rel=0.03)
    assert (tmp_path / "residual.png").stat().st_size > 10_000


def test_procedure_with_brain_shift_and_a_moved_scanner_falls_round_by_round(tmp_path):
    r = subprocess.run([sys.executable, "-m", "vcpp", "procedure", str(PHANTOMS / "case7.seg.nrrd"), "--trajectory",
                        str(PHANTOMS / "case7.trajectory.mrk.json"), "--rounds", "3", "--stop-ml", "0", "--shift", "0.5",
                        "--min-removed", "0", "--moved-scanner", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = _rounds(tmp_path / "rounds.csv")
    res = [float(x["residual_ml"]) for x in rows]
    assert len(rows) >= 2 and all(b <= a + 1e-9 for a, b in zip(res, res[1:]))
    assert res[-1] < res[0] - 0.2  # the shift brings clot into reach: later rounds remove more
    # the scans were in another frame: the registration file exists and the comparison used it
    assert (tmp_path / "round1" / "post_to_pre.txt").exists()
    assert float(rows[0]["measured_residual_ml"]) == pytest.approx(float(rows[0]["residual_ml"]), rel=0.03)


def test_a_procedure_re_angles_after_a_re_planned_round_removes_too_little(two_spheres, tmp_path):  # noqa: F811
    """With the brain-shift model the first trajectory's re-plans keep finding a little clot pushed into
    reach; when a re-planned round removes less than --min-removed, the next round re-angles through the
    burr hole (chosen on the first plan's lattice: a re-plan's own input is a post-op scan)."""
    path, entry, target, near_ras, far_ras = two_spheres
    traj = ["--entry=" + ",".join(map(str, entry)), "--target=" + ",".join(map(str, target))]
    r = subprocess.run([sys.executable, "-m", "vcpp", "procedure", str(path), *traj, "--margin", "2", "--rounds", "3",
                        "--stop-ml", "0", "--trajectories", "2", "--cone", "35", "--shift", "0.5", "--min-removed", "0.5",
                        "--out", str(tmp_path)], capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    rows = list(csv.DictReader((tmp_path / "rounds.csv").open()))
    trajs = [int(x["trajectory"]) for x in rows]
    k2 = trajs.index(2)  # the second trajectory was taken ...
    assert k2 >= 2 and trajs[:k2] == [1] * k2  # ... after a re-planned round of the first
    assert float(rows[k2 - 1]["removed_ml"]) < 0.5
    assert float(rows[k2]["removed_ml"]) > 0.1 * len(far_ras) / 1000  # and it reaches the far ball
