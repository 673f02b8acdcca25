"""Whole commands as library functions: plan and write every file, and the demo's loop.

The command line (:mod:`vcpp.cli`) parses arguments and prints; these functions do the work
and return what they made, so the Slicer module, a script under ``PythonSlicer`` and the
tests run exactly what ``vcpp plan`` and ``vcpp demo`` run.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Optional


from . import defaults
from .errors import VCPPError
from .plan.document import PlanRequest
from .progress import ProgressReporter


@dataclass
class PlannedFiles:
    """The results of :func:`plan_and_write`: one result per planner, its files, the overview picture."""

    results: list
    files: list[dict[str, Path]]
    overview_picture: Optional[Path] = None


def plan_and_write(request: PlanRequest, planners: list[str], out_dir: str | os.PathLike,
                   tube_at: Optional[list[int]] = None, progress: Optional[ProgressReporter] = None,
                   replace_existing: bool = False, picture: bool = True) -> PlannedFiles:
    """Prepare once, plan with every named planner, write each plan's files into ``out_dir``
    (prefixed by the planner's name when there are several) and, for several, one picture
    of all paths side by side (no picture with ``picture=False``: a batch that looks at the
    numbers saves the second or so a picture costs). ``progress`` is told of every step.

    The files are one output set: staged beside ``out_dir`` and swapped in at the end (see
    :func:`vcpp.atomic.staged_folder`); ``out_dir`` is checked before any planning, and an earlier
    output set there is replaced only with ``replace_existing``."""
    from .atomic import check_output_folder, staged_folder

    from .outputs.render import Painter

    check_output_folder(out_dir, replace_existing)  # before the planning, not after it
    report = progress or ProgressReporter(enabled=False)
    painter = Painter() if picture else None  # loads matplotlib beside the planning, draws beside the other files
    try:
        results, warm_s = _plan_all(request, planners, report)
        if all(len(r.plan) == 0 for r in results):  # a plan that reaches nothing is no plan: nothing is written
            why = "; ".join(dict.fromkeys(n for r in results for n in r.plan.notes)) or "nothing is reachable"
            raise VCPPError(f"the trajectory reaches no voxel of the hematoma inside the margin ({why}): aim the "
                            "target inside the hematoma, or choose another entry point, tube or margin")
        final = Path(out_dir)
        with staged_folder(out_dir, replace_existing) as stage:
            made = _write_all(results, planners, stage, tube_at, report, warm_s, painter)
    finally:
        if painter is not None:
            painter.cancel()
    # the files by their final names, once the set is in place
    moved = [{k: final / v.name for k, v in files.items()} for files in made.files]
    return PlannedFiles(made.results, moved, None if made.overview_picture is None else final / made.overview_picture.name)


def _plan_all(request: PlanRequest, planners: list[str], report: ProgressReporter) -> tuple[list, float]:
    from .planning.pipeline import plan_prepared, prepare, warm_up

    steps = 1 + len(planners) * 8 + (len(planners) > 1)
    report.update(0, steps, "loading the compiled kernels", force=True)
    t0 = time.perf_counter()
    warm_up()  # compile (first run) or load the kernels before the planning clock starts
    warm_s = time.perf_counter() - t0
    report.update(0, steps, "reading, margin and reachability", force=True)
    prep = prepare(request)
    results = []
    for n, name in enumerate(planners):
        report.update(1 + n, steps, f"planning ({name})", force=True)
        results.append(plan_prepared(request, prep, replace(request.params, planner=name)))
    return results, warm_s


def _write_all(results: list, planners: list[str], out: Path, tube_at: Optional[list[int]],
               report: ProgressReporter, warm_s: float, painter) -> PlannedFiles:
    from .outputs.files import write_outputs

    steps = 1 + len(planners) * 8 + (len(planners) > 1)
    written = []
    # one picture: the path of one plan, or all planners side by side
    picture = out / ("path.png" if len(results) == 1 else "planners.png")
    if painter is not None:
        painter.draw(picture, results, None if len(results) == 1 else planners)
    for n, r in enumerate(results):
        r.timing["warm_up_s"] = warm_s  # beside, never inside, planning_time_s
        prefix = f"{r.plan.params.planner}_" if len(results) > 1 else ""
        base = 1 + len(planners) + 7 * n

        def tell(done, total, what, base=base, name=r.plan.params.planner):
            report.update(base + done, steps, f"writing {what} ({name})", force=True)

        written.append(write_outputs(r, out, tube_at=tube_at, picture=False, prefix=prefix, progress=tell))
    overview = None
    if painter is not None:
        report.update(steps - 1, steps, "picture", force=True)
        painter.wait()
        if len(results) == 1:
            written[0]["picture"] = picture
        else:
            overview = picture
    report.update(steps, steps, "done", force=True)
    report.close()
    return PlannedFiles(results, written, overview)


@dataclass
class DemoLoop:
    """The demo's loop after the new CT: where the procedure stopped, the comparison, the re-plan."""

    upto: int
    post_path: Path
    comparison: object
    comparison_files: dict
    replan: object
    replan_files: dict = field(default_factory=dict)


def simulated_round(plan_path: str | os.PathLike, out_dir: str | os.PathLike, stop_fraction: float = 0.25,
                    radius_mm: float = defaults.ASPIRATION_RADIUS_MM) -> DemoLoop:
    """Simulate aspirating along a written plan up to ``stop_fraction`` of its waypoints, write
    the post-op scan on an oblique grid, compare it with the pre-op segmentation and re-plan the
    residual from the robot's configuration at that waypoint."""
    from .outputs.files import write_outputs
    from .plan.document import load_plan
    from .postop.aspiration import aspirate, tip_path_ras, write_scan
    from .postop.comparison import compare, write_comparison
    from .postop.replan import replan
    from .volume.io import load_hematoma

    if not 0.0 <= stop_fraction <= 1.0:
        raise VCPPError(f"the stop fraction must be between 0 and 1, got {stop_fraction}")
    doc = load_plan(plan_path)
    if len(doc) == 0:
        raise VCPPError(f"{plan_path} has no waypoints: nothing to simulate")
    req = doc.inputs("simulating the procedure")
    pre = load_hematoma(req.input, req.segment, req.label, req.voxel_size, req.component)
    out = Path(out_dir)
    upto = int(stop_fraction * (len(doc) - 1))
    post_path = out / "post_op.seg.nrrd"
    write_scan(post_path, aspirate(pre.clot, tip_path_ras(doc, upto), radius_mm))
    cmp = compare(pre, post_path, doc)
    cmp_files = write_comparison(cmp, out)
    rr = replan(doc, post_path, doc.q[upto])
    files = write_outputs(rr.result, out, prefix="replan_", picture=True) if rr.status == "planned" else {}
    return DemoLoop(upto, post_path, cmp, cmp_files, rr, files)


def rewrite_outputs(plan_path: str | os.PathLike, out_dir: str | os.PathLike, replace_existing: bool = False,
                    picture: bool = True) -> dict:
    """Write every file of a plan again from its ``plan.json`` alone (its input file must still be there):
    the input is read and gridded as the plan says, the plan's own waypoints, metrics, swept share and
    suction flags are kept (nothing is planned again). The files are one output set (see
    :func:`plan_and_write`). Returns the files by role."""
    import numpy as np

    from .atomic import check_output_folder, staged_folder
    from .outputs.files import write_outputs
    from .plan.document import load_plan
    from .planning.pipeline import PlanResult, prepare
    from .planning.planner import Plan

    check_output_folder(out_dir, replace_existing)
    doc = load_plan(plan_path)
    req = doc.inputs("writing the plan's files again")
    prep = prepare(req)
    grid = prep.workspace.hematoma
    if doc.grid_shape is not None and (tuple(doc.grid_shape) != grid.shape
                                       or not np.allclose(doc.grid_ijk_to_ras, grid.ijk_to_ras, atol=1e-6)):
        raise VCPPError(f"{plan_path}: its input {req.input} no longer gives the plan's grid (the file changed?): "
                        "plan it again")
    plan = Plan(list(doc.kind), doc.q, doc.tip_ras, doc.voxel, req.params, doc.shell_width_mm, list(doc.notes))
    result = PlanResult(req, prep, plan, dict(doc.metrics), dict(doc.timing), list(doc.warnings), doc.swept,
                        doc.suction)
    final = Path(out_dir)
    with staged_folder(out_dir, replace_existing) as stage:
        files = write_outputs(result, stage, picture=picture)
    return {k: final / v.name for k, v in files.items()}
