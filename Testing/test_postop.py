"""Pre/post comparison as segments, the aspiration model, and re-planning the residual."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import PHANTOMS, labelmap_of, rotation, sphere, write_nrrd_labelmap
from vcpp.postop.aspiration import aspirate, tip_path_ras, write_scan
from vcpp.postop.comparison import compare, read_transform, write_comparison
from vcpp.volume.grid import VoxelGrid
from vcpp.volume.markups import read_trajectory
from vcpp.planning.pipeline import PlanRequest, run_plan
from vcpp.outputs.files import write_outputs
from vcpp.plan.document import load_plan
from vcpp.postop.replan import replan
from vcpp.robot.kinematics import robot_by_name
from vcpp.volume.io import SegmentOut, load_hematoma, read_segmentation, write_segmentation


def lens_ml(R: float, r: float, d: float) -> float:
    """Volume of the intersection of two spheres (radii R, r, centres d apart), closed form."""
    if d >= R + r:
        return 0.0
    if d <= abs(R - r):
        return 4 / 3 * np.pi * min(R, r) ** 3 / 1000
    v = np.pi * (R + r - d) ** 2 * (d * d + 2 * d * r - 3 * r * r + 2 * d * R + 6 * r * R - 3 * R * R) / (12 * d)
    return v / 1000


C1, R1 = np.array([10.0, -20.0, 35.0]), 15.0
C2, R2 = C1 + np.array([6.0, 4.0, -3.0]), 12.0


@pytest.fixture(scope="module")
def spheres(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("spheres")
    d1, m1 = labelmap_of(sphere(C1, R1), (0.5, 0.5, 2.0), rotation(0.1, 0.0, 0.2), C1, R1 + 5)
    d2, m2 = labelmap_of(sphere(C2, R2), (0.8, 0.7, 1.5), rotation(0.5, -0.4, 1.0), C2, R2 + 5)  # another scan
    write_nrrd_labelmap(tmp / "pre.nrrd", d1, m1)
    write_nrrd_labelmap(tmp / "post.nrrd", d2, m2)
    return tmp


def test_two_offset_spheres_match_the_closed_form(spheres):
    cmp = compare(spheres / "pre.nrrd", spheres / "post.nrrd")
    rep = cmp.report()
    d = np.linalg.norm(C2 - C1)
    v1, v2, vi = 4 / 3 * np.pi * R1**3 / 1000, 4 / 3 * np.pi * R2**3 / 1000, lens_ml(R1, R2, d)
    tol = 0.03 * v1  # two resamplings of 2 mm and 1.5 mm slices
    assert rep["removed_ml"] == pytest.approx(v1 - vi, abs=tol)
    assert rep["remaining_ml"] == pytest.approx(vi, abs=tol)
    assert rep["outside_original_ml"] == pytest.approx(v2 - vi, abs=tol)
    assert rep["achieved_coverage"] == pytest.approx((v1 - vi) / v1, abs=0.03)
    assert rep["residual_ml"] == pytest.approx(v2, abs=tol)


def test_segments_land_at_the_right_positions_from_a_rotated_grid(spheres, tmp_path):
    cmp = compare(spheres / "pre.nrrd", spheres / "post.nrrd")
    files = write_comparison(cmp, tmp_path)
    seg = read_segmentation(files["segments"])
    names = [s.name for s in seg.segments]
    assert names == ["Pre-op hematoma", "Removed", "Remaining", "Outside original"]
    vox = np.linalg.norm(VoxelGrid(np.ones((1, 1, 1), bool), seg.ijk_to_ras).spacing)
    for name, in1, in2 in (("Removed", True, False), ("Remaining", True, True), ("Outside original", False, True)):
        pts = VoxelGrid(seg.mask(seg.find(name)), seg.ijk_to_ras).centers_ras()
        assert len(pts) > 100
        d1, d2 = np.linalg.norm(pts - C1, axis=1), np.linalg.norm(pts - C2, axis=1)
        assert np.all(d1 <= R1 + vox) if in1 else np.all(d1 >= R1 - vox)
        assert np.all(d2 <= R2 + vox) if in2 else np.all(d2 >= R2 - vox)
    assert files["picture"].stat().st_size > 10_000
    rep = json.loads(files["report"].read_text())
    assert rep["format"] == "vcpp-comparison"
    assert files["csv"].read_text().splitlines()[0].startswith("pre_volume_ml,post_volume_ml,removed_ml")


def test_registration_transform_is_applied(spheres, tmp_path):
    # the same post-op sphere, but scanned in a frame moved by a rigid transform T (post RAS = T^-1 pre RAS)
    rot = rotation(0.2, -0.1, 0.3)
    t = np.eye(4)
    t[:3, :3], t[:3, 3] = rot, [5.0, -7.0, 2.0]  # post RAS -> pre RAS
    c_post = np.linalg.inv(t) @ np.append(C2, 1.0)
    d2, m2 = labelmap_of(sphere(c_post[:3], R2), (0.8, 0.7, 1.5), rotation(0.5, -0.4, 1.0), c_post[:3], R2 + 5)
    write_nrrd_labelmap(tmp_path / "moved.nrrd", d2, m2)
    (tmp_path / "t.txt").write_text("\n".join(" ".join(f"{v:.12g}" for v in row) for row in t))
    direct = compare(spheres / "pre.nrrd", spheres / "post.nrrd").report()
    moved = compare(spheres / "pre.nrrd", tmp_path / "moved.nrrd", post_to_pre_ras=read_transform(tmp_path / "t.txt")).report()
    for k in ("removed_ml", "remaining_ml", "outside_original_ml"):
        assert moved[k] == pytest.approx(direct[k], abs=0.3)


def test_itk_transform_file_is_read_as_post_to_pre_ras(tmp_path):
    # ITK maps fixed (pre) to moving (post) in LPS: x_post = A (x - c) + c + t
    (tmp_path / "t.tfm").write_text(
        "#Insight Transform File V1.0\n#Transform 0\nTransform: AffineTransform_double_3_3\n"
        "Parameters: 1 0 0 0 1 0 0 0 1 10 20 30\nFixedParameters: 0 0 0\n")
    m = read_transform(tmp_path / "t.tfm")
    # pre LPS = post LPS - (10, 20, 30): in RAS, pre = post + (10, 20, -30)
    assert np.allclose(m[:3, 3], [10, 20, -30]) and np.allclose(m[:3, :3], np.eye(3))


@pytest.fixture(scope="module")
def procedure(tmp_path_factory):
    """Plan case 7, aspirate half of it (2 mm), scan it on an oblique grid."""
    tmp = tmp_path_factory.mktemp("proc")
    e, t = read_trajectory(PHANTOMS / "case7.trajectory.mrk.json")
    res = run_plan(PlanRequest(str(PHANTOMS / "case7.seg.nrrd"), tuple(e), tuple(t), robot=robot_by_name("r17")))
    plan_path = write_outputs(res, tmp, picture=False)["plan"]
    doc = load_plan(plan_path)
    mid = len(doc) // 4
    pre = load_hematoma(PHANTOMS / "case7.seg.nrrd")
    post = aspirate(pre.grid, tip_path_ras(doc, mid), 2.0)
    write_scan(tmp / "post.seg.nrrd", post)
    return tmp, doc, mid, pre, post


def test_aspiration_removes_a_sphere_around_the_tip_path(procedure):
    tmp, doc, mid, pre, post = procedure
    path = tip_path_ras(doc, mid)
    removed = pre.grid.mask & ~post.mask
    centers = pre.grid.ijk_to_ras_points(np.argwhere(removed))
    rng = np.random.default_rng(0)
    sample = centers[rng.choice(len(centers), 300, replace=False)]
    dmin = np.min(np.linalg.norm(sample[:, None] - path[None, ::3], axis=2), axis=1)
    assert np.all(dmin <= 2.0 + 1.0)  # within the radius (plus the sampling of the path)
    kept = pre.grid.ijk_to_ras_points(np.argwhere(post.mask))
    dk = np.min(np.linalg.norm(kept[rng.choice(len(kept), 300, replace=False)][:, None] - path[None], axis=2), axis=1)
    assert np.all(dk > 2.0 - 1e-9)
    # deterministic
    assert np.array_equal(aspirate(pre.grid, path, 2.0).mask, post.mask)


def test_replan_from_mid_plan_covers_only_the_residual_and_starts_there(procedure):
    tmp, doc, mid, pre, post = procedure
    q_mid = doc.q[mid].copy()
    rr = replan(doc, tmp / "post.seg.nrrd", q_mid)
    assert rr.status == "planned"
    p = rr.result.plan
    assert np.allclose(p.q[0], q_mid) and p.kind[0] == "start"
    residual = load_hematoma(tmp / "post.seg.nrrd", component="all").grid
    vis = p.visit_mask
    assert vis.sum() > 0
    tips = p.tip_ras[vis]
    # the targets now reach the residual's wall on the cavity side (the margin is kept from brain,
    # not from the cavity), where the oblique rescan moves the boundary by up to a voxel
    assert residual.contains_ras(tips).mean() > 0.95
    from scipy import ndimage

    near = residual.with_mask(ndimage.binary_dilation(residual.mask, structure=np.ones((3, 3, 3), bool)))
    assert near.contains_ras(tips).mean() > 0.995
    # none reach into the evacuated cavity beyond the voxel the rescan may move the boundary by
    far = pre.grid.mask & ~post.mask & ~ndimage.binary_dilation(post.mask, structure=np.ones((3, 3, 3), bool))
    assert pre.grid.with_mask(far).contains_ras(tips).mean() < 0.01
    ws = rr.result.prepared.workspace
    assert ws.motions_valid(p.q[1:-1], p.q[2:]).all()
    assert rr.changes["residual_ml"] == pytest.approx(residual.volume_ml, rel=0.03)


def test_empty_residual_is_nothing_left_to_plan(procedure, tmp_path):
    tmp, doc, mid, pre, post = procedure
    write_segmentation(tmp_path / "empty.seg.nrrd", pre.grid.ijk_to_ras, [SegmentOut("Hematoma", np.zeros(pre.grid.shape, bool))])
    rr = replan(doc, tmp_path / "empty.seg.nrrd", doc.q[mid].copy())
    assert rr.status == "nothing-left" and "nothing left to plan" in rr.message
    r = subprocess.run([sys.executable, "-m", "vcpp", "replan", "--post", str(tmp_path / "empty.seg.nrrd"), "--plan",
                        str(tmp / "plan.json"), "--q=" + ",".join(map(str, doc.q[mid])), "--out",
                        str(tmp_path / "o")], capture_output=True, text=True)
    assert r.returncode == 0 and "nothing left to plan" in r.stdout


def test_cli_compare_with_plan(procedure, tmp_path):
    tmp, doc, mid, pre, post = procedure
    r = subprocess.run([sys.executable, "-m", "vcpp", "compare", "--pre", str(PHANTOMS / "case7.seg.nrrd"), "--post",
                        str(tmp / "post.seg.nrrd"), "--plan", str(tmp / "plan.json"), "--out", str(tmp_path)],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert "achieved coverage (%)" in r.stdout
    seg = read_segmentation(tmp_path / "comparison.seg.nrrd")
    assert {"Planned coverage", "Planned but remaining"} <= {s.name for s in seg.segments}
    rep = json.loads((tmp_path / "comparison.json").read_text())
    # on one grid the volumes balance exactly
    assert rep["removed_ml"] - rep["outside_original_ml"] == pytest.approx(rep["pre_volume_ml"] - rep["post_volume_ml"], abs=1e-9)
    # the post-op scan is sampled onto PRE's grid without losing volume
    assert rep["post_volume_ml"] == pytest.approx(rep["post_source_volume_ml"], rel=0.03)
    # on the planning grid itself (no new scan) the comparison is the simulated truth, voxel for voxel
    write_scan(tmp_path / "same.seg.nrrd", post, oblique=False)
    same = compare(PHANTOMS / "case7.seg.nrrd", tmp_path / "same.seg.nrrd", doc)
    assert same.removed.sum() == (pre.grid.mask & ~post.mask).sum() and same.outside.sum() == 0


def test_duration_comes_from_the_journal(spheres, tmp_path):
    j = tmp_path / "j.jsonl"
    j.write_text('{"event": "start", "t": 1000.0}\n{"event": "reached", "index": 0, "t": 1030.0}\n'
                 '{"event": "reached", "index": 1, "t": 1600.0}\n{"event": "done", "t": 1601.0}\n')
    rep = compare(spheres / "pre.nrrd", spheres / "post.nrrd", journal=j).report()
    assert rep["duration_min"] == pytest.approx(10.0)


def test_post_op_surface_mesh_is_compared_on_the_pre_op_lattice(spheres, tmp_path):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=5, radius=R2)
    mesh.apply_translation(C2 * np.array([-1.0, -1.0, 1.0]))  # written in LPS, as Slicer exports
    mesh.export(str(tmp_path / "post.stl"))
    rep = compare(spheres / "pre.nrrd", tmp_path / "post.stl").report()
    d = np.linalg.norm(C2 - C1)
    vi = lens_ml(R1, R2, d)
    assert rep["remaining_ml"] == pytest.approx(vi, abs=0.03 * 4 / 3 * np.pi * R1**3 / 1000)
    assert rep["post_volume_ml"] == pytest.approx(mesh.volume / 1000, rel=0.03)


def test_comparison_picture_axes_point_where_they_say_on_an_oblique_left_handed_grid():
    from vcpp.postop.comparison import display_axes

    from conftest import rotation

    # an LPS-like oblique grid: i toward the patient's left, j toward posterior, k up; left-handed
    m = np.eye(4)
    m[:3, :3] = rotation(0.15, -0.1, 0.2) @ np.diag([-0.7, -0.7, 3.0])
    m[:3, 0] *= -1 if np.linalg.det(m[:3, :3]) > 0 else 1  # make it left-handed whatever the rotation
    assert np.linalg.det(m[:3, :3]) < 0
    axes = display_axes(m)
    for a, (letter, reversed_) in enumerate(axes):
        k = "RAS".index(letter)
        step = m[:3, a] * (-1 if reversed_ else 1)  # one voxel along the displayed direction, RAS mm
        # drawn this way, moving along the displayed axis moves toward the named direction
        assert step[k] > 0 and abs(step[k]) == np.max(np.abs(step))
    assert sorted(x[0] for x in axes) == ["A", "R", "S"]
