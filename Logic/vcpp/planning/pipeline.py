"""The whole planning run, from an input file to a plan with its metrics and timing.

``read -> grid (resample + margin) -> reachability -> tour -> metrics``; each
step is timed, imports and file writing excluded, so ``planning_time_s`` is
what a user waits for between giving the input and having the plan.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, replace

import numpy as np

from .. import defaults
from ..errors import VCPPError
from ..plan.document import PlannerParams, PlanRequest
from ..robot.entry import EntryFrame
from ..volume.grid import VoxelGrid
from ..volume.io import LoadedVolume, load_hematoma
from ..volume.margin import MarginResult, apply_margin
from .metrics import compute_metrics, suction_of_moves, swept_until
from .planner import Plan, plan
from .workspace import (
    Obstacle,
    Reachability,
    Workspace,
    build_workspace,
    compute_reachability,
)


@dataclass
class Prepared:
    """The inputs of a planner: grids, margin, workspace and reachability, with their timing."""

    loaded: LoadedVolume
    margin: MarginResult
    workspace: Workspace
    reach: Reachability
    timing: dict


@dataclass
class PlanResult:
    request: PlanRequest
    prepared: Prepared
    plan: Plan
    metrics: dict
    timing: dict
    warnings: list[str]
    swept_until: np.ndarray | None = None  # per waypoint: the share of the hematoma swept up to it
    suction: np.ndarray | None = None  # per waypoint: suction on during the move into it


def load_obstacles(request: PlanRequest) -> list[Obstacle]:
    """Structures to avoid: other segments of the input file, and other labelmap files."""
    out = []
    for name in request.avoid:
        if name == request.segment:
            raise VCPPError(f"'{name}' is the hematoma itself and cannot also be avoided")
        lv = load_hematoma(request.input, segment=name, voxel_size=request.voxel_size, component="all")
        out.append(Obstacle(name, lv.grid, request.clearance_mm))
    for path in request.avoid_files:
        lv = load_hematoma(path, voxel_size=request.voxel_size, component="all")
        out.append(Obstacle(str(lv.source.get("segment") or path), lv.grid, request.clearance_mm))
    return out


def margin_from_region(hematoma: VoxelGrid, not_brain: VoxelGrid, margin_mm: float, method: str) -> MarginResult:
    """Tip targets: the hematoma's voxels at least ``margin_mm`` inside ``not_brain`` (the region that
    is not brain tissue, on the same grid), so the margin is kept from brain, not from a cavity."""
    shrunk = apply_margin(not_brain, margin_mm, method)
    grid = hematoma.with_mask(hematoma.mask & shrunk.grid.mask)
    if grid.voxels == 0:
        from ..errors import NothingLeftError

        raise NothingLeftError(f"no voxel of the {hematoma.volume_ml:.2f} ml residual lies {margin_mm:g} mm from brain "
                               "tissue: nothing is left inside the margin")
    return MarginResult(grid, float(margin_mm), method, hematoma.volume_ml, grid.volume_ml,
                        grid.component_volumes_ml(), list(shrunk.warnings))


def prepare(request: PlanRequest, hematoma: LoadedVolume | None = None, body_grid: VoxelGrid | None = None,
            obstacles: list[Obstacle] | None = None, not_brain: VoxelGrid | None = None) -> Prepared:
    """Read (unless ``hematoma`` is given), resample, apply the margin, and compute reachability.

    ``body_grid`` overrides the volume the tube body must stay in (re-planning passes the
    original hematoma together with the residual); ``obstacles`` replace the request's structures
    to avoid (re-planning passes the original plan's); ``not_brain`` (same grid) is the region the
    margin is measured from, when it is more than the hematoma (the residual with the cavity)."""
    t0 = time.perf_counter()
    loaded = hematoma or load_hematoma(request.input, request.segment, request.label, request.voxel_size,
                                       request.component)
    obstacles = load_obstacles(request) if obstacles is None else list(obstacles)
    t1 = time.perf_counter()
    if not_brain is None:
        margin = apply_margin(loaded.grid, request.margin_mm, request.margin_method)
    else:
        margin = margin_from_region(loaded.grid, not_brain, request.margin_mm, request.margin_method)
    t2 = time.perf_counter()
    frame = EntryFrame.from_points(request.entry_ras, request.target_ras, request.standoff)
    ws = build_workspace(loaded.grid, margin, request.robot, frame, request.body, obstacles, body_grid=body_grid)
    reach = compute_reachability(ws)
    t3 = time.perf_counter()
    timing = {"read_s": t1 - t0, "grid_s": t2 - t1, "reachability_s": t3 - t2}
    return Prepared(loaded, margin, ws, reach, timing)


def plan_prepared(request: PlanRequest, prep: Prepared, params: PlannerParams | None = None) -> PlanResult:
    """Run one planner on prepared inputs and measure it."""
    params = params or request.params
    t0 = time.perf_counter()
    p = plan(prep.workspace, prep.reach, params, request.aspiration_radius_mm)
    t1 = time.perf_counter()
    suction = suction_of_moves(prep.workspace, p.q, p.kind)
    metrics = compute_metrics(prep.workspace, prep.reach, p, request.aspiration_radius_mm, request.dwell_s,
                              clot=prep.loaded.clot, suction=suction)
    metrics["margin_mm"] = float(prep.margin.margin_mm)  # what the figures assume, beside them
    swept = swept_until(prep.workspace, p.q, request.aspiration_radius_mm, suction)
    t2 = time.perf_counter()
    timing = dict(prep.timing, tour_s=t1 - t0, metrics_s=t2 - t1)
    metrics["planning_time_s"] = sum(timing.values())
    warnings = list(prep.loaded.warnings) + list(prep.margin.warnings) + list(prep.workspace.axis_warnings)
    p.notes[:0] = list(prep.workspace.axis_notes) + list(prep.workspace.axis_warnings)
    req = request if params is request.params else _with_params(request, params)
    return PlanResult(req, prep, p, metrics, timing, warnings, swept, suction)


def _with_params(request: PlanRequest, params: PlannerParams) -> PlanRequest:
    return replace(request, params=params)


def run_plan(request: PlanRequest) -> PlanResult:
    """The whole run: read, grid, margin, reachability, plan, metrics."""
    return plan_prepared(request, prepare(request))


def visited_mask(result: PlanResult) -> np.ndarray:
    """Tip-volume voxels the plan visits, on the hematoma grid."""
    ws = result.prepared.workspace
    m = np.zeros(ws.hematoma.shape, dtype=bool)
    v = result.plan.voxel[result.plan.visit_mask]
    if len(v):
        m[tuple(v.T)] = True
    return m


def warm_up() -> None:
    """Load (or compile, on a fresh install) every compiled kernel on tiny inputs, so that a
    plan's ``planning_time_s`` never includes compilation; the caller times this separately."""
    from ..robot.checks import configs_inside, moves_inside, path_length
    from .tour import greedy_order

    q = np.array([[-53.4, 0.0, 0.0], [-52.4, 0.0, 0.1]])
    M = np.eye(4)
    mask = np.ones((2, 2, 2), dtype=np.bool_)
    configs_inside(q, 160.0, 160.0, 53.4, 1 / 17, M, mask, 3, 0.5, 10.0)
    moves_inside(q[:1], q[1:], np.array([0.1]), np.array([3]), 160.0, 160.0, 53.4, 1 / 17, M, mask, 3, 0.5, 10.0)
    path_length(q[:1], q[1:], np.array([0.1]), np.array([3]), 160.0, 160.0, 53.4, 1 / 17)
    greedy_order(q, np.zeros(2), np.ones(2, bool), np.zeros(2, int), np.arange(2), 0, defaults.WEIGHTS, True)
    from .two_opt import _kicked_two_opt, _pairs_s, _two_opt

    _two_opt(np.arange(1), np.zeros(1, np.int64), np.array([[1], [0]]), np.zeros(1, np.bool_), q, np.zeros((2, 3)),
             np.zeros(2), np.zeros(2), np.zeros(2, np.bool_), np.arange(2), np.zeros(0, np.int64), 2.5, 0.15, True,
             15.0, 1, np.ones(1, np.bool_), False)
    _kicked_two_opt(np.arange(1), np.zeros(1, np.int64), np.array([[1], [0]]), np.zeros(1, np.bool_), q,
                    np.zeros((2, 3)), np.zeros(2), np.zeros(2), np.zeros(2, np.bool_), np.arange(2),
                    np.zeros(0, np.int64), 2.5, 0.15, True, 15.0, 1, 1, 1, 0)
    _pairs_s(q, np.zeros((2, 3)), np.zeros(2), np.zeros(2), np.zeros(2, np.bool_), np.arange(2), np.zeros(0, np.int64),
             2.5, 0.15, True, 15.0)
    from ..volume.grid import VoxelGrid, sample_masks_onto
    from .suction import SuctionGrid, swept_exact

    sample_masks_onto([mask], M, M, (2, 2, 2))
    from .metrics import _cube_inside

    _cube_inside(np.zeros((1, 3)), 0.1, mask)
    swept_exact(VoxelGrid(mask, M), np.zeros((1, 3)), 1.0, np.zeros(1, np.int64), 1)
    SuctionGrid(VoxelGrid(mask, M), 1.0).swept_by(np.zeros((1, 3)))
