"""Hematoma input in image space, resampling, writing, margin, phantoms, bad input."""

from __future__ import annotations

import json
import subprocess
import sys

import nibabel as nib
import numpy as np
import pytest

from conftest import PHANTOMS, ellipsoid, labelmap_of, rotation, sphere, write_nrrd_labelmap
from vcpp import VCPPError
from vcpp.volume.grid import LabelImage, VoxelGrid, resample_isotropic
from vcpp.volume.margin import apply_margin
from vcpp.volume.phantoms import PAPER_VOLUMES_ML, make_phantom
from vcpp.volume.io import SegmentOut, load_hematoma, read_segmentation, write_segmentation

OBLIQUE = rotation(0.3, -0.2, 0.5)
LEFT_HANDED = OBLIQUE @ np.diag([1.0, 1.0, -1.0])


@pytest.mark.parametrize("rot", [OBLIQUE, LEFT_HANDED], ids=["oblique", "left-handed"])
@pytest.mark.parametrize("spacing", [(0.45, 0.45, 5.0), (0.8, 1.3, 2.0)])
def test_sphere_volume_and_centroid_on_oblique_anisotropic_grid(tmp_path, rot, spacing):
    center, radius = np.array([12.3, -40.2, 7.7]), 15.0  # 14.14 ml
    data, m = labelmap_of(sphere(center, radius), spacing, rot, center, radius + 8)
    path = tmp_path / "sphere.nrrd"
    write_nrrd_labelmap(path, data, m)
    lv = load_hematoma(path, label=1)
    analytic_ml = 4 / 3 * np.pi * radius**3 / 1000
    assert abs(lv.grid.volume_ml / lv.source_volume_ml - 1) < 0.02
    # the source's own sampling error (5 mm slices) is not ours; resampling adds at most 2 %
    assert abs(lv.grid.volume_ml / analytic_ml - 1) < abs(lv.source_volume_ml / analytic_ml - 1) + 0.02
    assert np.linalg.norm(lv.grid.centroid_ras() - center) < 0.5
    assert np.allclose(lv.grid.spacing, 1.0)
    # image space: the grid's axes are the source's axes
    assert np.allclose(lv.grid.ijk_to_ras[:3, :3], rot, atol=1e-9)


def test_ellipsoid_in_nifti(tmp_path):
    rot = rotation(-0.4, 0.25, 1.1)
    center = np.array([-20.0, 5.0, 30.0])
    axes = np.array([22.0, 15.0, 10.0])  # 13.8 ml
    data, m = labelmap_of(ellipsoid(center, axes, rot), (0.6, 0.6, 3.0), OBLIQUE, center, axes.max() + 6, label=3)
    path = tmp_path / "e.nii.gz"
    nib.save(nib.Nifti1Image(data, m), str(path))  # NIfTI affines are RAS
    lv = load_hematoma(path, label=3)
    analytic_ml = 4 / 3 * np.pi * axes.prod() / 1000
    assert abs(lv.grid.volume_ml / lv.source_volume_ml - 1) < 0.02
    assert abs(lv.grid.volume_ml / analytic_ml - 1) < abs(lv.source_volume_ml / analytic_ml - 1) + 0.02
    assert np.linalg.norm(lv.grid.centroid_ras() - center) < 0.5


def test_lps_and_ras_nrrd_give_the_same_positions(tmp_path):
    center = np.array([10.0, 20.0, -5.0])
    data, m = labelmap_of(sphere(center, 8.0), (0.7, 0.9, 1.5), OBLIQUE, center, 12)
    write_nrrd_labelmap(tmp_path / "lps.nrrd", data, m, "left-posterior-superior")
    write_nrrd_labelmap(tmp_path / "ras.nrrd", data, m, "right-anterior-superior")
    a = read_segmentation(tmp_path / "lps.nrrd")
    b = read_segmentation(tmp_path / "ras.nrrd")
    assert np.allclose(a.ijk_to_ras, m) and np.allclose(b.ijk_to_ras, m)


