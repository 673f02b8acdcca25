"""Intraoperative re-planning of the residual hematoma from where the robot stands.

The robot stays mounted: the entry frame and the tube are the original plan's.
The residual (the post-operative segmentation, every piece of it, brought onto
the original plan's lattice through RAS or a registration) gets the same safety
margin relative to its new boundary: the tip targets are the residual shrunk by
the margin. The tube body may stay where it was allowed before, the original
hematoma (the aspirated cavity included, the tube has just been there), plus
the residual: ``body="original+residual"`` (default); ``body="residual"`` keeps
the tube inside the residual alone, the conservative choice when the brain may
have collapsed into the cavity. The planner starts from the robot's current
configuration (from the execution journal, or given). Where the
current tube reaches too little of it, the other tubes of the set are
evaluated (the paper: "a second tube can be introduced").
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import NothingLeftError, VCPPError
from ..plan.document import PlanDocument
from ..plan.journal import read_journal
from ..volume.grid import VoxelGrid, covering_grid, embed
from ..planning.pipeline import PlanRequest, PlanResult, load_obstacles, plan_prepared, prepare
from ..robot.kinematics import TUBES, robot_by_name
from ..volume.io import LoadedVolume, Structure, load_hematoma, read_structure, structure_bounds_ras, structure_onto

#: Below this share of the residual's shrunk volume reachable, other tubes are evaluated.
TUBE_SWITCH_BELOW = 0.5


@dataclass
class ReplanResult:
    """A re-plan, or why there is nothing to plan; with what changed and the other tubes' reach."""

    status: str  # "planned" | "nothing-left"
    message: str
    residual_ml: float
    result: PlanResult | None = None
    start_q: list[float] | None = None
    changes: dict = field(default_factory=dict)
    other_tubes: list[dict] = field(default_factory=list)


def current_q_from_journal(journal: str | os.PathLike, plan: PlanDocument) -> np.ndarray:
    """The configuration of the last waypoint the journal records as reached (the plan's start if
    none); a journal of another plan is refused."""
    last = read_journal(journal, plan.plan_id).last_reached
    if last >= len(plan):
        raise VCPPError(f"journal {journal} records waypoint {last}, but the plan has {len(plan)}: give the right plan")
    return plan.q[max(last, 0)].copy()


def structure_on(grid: VoxelGrid, st: Structure, post_to_pre_ras: np.ndarray | None = None) -> np.ndarray:
    """A structure (read from a file or in memory) as a mask on ``grid``, through a registration."""
    t = np.eye(4) if post_to_pre_ras is None else np.asarray(post_to_pre_ras, float)
    return structure_onto(st.kind, st.data, grid, np.linalg.inv(t))


def residual_on_plan_lattice(plan: PlanDocument, post: str | os.PathLike | Structure, segment: str | None = None,
                             label: int | None = None, post_to_pre_ras: np.ndarray | None = None,
                             original: VoxelGrid | None = None) -> tuple[LoadedVolume, VoxelGrid | None]:
    """The post-operative hematoma (all pieces) on the original plan's voxel lattice, and the
    original hematoma on the same grid (None when the plan's input file is not there any more).
    ``post`` is a file or a :class:`Structure` in memory; ``original``, the pre-operative hematoma in
    memory on the plan's grid (a Slicer segment: no file to re-read), else the plan's input file."""
    if plan.grid_shape is None:
        raise VCPPError("the plan file has no planning grid: re-plan needs a plan written by VCPP 0.1 or later")
    st = post if isinstance(post, Structure) else read_structure(post, segment, label)
    kind, data, source_ml = st.kind, st.data, st.source_ml
    t = np.eye(4) if post_to_pre_ras is None else np.asarray(post_to_pre_ras, float)
    ref = VoxelGrid(np.zeros(tuple(plan.grid_shape), bool), np.asarray(plan.grid_ijk_to_ras, float))
    corners = structure_bounds_ras(kind, data)
    corners = corners @ t[:3, :3].T + t[:3, 3] if len(corners) else corners
    # the plan's own grid is included: the original hematoma lies in it
    grid = covering_grid(ref, np.vstack([corners, ref.ijk_to_ras_points(np.array([[0, 0, 0], np.array(ref.shape) - 1]))]))
    mask = structure_on(grid, st, post_to_pre_ras)
    pre = original
    original = None
    req = plan.inputs("re-planning")
    if pre is None and req.input and Path(req.input).exists():
        pre = load_hematoma(req.input, req.segment, req.label, req.voxel_size, req.component).grid
    if pre is not None and pre.shape == ref.shape and np.allclose(pre.ijk_to_ras, ref.ijk_to_ras, atol=1e-6):
        original = grid.with_mask(embed(pre, grid))
    return LoadedVolume(grid.with_mask(mask), source_ml, {"file": str(st.source.get("file", "")), "segment": segment},
                        []), original


