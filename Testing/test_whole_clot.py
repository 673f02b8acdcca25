"""Outcome figures count the whole clot, every piece: closed forms on two spheres, one of them out of
the trajectory's reach; the exact swept rule against a k-d tree; the measures page is the table."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial import cKDTree

from conftest import ROOT, labelmap_of, rotation, write_nrrd_labelmap

NEAR_C, NEAR_R = np.array([10.0, 20.0, 30.0]), 13.0
FAR_C, FAR_R = np.array([48.0, 20.0, 30.0]), 10.0  # 38 mm away: 15 mm of brain between the two
VOXEL = 1.0


@pytest.fixture(scope="module")
def two_spheres(tmp_path_factory):
    """A labelmap of two balls on an oblique 1 mm grid (voxel centres on the lattice of the planning
    grid, so each ball's volume is a count of lattice points), and a trajectory into the near one."""
    tmp = tmp_path_factory.mktemp("two")
    rot = rotation(0.2, -0.1, 0.3)
    centre = (NEAR_C + FAR_C) / 2

    def inside(ras):
        return (np.linalg.norm(ras - NEAR_C, axis=-1) <= NEAR_R) | (np.linalg.norm(ras - FAR_C, axis=-1) <= FAR_R)

    data, m = labelmap_of(inside, (VOXEL,) * 3, rot, centre, 30)
    path = tmp / "two.nrrd"
    write_nrrd_labelmap(path, data, m)
    ijk = np.argwhere(data > 0)
    ras = ijk @ m[:3, :3].T + m[:3, 3]
    far = np.linalg.norm(ras - FAR_C, axis=1) <= FAR_R
    entry = NEAR_C + np.array([0.0, 0.0, 70.0])
    return path, entry, NEAR_C, ras[~far], ras[far]


def test_residual_is_the_far_sphere_plus_what_the_near_one_keeps(two_spheres, tmp_path):
    from vcpp.plan.document import PlannerParams, PlanRequest
    from vcpp.planning.metrics import move_samples
    from vcpp.planning.pipeline import plan_prepared, prepare

    path, entry, target, near_ras, far_ras = two_spheres
    req = PlanRequest(str(path), tuple(entry), tuple(target), margin_mm=2.0, params=PlannerParams(planner="aspiration"))
    res = plan_prepared(req, prepare(req))
    m = res.metrics
    far_ml, near_ml = len(far_ras) / 1000, len(near_ras) / 1000  # 1 mm voxels: a voxel is a microlitre
    # the far ball is out of reach: it is left whole, and the plan says so
    assert m["total_ml"] == pytest.approx(near_ml + far_ml)
    assert m["planned_piece_ml"] == pytest.approx(near_ml)
    assert m["left_out_pieces"] == 1 and m["left_out_ml"] == pytest.approx(far_ml)
    # the near ball's own residual, by a second method: its voxel centres farther than 2 mm from every
    # sample of the tip path with suction on (the metric's samples, half a voxel apart; a k-d tree
    # instead of the grid)
    ws = res.prepared.workspace
    pts, _, into = move_samples(ws, res.plan.q, VOXEL / 2)
    samples = pts[res.suction[into]]
    # (the planning grid's voxels: the labelmap resampled to 1 mm isotropic, its own lattice)
    near_ras = ws.hematoma.ijk_to_ras_points(ws.hematoma.indices())
    assert len(near_ras) / 1000 == pytest.approx(near_ml, rel=0.01)
    d_near, _ = cKDTree(samples).query(near_ras)
    d_far, _ = cKDTree(samples).query(far_ras)
    assert d_far.min() > 2.0  # nothing of the far ball is swept
    near_left = (d_near > 2.0 + 1e-6).sum() / 1000  # (stops at voxel centres: voxels exactly 2 mm away are swept)
    assert m["planned_piece_residual_ml"] == pytest.approx(near_left, abs=1e-9)
    assert m["residual_ml"] == pytest.approx(far_ml + near_left, abs=1e-9)
    assert m["removed_fraction"] == pytest.approx(1 - m["residual_ml"] / m["total_ml"])
    assert m["meets_residual_15ml"] == (m["residual_ml"] <= 15.0)
    pieces = m["pieces"]
    assert [p["planned"] for p in pieces] == [True, False]
    assert pieces[1]["ml"] == pytest.approx(far_ml) and pieces[1]["residual_ml"] == pytest.approx(far_ml)
    assert sum(p["residual_ml"] for p in pieces) == pytest.approx(m["residual_ml"])


def test_the_command_line_reports_the_whole_clot_and_names_what_is_left_out(two_spheres, tmp_path):
    path, entry, target, near_ras, far_ras = two_spheres
    far_ml = len(far_ras) / 1000
    traj = ["--entry=" + ",".join(map(str, entry)), "--target=" + ",".join(map(str, target))]
    r = subprocess.run([sys.executable, "-m", "vcpp", "plan", str(path), *traj, "--margin", "2", "--planner",
                        "aspiration", "--no-picture", "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert not (tmp_path / "out" / "path.png").exists() and "path.png" not in r.stdout  # asked for none
    assert f"{far_ml:.1f} ml of the clot lies in 1 piece this trajectory does not reach" in r.stdout
    # the headline is what the plan removes of the whole clot; the voxels it stops at are named as such
    assert "aspiration: whole clot" in r.stdout and "voxels stopped at (paper's coverage)" in r.stdout
    assert "coverage of the hematoma" not in r.stdout
    plan = json.loads((tmp_path / "out" / "plan.json").read_text())
    assert plan["metrics"]["left_out_ml"] == pytest.approx(far_ml)
    r = subprocess.run([sys.executable, "-m", "vcpp", "info", str(path), *traj, "--margin", "2", "--json"],
                       capture_output=True, text=True)
    info = json.loads(r.stdout)
    assert info["total_ml"] == pytest.approx((len(near_ras) + len(far_ras)) / 1000)
    assert info["residual_ml"] >= far_ml  # what no trajectory into the near ball can take


def test_swept_rule_is_exact_on_an_oblique_grid():
    from vcpp.planning.metrics import swept_until, within_radius
    from vcpp.volume.grid import VoxelGrid

    rng = np.random.default_rng(3)
    m = np.eye(4)
    m[:3, :3] = rotation(0.4, 0.2, -0.7) * 0.8
    m[:3, 3] = [3.0, -2.0, 5.0]
    mask = rng.random((30, 28, 26)) < 0.6
    grid = VoxelGrid(mask, m)
    pts = grid.ijk_to_ras_points(rng.uniform(-2, 29, (4000, 3)))
    got = within_radius(grid, pts, 1.7)
    centres = grid.ijk_to_ras_points(np.argwhere(mask))
    d, _ = cKDTree(pts).query(centres)
    want = np.zeros(mask.shape, bool)
    want[tuple(np.argwhere(mask)[d <= 1.7 + 1e-6].T)] = True
    assert np.array_equal(got, want)
    # the snapped rule (nearest voxel centre, then the ball) would count more: the exact one never does
    snapped = within_radius(grid, grid.ijk_to_ras_points(np.rint(grid.ras_to_ijk_points(pts))), 1.7)
    assert snapped.sum() != got.sum()


def test_the_measures_page_is_the_table():
    from vcpp.measures import markdown

    assert (ROOT / "docs" / "measures.md").read_text() == markdown(), "regenerate: python -m vcpp.measures > docs/measures.md"


def test_every_reported_metric_is_a_measure_or_a_detail():
    """The plan table reads the measures table: every headline key a plan reports is in it."""
    from vcpp.measures import MEASURES

    keys = {m.key for m in MEASURES}
    for k in ("total_ml", "residual_ml", "removed_fraction", "meets_residual_15ml", "meets_reduction_70pct",
              "planned_piece_residual_ml", "sweep_bound_s", "time_over_bound"):
        assert k in keys