def test_seg_nrrd_round_trip_keeps_every_voxel_position(tmp_path):
    rng = np.random.default_rng(4)
    mask_a = rng.random((20, 17, 9)) > 0.7
    mask_b = rng.random((20, 17, 9)) > 0.8  # overlaps a: needs the 4-D layout
    m = np.eye(4)
    m[:3, :3] = LEFT_HANDED * np.array([0.5, 0.7, 2.5])
    m[:3, 3] = [3.0, -2.0, 40.0]
    path = tmp_path / "two.seg.nrrd"
    write_segmentation(path, m, [SegmentOut("A", mask_a), SegmentOut("Vessel", mask_b, (1, 0, 0))], crop=True)
    seg = read_segmentation(path)
    assert [s.name for s in seg.segments] == ["A", "Vessel"]
    assert seg.layers.shape[0] == 2
    for name, mask in (("A", mask_a), ("Vessel", mask_b)):
        got = seg.mask(seg.find(name))
        ras_written = VoxelGrid(mask, m).centers_ras()
        ras_read = VoxelGrid(got, seg.ijk_to_ras).centers_ras()
        assert len(ras_read) == mask.sum()
        assert np.allclose(np.sort(ras_written, axis=0), np.sort(ras_read, axis=0))
    header = open(path, "rb").read(3000).decode("latin-1")
    for key in ("space: left-posterior-superior", "Segment0_Extent:=", "Segment1_Layer:=1", "Segmentation_ReferenceImageExtentOffset:="):
        assert key in header


def test_segment_selection_and_errors(tmp_path):
    m = np.eye(4)
    a = np.zeros((10, 10, 10), bool)
    a[2:5, 2:5, 2:5] = True
    b = np.zeros_like(a)
    b[6:9, 6:9, 6:9] = True
    path = tmp_path / "s.seg.nrrd"
    write_segmentation(path, m, [SegmentOut("Hematoma", a), SegmentOut("Ventricle", b)])
    assert load_hematoma(path, segment="Ventricle").grid.voxels == 27
    assert load_hematoma(path, label=1).source["segment"] == "Hematoma"
    with pytest.raises(VCPPError, match="'Nope' not found.*'Hematoma'.*'Ventricle'"):
        load_hematoma(path, segment="Nope")
    with pytest.raises(VCPPError, match="holds 2 segments"):
        load_hematoma(path)


def test_segment_extent_is_honoured(tmp_path):
    import nrrd

    data = np.zeros((12, 12, 12), np.uint8)
    data[1:4, 1:4, 1:4] = 1
    data[8:11, 8:11, 8:11] = 1  # outside the declared extent: not part of the segment
    header = {"space": "left-posterior-superior", "space directions": np.eye(3), "space origin": np.zeros(3),
              "kinds": ["domain"] * 3, "Segment0_ID": "S1", "Segment0_Name": "Clot", "Segment0_LabelValue": "1",
              "Segment0_Layer": "0", "Segment0_Extent": "1 3 1 3 1 3"}
    nrrd.write(str(tmp_path / "e.seg.nrrd"), data, header, index_order="F",
               custom_field_map={k: "string" for k in header if k.startswith("Segment")})
    seg = read_segmentation(tmp_path / "e.seg.nrrd")
    assert seg.mask(seg.find("Clot")).sum() == 27


