"""Plans that hold on clinical-like segmentations: the realistic phantoms, the axis run that
holds the target, stability under one-voxel changes of the wall, warnings, the surgeon's report."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace

import numpy as np
import pytest

from conftest import PHANTOMS
from vcpp.plan.document import PlanRequest
from vcpp.planning.pipeline import plan_prepared, prepare, warm_up
from vcpp.planning.workspace import build_workspace, compute_reachability
from vcpp.robot.entry import EntryFrame
from vcpp.volume.io import load_hematoma, read_segmentation
from vcpp.volume.margin import apply_margin
from vcpp.volume.markups import read_trajectory

REAL = PHANTOMS / "realistic"


def real_request(n: int, **kw) -> PlanRequest:
    e, t = read_trajectory(REAL / f"real{n}.trajectory.mrk.json")
    return PlanRequest(str(REAL / f"real{n}.seg.nrrd"), tuple(e), tuple(t), **kw)


def test_shipped_realistic_set_looks_like_clinical_segmentations():
    keep5, keep2, pieces, specks = [], [], [], 0
    for n in range(1, 8):
        seg = read_segmentation(REAL / f"real{n}.seg.nrrd")
        spacing = np.sort(np.linalg.norm(seg.ijk_to_ras[:3, :3], axis=0))
        assert 0.45 - 1e-6 <= spacing[0] <= 0.5 + 1e-6 and 4.0 - 1e-6 <= spacing[2] <= 6.5 + 1e-6
        axes = seg.ijk_to_ras[:3, :3] / np.linalg.norm(seg.ijk_to_ras[:3, :3], axis=0)
        assert np.abs(axes).max(axis=0).min() < np.cos(np.deg2rad(9))  # gantry tilt of 10-22 degrees
        lv = load_hematoma(REAL / f"real{n}.seg.nrrd", component="all")
        vols = lv.grid.component_volumes_ml()
        pieces.append(len(vols))
        specks += sum(v < 0.05 for v in vols)
        for m, out in ((5.0, keep5), (2.0, keep2)):
            try:
                out.append(apply_margin(lv.grid, m).grid.voxels / lv.grid.voxels)
            except Exception:
                out.append(0.0)
    assert max(keep5) <= 0.18 and min(keep5) == 0.0  # the facts: a 5 mm margin keeps 0-18 %
    assert 0.06 <= min(keep2) and max(keep2) <= 0.55  # and 2 mm keeps 6-55 %
    assert 1 <= min(pieces) and max(pieces) <= 12 and specks >= 5


def _independent_reachable(ws, target_ras) -> int:
    """Reachable voxels counted with the axis run that holds the target, found here independently
    (0.05 mm steps along the axis, nearest-voxel lookup of the allowed volume), and the numpy check."""
    step = 0.05
    z = np.arange(0.0, ws.robot.Ls2 + 2 * ws.robot.r, step)
    ras = ws.frame.entry_ras[None] + (z - ws.frame.standoff)[:, None] * ws.frame.direction[None]
    allowed = ws.body.with_mask(ws.allowed).contains_ras(ras)
    tz = ws.frame.standoff + (np.asarray(target_ras) - ws.frame.entry_ras) @ ws.frame.direction
    k = int(np.argmin(np.abs(z - tz)))
    if not allowed[k]:
        return -1  # the target is outside: this count does not apply
    lo, hi = k, k
    while lo > 0 and allowed[lo - 1]:
        lo -= 1
    while hi < len(z) - 1 and allowed[hi + 1]:
        hi += 1
    ws.z_in, ws.z_out = float(z[lo]), float(z[hi])
    idx = ws.tips.indices()
    from vcpp.robot.entry import transform_points

    q, ok = ws.robot.ik(transform_points(np.linalg.inv(ws.robot_to_ras), ws.tips.ijk_to_ras_points(idx)), alpha_ref=0.0)
    ok &= ws.robot.within_limits(q)
    ok[ok] = ws.inside_numpy(q[ok])
    return int(ok.sum())


@pytest.mark.parametrize("n", range(1, 8))
def test_reachable_voxels_match_an_independent_count_with_the_run_holding_the_target(n):
    warm_up()
    for margin in (2.0, 5.0):
        req = real_request(n, margin_mm=margin)
        try:
            prep = prepare(req)
        except Exception as exc:
            assert "leaves nothing" in str(exc) and margin == 5.0
            continue
        res = plan_prepared(req, prep)
        ws = prep.workspace
        indep = _independent_reachable(build_workspace(ws.hematoma, prep.margin, ws.robot, ws.frame), req.target_ras)
        if indep < 0:
            assert any("target lies outside" in w for w in res.warnings)
            continue
        assert abs(prep.reach.reachable_voxels - indep) <= 0.10 * max(indep, 1), (n, margin)
        assert ws.motions_valid(res.plan.q[:-1], res.plan.q[1:]).all() and ws.robot.within_limits(res.plan.q).all()


def test_reachability_is_stable_under_a_one_voxel_sliver_on_the_axis_and_bumps_on_the_wall():
    warm_up()
    req = real_request(1, margin_mm=2.0)
    lv = load_hematoma(req.input)
    frame = EntryFrame.from_points(req.entry_ras, req.target_ras)
    margin = apply_margin(lv.grid, req.margin_mm)
    base = compute_reachability(build_workspace(lv.grid, margin, req.robot, frame))
    ws0 = build_workspace(lv.grid, margin, req.robot, frame)
    # one voxel of "hematoma" on the axis 1.5 mm before the wall, separated from it: the corner of
    # a jagged wall that the axis grazes first
    p = frame.entry_ras + frame.direction * (ws0.z_in - frame.standoff - 1.5)
    ijk = np.rint(lv.grid.ras_to_ijk_points(p[None])[0]).astype(int)
    mask = lv.grid.mask.copy()
    mask[tuple(ijk)] = True
    sliver = lv.grid.with_mask(mask)
    ws1 = build_workspace(sliver, apply_margin(sliver, req.margin_mm), req.robot, frame)
    r1 = compute_reachability(ws1)
    assert abs(r1.reachable_voxels - base.reachable_voxels) <= 0.01 * base.reachable_voxels
    assert any("grazes" in note for note in ws1.axis_notes)
    # the rule it replaces (the first run of the axis) collapses on that sliver: the test can fail
    ws1.z_in, ws1.z_out = ws1.z_in - 1.5 - 0.5, ws1.z_in - 1.5 + 0.5
    assert compute_reachability(ws1).reachable_voxels < 0.1 * base.reachable_voxels
    # bumps of one voxel on the wall far from the axis (30 random wall voxels removed) change little
    rng = np.random.default_rng(4)
    from scipy import ndimage

    wall = np.argwhere(lv.grid.mask & ~ndimage.binary_erosion(lv.grid.mask))
    ras = lv.grid.ijk_to_ras_points(wall)
    off_axis = np.linalg.norm(np.cross(ras - frame.entry_ras, frame.direction), axis=1) > 15
    pick = wall[off_axis][rng.choice(off_axis.sum(), 30, replace=False)]
    mask = lv.grid.mask.copy()
    mask[tuple(pick.T)] = False
    bumpy = lv.grid.with_mask(mask)
    r2 = compute_reachability(build_workspace(bumpy, apply_margin(bumpy, req.margin_mm), req.robot, frame))
    assert abs(r2.reachable_voxels - base.reachable_voxels) <= 0.03 * base.reachable_voxels


def test_warnings_for_an_entry_inside_and_a_target_outside(tmp_path):
    req = real_request(3, margin_mm=2.0)
    lv = load_hematoma(req.input)
    inside = lv.grid.centroid_ras()
    far = inside + 200 * (np.asarray(req.target_ras) - np.asarray(req.entry_ras)) / np.linalg.norm(
        np.asarray(req.target_ras) - np.asarray(req.entry_ras))
    res = plan_prepared(replace(req, target_ras=tuple(far)), prepare(replace(req, target_ras=tuple(far))))
    assert any("target lies outside the hematoma" in w for w in res.warnings)
    assert len(res.plan) > 0  # the plan is still made, with the longest run of the axis
    r = subprocess.run([sys.executable, "-m", "vcpp", "plan", req.input, "--entry=" + ",".join(map(str, inside)),
                        "--target=" + ",".join(map(str, req.target_ras)), "--margin", "2", "--no-picture",
                        "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0 and "entry point lies inside the hematoma" in r.stderr


def test_plan_and_info_report_the_outcome_measures(tmp_path):
    warm_up()
    req = real_request(4, margin_mm=2.0)
    res = plan_prepared(req, prepare(req))
    m = res.metrics
    # independent: the planned piece's removal is its swept volume; the whole clot is every piece, its
    # residual the sum of what is left of each; thresholds as the trials define them, on the whole clot
    swept_ml = m["swept_coverage"] * m["voxels"] / 1000
    assert m["planned_piece_removed_ml"] == pytest.approx(swept_ml)
    assert m["planned_piece_residual_ml"] == pytest.approx(m["planned_piece_ml"] - swept_ml)
    assert m["total_ml"] == pytest.approx(sum(p["ml"] for p in m["pieces"]))
    assert m["total_ml"] == pytest.approx(res.prepared.loaded.clot.volume_ml) and m["total_ml"] >= m["planned_piece_ml"]
    assert m["residual_ml"] == pytest.approx(sum(p["residual_ml"] for p in m["pieces"]))
    assert m["residual_ml"] == pytest.approx(m["total_ml"] - m["removed_ml"]) and m["removed_ml"] >= swept_ml - 1e-9
    assert m["removed_fraction"] == pytest.approx(m["removed_ml"] / m["total_ml"])
    assert m["meets_residual_15ml"] == (m["residual_ml"] <= 15) and m["meets_reduction_70pct"] == (m["removed_fraction"] >= 0.7)
    assert m["margin_loss_ml"] == pytest.approx(m["planned_piece_ml"] - m["shrunk_ml"])
    assert sum(m["largest_residual_pieces_ml"]) <= m["residual_ml"] + 1e-9
    r = subprocess.run([sys.executable, "-m", "vcpp", "info", req.input, "--trajectory", str(REAL / "real4.trajectory.mrk.json"),
                        "--margin", "2", "--json"], capture_output=True, text=True)
    info = json.loads(r.stdout)
    for key in ("removed_ml", "removed_fraction", "residual_ml", "margin_loss_ml", "meets_residual_15ml",
                "meets_reduction_70pct"):
        assert key in info
    # info scores the reachable voxels' suction balls; the plan sweeps about those (a little more between
    # them, a little less where a move grazing the margin's edge runs with suction off)
    assert abs(info["removed_ml"] - m["removed_ml"]) <= 0.03 * m["total_ml"]
    assert info["residual_ml"] == pytest.approx(info["total_ml"] - info["removed_ml"])
    assert info["total_ml"] == pytest.approx(m["total_ml"])


def test_margins_tradeoff_residual_grows_with_the_margin(tmp_path):
    r = subprocess.run([sys.executable, "-m", "vcpp", "margins", str(REAL / "real1.seg.nrrd"), "--trajectory",
                        str(REAL / "real1.trajectory.mrk.json"), "--margins", "1,2,3,5", "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    rows = (tmp_path / "margins.csv").read_text().splitlines()
    head = rows[0].split(",")
    residual = [float(x.split(",")[head.index("residual_ml")]) for x in rows[1:]]
    removed = [float(x.split(",")[head.index("removed_ml")]) for x in rows[1:]]
    # a larger margin can only shrink what the tip may reach: the residual never falls
    assert residual == sorted(residual) and len(residual) == 4
    assert all(abs(a + b - residual[0] - removed[0]) < 1e-3 for a, b in zip(residual, removed))
    assert (tmp_path / "margins.png").stat().st_size > 10_000