def tube_survey(request: PlanRequest, residual: LoadedVolume, tubes: list[str] | None = None,
                body_grid: VoxelGrid | None = None, obstacles: list | None = None,
                not_brain: VoxelGrid | None = None) -> list[dict]:
    """Reachable share of the residual for each tube of the set (no tour: reachability only)."""
    from dataclasses import replace

    out = []
    for name in tubes or list(TUBES):
        try:
            prep = prepare(replace(request, robot=robot_by_name(name)), hematoma=residual, body_grid=body_grid,
                           obstacles=obstacles, not_brain=not_brain)
        except VCPPError as exc:
            out.append({"tube": name, "reachable_fraction": 0.0, "reachable_voxels": 0, "note": str(exc)})
            continue
        out.append({"tube": name, "reachable_fraction": prep.reach.fraction, "reachable_voxels": prep.reach.reachable_voxels,
                    "shrunk_voxels": prep.workspace.tips.voxels})
    return sorted(out, key=lambda d: -d["reachable_voxels"])


def replan(plan: PlanDocument, post: str | os.PathLike | Structure, current_q: np.ndarray, segment: str | None = None,
           label: int | None = None, post_to_pre_ras: np.ndarray | None = None,
           body: str = "original+residual", cavity: str | os.PathLike | Structure | None = None,
           cavity_segment: str | None = None, survey_tubes: bool = True,
           original: VoxelGrid | None = None) -> ReplanResult:
    """Plan the residual hematoma from ``current_q`` with the original frame, tube and obstacles.

    The margin is kept from brain tissue: from the wall of the region that is not brain, the
    residual together with the evacuated cavity. The cavity is the post-op scan's segment
    ``cavity_segment`` (or the file / structure ``cavity``) when given: what the new CT shows,
    brain shift included; otherwise it is derived as the original hematoma minus the residual,
    which assumes the brain has not moved into the cavity. The plan's notes say which was used.
    ``survey_tubes``: where the tube reaches less than half of the residual's safe volume, how far
    each tube of the set would reach (five more reachability runs). ``original``: the pre-operative
    hematoma in memory on the plan's grid, where the plan's input is not a file (Slicer)."""
    if body not in ("original+residual", "residual"):
        raise VCPPError(f"re-planning body volume must be 'original+residual' or 'residual', got {body!r}")
    robot = plan.robot
    q0 = np.asarray(current_q, float).reshape(-1)
    if q0.shape != (3,) or not np.all(np.isfinite(q0)):
        raise VCPPError(f"the current configuration must be three numbers beta1,beta2,alpha; got {current_q}")
    if not robot.within_limits(q0):
        raise VCPPError("the current configuration is outside the robot's joint limits: check «q» or the journal")
    residual, original = residual_on_plan_lattice(plan, post, segment, label, post_to_pre_ras, original)
    body_grid = None
    notes = []
    cavity_mask = None
    if cavity is not None or cavity_segment is not None:
        if cavity is None:
            if isinstance(post, Structure):
                raise VCPPError("give the cavity as a structure too when the post-op scan is given in memory")
            cavity = post
        st = cavity if isinstance(cavity, Structure) else read_structure(cavity, cavity_segment)
        cavity_mask = structure_on(residual.grid, st, post_to_pre_ras) & ~residual.grid.mask
        notes.append(f"the margin is kept from brain around the residual and the cavity the new scan shows "
                     f"({cavity_mask.sum() * residual.grid.voxel_volume_mm3 / 1000:.2f} ml)")
    elif original is not None:
        cavity_mask = original.mask & ~residual.grid.mask
        notes.append(f"the margin is kept from brain around the residual and the cavity derived as the original "
                     f"hematoma minus the residual ({cavity_mask.sum() * residual.grid.voxel_volume_mm3 / 1000:.2f} ml; "
                     "this assumes the brain has not moved in: give the scan's cavity segment when it has)")
    else:
        notes.append("no cavity is known (no cavity segment, the original file is gone): the margin is kept from "
                     "the residual's own wall")
    not_brain = None if cavity_mask is None else residual.grid.with_mask(residual.grid.mask | cavity_mask)
    if body == "original+residual":
        if cavity_mask is not None and (cavity is not None or cavity_segment is not None):
            body_grid = not_brain  # what the new scan shows is not brain: the tube may be there
        elif original is None:
            notes.append("the original hematoma file is not available: the tube is kept inside the residual")
        else:
            body_grid = residual.grid.with_mask(residual.grid.mask | original.mask)
    res_ml = residual.grid.volume_ml
    if residual.grid.voxels == 0:
        return ReplanResult("nothing-left", "nothing left to plan: the post-operative segmentation is empty", 0.0,
                            start_q=q0.tolist())
    # the original plan's frame, tube, margin, planner and structures to avoid, from where the robot is
    original_request = plan.inputs("re-planning")
    obstacles = []
    if original_request.avoid or original_request.avoid_files:
        if original_request.avoid and not Path(original_request.input).exists():
            raise VCPPError(f"the plan avoids {', '.join(original_request.avoid)} of {original_request.input}, which is "
                            "not there any more: re-planning must keep them; restore the file")
        obstacles = load_obstacles(original_request)
    # the re-plan's inputs say what it planned: the post-op scan's segment, every piece of it
    request = replace(original_request, input=str(residual.source.get("file", "")), segment=segment, label=label,
                      component="all", robot=robot, avoid=[], avoid_files=[])
    request = request.with_params(start_q=tuple(q0), start_ras=None)
    try:
        prep = prepare(request, hematoma=residual, body_grid=body_grid, obstacles=obstacles, not_brain=not_brain)
    except NothingLeftError:
        return ReplanResult("nothing-left", f"nothing left to plan: no voxel of the {res_ml:.2f} ml residual lies "
                                f"{request.margin_mm:g} mm from brain tissue", res_ml, start_q=q0.tolist())
    result = plan_prepared(request, prep)
    m0, m1 = plan.metrics, result.metrics
    changes = {
        "residual_ml": res_ml,
        "original_hematoma_ml": m0.get("total_ml", m0.get("hematoma_ml")),
        "reachable_fraction_of_residual": m1["reachable_fraction"],
        "coverage_of_residual": m1["coverage"],
        "swept_coverage_of_residual": m1["swept_coverage"],
        "original_waypoints": len(plan),
        "new_waypoints": m1["waypoints"],
        "original_dist_r3_mm": m0.get("dist_r3"),
        "new_dist_r3_mm": m1["dist_r3"],
        "new_dist_q": m1["dist_q"],
        "new_est_time_s": m1["est_time_s"],
    }
    out = ReplanResult("planned", f"re-planned {m1['visits']} voxels of the {res_ml:.2f} ml residual", res_ml, result,
                       q0.tolist(), changes)
    result.plan.notes.extend(notes)
    result.warnings.extend(notes)
    shrunk = prep.workspace.tips.voxels
    if survey_tubes and shrunk and prep.reach.reachable_voxels / shrunk < TUBE_SWITCH_BELOW:
        out.other_tubes = tube_survey(request, residual, body_grid=body_grid, obstacles=obstacles, not_brain=not_brain)
        best = out.other_tubes[0]
        out.message += f"; the current tube reaches only {100 * prep.reach.reachable_voxels / shrunk:.0f} % of the residual's safe volume"
        if best["reachable_voxels"] > prep.reach.reachable_voxels:
            out.message += f": a second tube, {best['tube']}, would reach {best['reachable_voxels']} voxels"
        else:
            out.message += ": no other tube of the set reaches more from this entry"
    return out