def test_slicer_written_segmentation_reads_at_the_same_positions(tmp_path):
    """A .seg.nrrd written by Slicer's own storage node (slicer-core) lands on the same RAS voxels."""
    slicer = pytest.importorskip("slicer")
    from vtkmodules.util.numpy_support import vtk_to_numpy

    factory = slicer.vtkSegmentationConverterFactory.GetInstance()
    factory.RegisterConverterRule(slicer.vtkBinaryLabelmapToClosedSurfaceConversionRule())
    factory.RegisterConverterRule(slicer.vtkClosedSurfaceToBinaryLabelmapConversionRule())
    scene = slicer.vtkMRMLScene()
    node = slicer.vtkMRMLSegmentationNode()
    scene.AddNode(node)
    img = slicer.vtkOrientedImageData()
    img.SetDimensions(14, 12, 8)
    img.SetSpacing(0.5, 0.7, 2.0)
    img.SetOrigin(10, -20, 30)
    d = slicer.vtkMatrix4x4() if hasattr(slicer, "vtkMatrix4x4") else None
    from vtkmodules.vtkCommonMath import vtkMatrix4x4

    d = vtkMatrix4x4()
    rot = rotation(0.2, 0.1, -0.3)
    for r in range(3):
        for c in range(3):
            d.SetElement(r, c, rot[r, c])
    img.SetDirectionMatrix(d)
    img.AllocateScalars(3, 1)  # VTK_UNSIGNED_CHAR
    arr = vtk_to_numpy(img.GetPointData().GetScalars())
    arr[:] = 0
    kji = arr.reshape(8, 12, 14)
    kji[2:6, 3:8, 4:11] = 1
    img.Modified()
    sid = node.GetSegmentation().AddEmptySegment("clot", "Clot", [0.8, 0.5, 0.3])
    slicer.vtkSlicerSegmentationsModuleLogic.SetBinaryLabelmapToSegment(img, node, sid)
    storage = slicer.vtkMRMLSegmentationStorageNode()
    scene.AddNode(storage)
    storage.SetFileName(str(tmp_path / "slicer.seg.nrrd"))
    assert storage.WriteData(node)
    seg = read_segmentation(tmp_path / "slicer.seg.nrrd")
    got = VoxelGrid(seg.mask(seg.find("Clot")), seg.ijk_to_ras).centers_ras()
    # expected: RAS of the painted voxels from the image's own geometry
    ijk = np.argwhere(np.transpose(kji, (2, 1, 0)) > 0)
    m = np.eye(4)
    m[:3, :3] = rot * np.array([0.5, 0.7, 2.0])
    m[:3, 3] = [10, -20, 30]
    want = ijk @ m[:3, :3].T + m[:3, 3]
    assert len(got) == len(want) == 4 * 5 * 7
    assert np.allclose(np.sort(got, axis=0), np.sort(want, axis=0), atol=1e-6)


def test_mesh_input_voxelizes_to_the_analytic_volume(tmp_path):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=5, radius=16.0)  # 17.2 ml
    mesh.apply_translation([5.0, -3.0, 12.0])
    path = tmp_path / "clot.stl"
    mesh.export(str(path))  # no SPACE= comment: read as LPS, as Slicer exports
    lv = load_hematoma(path)
    assert abs(lv.grid.volume_ml / mesh.volume * 1000 - 1) < 0.02
    assert np.linalg.norm(lv.grid.centroid_ras() - np.array([-5.0, 3.0, 12.0])) < 0.5  # LPS -> RAS


def test_disconnected_pieces_keep_the_largest_with_a_warning(tmp_path):
    data = np.zeros((30, 30, 30), np.uint8)
    data[2:12, 2:12, 2:12] = 1
    data[20:24, 20:24, 20:24] = 1
    write_nrrd_labelmap(tmp_path / "two.nrrd", data, np.eye(4))
    lv = load_hematoma(tmp_path / "two.nrrd", label=1)
    assert lv.grid.voxels == 1000
    assert "2 disconnected pieces" in lv.warnings[0] and "0.06 ml" in lv.warnings[0]
    assert load_hematoma(tmp_path / "two.nrrd", label=1, component="all").grid.voxels == 1064
    assert load_hematoma(tmp_path / "two.nrrd", label=1, component=2).grid.voxels == 64


def test_large_ct_labelmap_is_cropped_before_resampling():
    data = np.zeros((512, 512, 40), np.uint8)
    data[200:300, 300:380, 10:18] = 1  # 45 x 36 x 40 mm = 64.8 ml
    m = np.diag([0.45, 0.45, 5.0, 1.0])
    grid = resample_isotropic(LabelImage(data, m), 1, 1.0)
    assert max(grid.shape) <= 45 + 3  # the bounding box plus padding, not the whole scan
    assert abs(grid.volume_ml / 64.8 - 1) < 0.02


@pytest.mark.parametrize("radius,margin", [(15.0, 5.0), (12.0, 3.0)])
def test_margin_of_a_sphere_matches_the_analytic_radius(radius, margin):
    s = 0.5
    n = int(2 * (radius + 3) / s)
    m = np.diag([s, s, s, 1.0])
    grid = VoxelGrid(np.zeros((n, n, n), bool), m)
    c = np.full(3, (n - 1) * s / 2) + 0.13
    mask = np.linalg.norm(grid.ijk_to_ras_points(np.argwhere(np.ones((n, n, n)))) - c, axis=1) <= radius
    grid = grid.with_mask(mask.reshape(n, n, n))
    for method in ("distance", "centroid"):
        mr = apply_margin(grid, margin, method)
        r_eff = (3 * mr.volume_after_ml * 1000 / (4 * np.pi)) ** (1 / 3)
        assert abs(r_eff - (radius - margin)) < s, method
        assert mr.components == 1


