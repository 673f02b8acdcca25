"""Plan a folder of cases with the module's MRML logic, headless.

Inside Slicer:
    Slicer --no-main-window --python-script Resources/Scripts/vcpp_batch.py --cases DIR --out DIR [--radius MM]
Outside (slicer-core, or any Python with the vcpp package and Slicer's libraries):
    python Resources/Scripts/vcpp_batch.py --cases DIR --out DIR

Each case is ``NAME.seg.nrrd`` with its trajectory ``NAME.trajectory.mrk.json`` (a markups
line: entry, target). Both are loaded through Slicer's own storage nodes into the MRML
scene, converted by the module's adapters, planned, shown in the scene (curve, segments,
tube, table) and written to ``OUT/NAME/``. Exit status: 0 when every case planned, 1 when
some failed (each failure printed), 2 for bad arguments.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
# the module's helper package VCPPModuleLib: in the source tree under VCPPModule/, in the built
# extension beside Resources/ (inside Slicer the module folder is on the path already)
for extra in (HERE.parent.parent / "VCPPModule", HERE.parent.parent):
    if (extra / "VCPPModuleLib").is_dir() and str(extra) not in sys.path:
        sys.path.insert(0, str(extra))


def load_segmentation(scene, path):
    import slicer

    node = scene.AddNewNodeByClass("vtkMRMLSegmentationNode", Path(path).name.split(".")[0])
    storage = scene.AddNode(slicer.vtkMRMLSegmentationStorageNode())
    storage.SetFileName(str(path))
    if not storage.ReadData(node):
        raise RuntimeError(f"Slicer could not read {path}")
    node.SetAndObserveStorageNodeID(storage.GetID())
    return node


def load_line(scene, path):
    import slicer

    node = scene.AddNode(slicer.vtkMRMLMarkupsLineNode())
    node.SetName(Path(path).name.split(".")[0])
    # created directly: outside the Slicer application no markups logic registers this class
    storage = scene.AddNode(slicer.vtkMRMLMarkupsJsonStorageNode())
    storage.SetFileName(str(path))
    if not storage.ReadData(node):
        raise RuntimeError(f"Slicer could not read {path}")
    return node


def register_converters():
    import slicer

    f = slicer.vtkSegmentationConverterFactory.GetInstance()
    rules = f.GetConverterRules() if hasattr(f, "GetConverterRules") else []
    if not rules:
        f.RegisterConverterRule(slicer.vtkBinaryLabelmapToClosedSurfaceConversionRule())
        f.RegisterConverterRule(slicer.vtkClosedSurfaceToBinaryLabelmapConversionRule())


def plan_case(scene, seg_path: Path, traj_path: Path, out: Path, radius: float | None) -> dict:
    from VCPPModuleLib import mrml as mm
    from vcpp.outputs.files import write_outputs
    from vcpp.plan.document import PlanRequest
    from vcpp.planning.pipeline import plan_prepared, prepare
    from vcpp.robot.kinematics import resolve_robot

    seg = load_segmentation(scene, seg_path)
    line = load_line(scene, traj_path)
    sid = seg.GetSegmentation().GetNthSegmentID(0)
    hem = mm.segment_to_hematoma(seg, sid)
    entry, target = mm.line_points(line)
    robot = resolve_robot(radius=radius)
    req = PlanRequest(str(seg_path), tuple(entry), tuple(target), robot=robot)
    res = plan_prepared(req, prepare(req, hematoma=hem))
    mm.show_plan(scene, res, prefix=f"{seg.GetName()} VCPP")
    write_outputs(res, out, picture=False)
    return res.metrics


def main(argv: list[str]) -> int:
    if argv and argv[0] == "--":
        argv = argv[1:]
    ap = argparse.ArgumentParser(prog="vcpp_batch.py")
    ap.add_argument("--cases", required=True)
    ap.add_argument("--out", required=True)
    ap.add_argument("--radius", type=float)
    try:
        args = ap.parse_args(argv)
    except SystemExit:
        return 2
    import slicer

    register_converters()
    scene = getattr(slicer, "mrmlScene", None) or slicer.vtkMRMLScene()
    cases = sorted(Path(args.cases).glob("*.seg.nrrd"))
    if not cases:
        print(f"vcpp_batch: no .seg.nrrd files in {args.cases}", file=sys.stderr)
        return 2
    failed = 0
    for seg_path in cases:
        name = seg_path.name[: -len(".seg.nrrd")]
        traj = seg_path.with_name(f"{name}.trajectory.mrk.json")
        try:
            m = plan_case(scene, seg_path, traj, Path(args.out) / name, args.radius)
            print(f"{name}: whole-clot residual {m['residual_ml']:.1f} ml ({100 * m['removed_fraction']:.0f} % removed), "
                  f"{m['waypoints']} waypoints, distQ {m['dist_q']:.0f}, {m['planning_time_s']:.2f} s")
        except Exception as exc:  # report and go on with the next case
            failed += 1
            print(f"{name}: FAILED: {exc}", file=sys.stderr)
    return 1 if failed else 0


if __name__ == "__main__":
    status = main(sys.argv[1:])
    try:
        import slicer

        if hasattr(slicer, "app"):  # inside the Slicer application
            slicer.util.exit(status)
    except ImportError:
        pass
    sys.exit(status)
