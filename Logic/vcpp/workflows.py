"""Whole commands as library functions: plan and write every file, and the demo's loop.

The command line (:mod:`vcpp.cli`) parses arguments and prints; these functions do the work
and return what they made, so the Slicer module, a script under ``PythonSlicer`` and the
tests run exactly what ``vcpp plan`` and ``vcpp demo`` run.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Optional


from . import defaults
from .errors import VCPPError
from .plan.document import PlanRequest

Say = Callable[[str], None]


@dataclass
class PlannedFiles:
    """The results of :func:`plan_and_write`: one result per planner, its files, the overview picture."""

    results: list
    files: list[dict[str, Path]]
    overview_picture: Optional[Path] = None


def plan_and_write(request: PlanRequest, planners: list[str], out_dir: str | os.PathLike,
                   tube_at: Optional[list[int]] = None, say: Say = lambda s: None) -> PlannedFiles:
    """Prepare once, plan with every named planner, write each plan's files into ``out_dir``
    (prefixed by the planner's name when there are several) and, for several, one picture
    of all paths side by side."""
    from .outputs.files import write_outputs
    from .outputs.render import plot_plans
    from .planning.pipeline import plan_prepared, prepare, warm_up

    warm_up()  # compile or load the kernels before the clock starts
    prep = prepare(request)
    results = [plan_prepared(request, prep, replace(request.params, planner=name)) for name in planners]
    out = Path(out_dir)
    written = []
    for r in results:
        prefix = f"{r.plan.params.planner}_" if len(results) > 1 else ""
        written.append(write_outputs(r, out, tube_at=tube_at, picture=len(results) == 1, prefix=prefix))
    overview = None
    if len(results) > 1:
        overview = out / "planners.png"
        plot_plans(overview, results, titles=planners)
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
    req = doc.request
    pre = load_hematoma(req.input, req.segment, req.label, req.voxel_size, req.component)
    out = Path(out_dir)
    upto = int(stop_fraction * (len(doc) - 1))
    post_path = out / "post_op.seg.nrrd"
    write_scan(post_path, aspirate(pre.grid, tip_path_ras(doc, upto), radius_mm))
    cmp = compare(pre, post_path, doc)
    cmp_files = write_comparison(cmp, out)
    rr = replan(doc, post_path, doc.q[upto])
    files = write_outputs(rr.result, out, prefix="replan_", picture=True) if rr.status == "planned" else {}
    return DemoLoop(upto, post_path, cmp, cmp_files, rr, files)