def test_margin_that_splits_warns_and_one_that_leaves_nothing_fails():
    mask = np.zeros((40, 20, 20), bool)
    mask[2:18, 2:18, 2:18] = True
    mask[22:38, 2:18, 2:18] = True
    mask[17:23, 8:12, 8:12] = True  # a thin bridge
    grid = VoxelGrid(mask, np.eye(4))
    mr = apply_margin(grid, 3.0)
    assert mr.components == 2 and "splits" in mr.warnings[0]
    with pytest.raises(VCPPError, match="leaves nothing"):
        apply_margin(grid, 20.0)


def test_shipped_phantoms_have_the_paper_volumes():
    for n, vol in enumerate(PAPER_VOLUMES_ML, start=1):
        lv = load_hematoma(PHANTOMS / f"case{n}.seg.nrrd")
        assert abs(lv.source_volume_ml / vol - 1) < 0.02
        assert abs(lv.grid.volume_ml / lv.source_volume_ml - 1) < 0.02
        assert len(lv.grid.components()) == 1
    # the generator is seeded: the same seed gives the same labelmap
    a, b = make_phantom(5.0, 5), make_phantom(5.0, 5)
    assert np.array_equal(a.grid.mask, b.grid.mask) and np.allclose(a.entry_ras, b.entry_ras)


def test_phantoms_are_non_convex():
    from scipy.spatial import ConvexHull

    from scipy.spatial import Delaunay

    for n in range(1, 8):
        g = load_hematoma(PHANTOMS / f"case{n}.seg.nrrd").grid
        pts = g.centers_ras()
        hull = Delaunay(pts[ConvexHull(pts).vertices])
        every = g.ijk_to_ras_points(np.argwhere(np.ones(g.shape, bool)))
        in_hull = hull.find_simplex(every) >= 0
        # a convex shape fills its hull; these leave creases between their lobes
        assert g.voxels < 0.95 * in_hull.sum(), n


def run_cli(*args, cwd=None):
    return subprocess.run([sys.executable, "-m", "vcpp", *map(str, args)], capture_output=True, text=True, cwd=cwd)


def run_main(*args, cwd):
    """``vcpp.cli.main`` (what the ``vcpp`` program runs) in this process, from ``cwd``: its exit code and
    what it printed, as :func:`run_cli` gives them (without the half second of a new process's imports)."""
    import contextlib
    import io
    import os

    from vcpp.cli import main

    out, err, here = io.StringIO(), io.StringIO(), os.getcwd()
    os.chdir(cwd)
    try:
        with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
            try:
                code = main([str(a) for a in args])
            except SystemExit as exc:  # argparse's own errors
                code = exc.code
    finally:
        os.chdir(here)
    return subprocess.CompletedProcess(args, code, out.getvalue(), err.getvalue())


def test_cli_info_json():
    r = run_cli("info", PHANTOMS / "case5.seg.nrrd", "--json")
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    for key in ("total_ml", "planned_piece_ml", "voxels", "margin_voxels", "margin_volume_ml", "centroid_ras",
                "components_after_margin"):
        assert key in info
    assert abs(info["total_ml"] - 16.9) < 0.4
    assert info["margin_voxels"] < info["voxels"]


@pytest.mark.parametrize(
    "args,fragment",
    [
        (["info", "missing.seg.nrrd"], "does not exist"),
        (["info", "{flat}", "--label", "1"], "2-D"),
        (["info", "{float}"], "non-integer"),
        (["info", "{seg}", "--segment", "Nope"], "not found"),
        (["info", "{seg}", "--margin", "40"], "leaves nothing"),
        (["plan", "{seg}", "--entry", "0,0,0", "--out", "{out}"], "trajectory is missing"),
        (["plan", "{seg}", "--trajectory", "{traj}", "--out", "{flat}"], "is an existing file"),
        (["plan", "{seg}", "--trajectory", "{traj}", "--aspiration-radius", "-2", "--out", "{out}"],
         "--aspiration-radius must be a non-negative"),
        (["plan", "{seg}", "--trajectory", "{traj}", "--aspiration-radius", "nan", "--out", "{out}"],
         "--aspiration-radius must be a non-negative"),
        (["plan", "{seg}", "--trajectory", "{traj}", "--radius", "-3", "--out", "{out}"], "--radius must be a positive"),
        (["study", "{cases}", "--entries", "0", "--out", "{out}"], "--entries must be at least 1"),
        (["info", "{zero}"], "the labelmap is empty"),
        (["controller", "--port", "{busy}"], "uses that port"),
        (["info", "{ct}"], "looks like an image"),
        (["plan", "{seg}", "--entry", "0,0,0", "--target", "200,200,200", "--out", "{out}"], "reaches no voxel"),
    ],
)
def test_cli_bad_input_is_one_line_exit_2_and_no_output(tmp_path, args, fragment):
    import nrrd

    nrrd.write(str(tmp_path / "flat.nrrd"), np.ones((5, 5), np.uint8))
    nrrd.write(str(tmp_path / "float.nrrd"), np.random.default_rng(0).random((5, 5, 5)),
               {"space": "left-posterior-superior", "space directions": np.eye(3), "space origin": np.zeros(3)})
    ct = np.random.default_rng(1).integers(-1000, 2000, (40, 40, 20)).astype(np.int16)  # a CT in Hounsfield units
    nrrd.write(str(tmp_path / "ct.nrrd"), ct,
               {"space": "left-posterior-superior", "space directions": np.eye(3), "space origin": np.zeros(3)})
    nrrd.write(str(tmp_path / "zero.nrrd"), np.zeros((6, 6, 6), np.uint8),
               {"space": "left-posterior-superior", "space directions": np.eye(3), "space origin": np.zeros(3)})
    (tmp_path / "cases").mkdir()
    import shutil
    import socket

    shutil.copy(PHANTOMS / "case7.seg.nrrd", tmp_path / "cases")
    busy = socket.socket()
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    subst = {"{flat}": tmp_path / "flat.nrrd", "{float}": tmp_path / "float.nrrd",
             "{seg}": PHANTOMS / "case7.seg.nrrd", "{out}": tmp_path / "out",
             "{traj}": PHANTOMS / "case7.trajectory.mrk.json", "{zero}": tmp_path / "zero.nrrd",
             "{cases}": tmp_path / "cases", "{busy}": str(busy.getsockname()[1]), "{ct}": tmp_path / "ct.nrrd"}
    # a new process for two of them (what a user's shell runs), the others through the same main()
    run = run_cli if fragment in ("does not exist", "reaches no voxel") else run_main
    try:
        r = run(*[subst.get(a, a) for a in args], cwd=tmp_path)
    finally:
        busy.close()
    assert r.returncode == 2
    # one line says what was wrong; on a busy machine the progress lines of a command that ran past its
    # quiet window may come before it (they are progress, not the error): no timing decides the test
    import re

    lines = [x for x in r.stderr.strip().splitlines() if not re.match(r"^\s*\d+\.\d % \(\d+/\d+\) ", x)]
    assert len(lines) == 1 and fragment in lines[0] and "Traceback" not in r.stderr
    assert not (tmp_path / "out").exists()


def test_writes_are_atomic_and_leave_nothing_on_failure(tmp_path):
    m = np.eye(4)
    target = tmp_path / "x.seg.nrrd"
    with pytest.raises(VCPPError):
        write_segmentation(target, m, [SegmentOut("a", np.ones((3, 3, 3), bool)), SegmentOut("b", np.ones((2, 2, 2), bool))])
    assert list(tmp_path.iterdir()) == []


def test_detached_header_nrrd(tmp_path):
    import nrrd

    center = np.array([0.0, 5.0, -3.0])
    data, m = labelmap_of(sphere(center, 14.0), (0.7, 0.7, 2.0), OBLIQUE, center, 20)
    lps = np.diag([-1.0, -1.0, 1.0, 1.0]) @ m
    nrrd.write(str(tmp_path / "s.nhdr"), data, {"space": "left-posterior-superior", "space directions": lps[:3, :3].T,
                                                "space origin": lps[:3, 3]}, detached_header=True, index_order="F")
    lv = load_hematoma(tmp_path / "s.nhdr", label=1)
    assert abs(lv.grid.volume_ml / lv.source_volume_ml - 1) < 0.02
    assert np.linalg.norm(lv.grid.centroid_ras() - center) < 0.5


@pytest.mark.parametrize("fmt", ["ply", "obj", "vtp", "vtk"])
def test_mesh_formats(tmp_path, fmt):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=4, radius=15.0)
    mesh.apply_translation([10.0, 20.0, 30.0])
    path = tmp_path / f"m.{fmt}"
    if fmt in ("ply", "obj"):
        mesh.export(str(path))
    else:
        from vtkmodules.util.numpy_support import numpy_to_vtk, numpy_to_vtkIdTypeArray
        from vtkmodules.vtkCommonCore import vtkPoints
        from vtkmodules.vtkCommonDataModel import vtkCellArray, vtkPolyData
        from vtkmodules.vtkIOLegacy import vtkPolyDataWriter
        from vtkmodules.vtkIOXML import vtkXMLPolyDataWriter

        pts = vtkPoints()
        pts.SetData(numpy_to_vtk(np.asarray(mesh.vertices), deep=True))
        cells = vtkCellArray()
        cells.SetData(numpy_to_vtkIdTypeArray(np.arange(0, 3 * len(mesh.faces) + 1, 3, dtype=np.int64), deep=True),
                      numpy_to_vtkIdTypeArray(np.asarray(mesh.faces, np.int64).ravel(), deep=True))
        poly = vtkPolyData()
        poly.SetPoints(pts)
        poly.SetPolys(cells)
        w = vtkXMLPolyDataWriter() if fmt == "vtp" else vtkPolyDataWriter()
        w.SetFileName(str(path))
        w.SetInputData(poly)
        assert w.Write()
    lv = load_hematoma(path)
    assert abs(lv.grid.volume_ml / (mesh.volume / 1000) - 1) < 0.02
    assert np.linalg.norm(lv.grid.centroid_ras() - np.array([-10.0, -20.0, 30.0])) < 0.5  # LPS on disk


def test_mesh_marked_ras_is_not_flipped(tmp_path):
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=4, radius=12.0)
    mesh.apply_translation([10.0, 20.0, 30.0])
    text = mesh.export(file_type="obj")
    (tmp_path / "ras.obj").write_text("# SPACE=RAS\n" + text)
    lv = load_hematoma(tmp_path / "ras.obj")
    assert np.linalg.norm(lv.grid.centroid_ras() - np.array([10.0, 20.0, 30.0])) < 0.5


def test_cli_phantom_writes_a_case_of_the_requested_volume(tmp_path):
    r = run_cli("phantom", "--volume", "8", "--seed", "9", "--name", "p", "--out", tmp_path)
    assert r.returncode == 0, r.stderr
    info = json.loads(run_cli("info", tmp_path / "p.seg.nrrd", "--json").stdout)
    assert abs(info["source_volume_ml"] / 8 - 1) < 0.02
    from vcpp.volume.markups import read_trajectory

    e, t = read_trajectory(tmp_path / "p.trajectory.mrk.json")
    assert np.linalg.norm(np.array(info["centroid_ras"]) - t) < 1.0  # the target is the centroid
    assert 30 < np.linalg.norm(e - t) < 120  # a skull entry a tube can span


def test_vtk_stays_out_of_the_base_install_and_a_mesh_without_it_says_what_to_do(tmp_path):
    """Slicer's Python has its own VTK: installing the package there must not bring a second one."""
    import tomllib

    from pathlib import Path

    meta = tomllib.loads((Path(__file__).resolve().parents[1] / "pyproject.toml").read_text())["project"]
    assert not any(d.lower().startswith("vtk") for d in meta["dependencies"])
    assert any(d.startswith("vtk") for d in meta["optional-dependencies"]["mesh"])
    import trimesh

    mesh = trimesh.creation.icosphere(subdivisions=2, radius=10.0)
    mesh.export(str(tmp_path / "ball.stl"))
    code = ("import sys; sys.modules['vtkmodules'] = None\n"  # as a Python without VTK
            "from vcpp.cli import main; sys.exit(main(['info', sys.argv[1]]))")
    r = subprocess.run([sys.executable, "-c", code, str(tmp_path / "ball.stl")], capture_output=True, text=True)
    assert r.returncode == 2 and "pip install 'vcpp[mesh]'" in r.stderr and len(r.stderr.strip().splitlines()) == 1
