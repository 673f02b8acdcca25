"""The paper's metrics (Section IV-C) and the clinical measures, the same code for every planner.

* ``coverage``: visited voxels / all hematoma voxels (the paper's fcov of the
  plan); ``coverage_shrunk``: visited / margin-shrunk voxels.
* ``dist_q``: Eq. (11), the sum of ``|q_{i+1} - q_i|`` (Euclidean norm of
  (dbeta1 mm, dbeta2 mm, dalpha rad), alpha wrapped when free); ``cost_sum``:
  the sum of the weighted cost of Eq. (10).
* ``dist_r3``: the tip's path length (mm) under synchronous point-to-point
  motion, through forward kinematics, as a sum of chords no longer than
  ``TIP_STEP_MM`` (converged to well under 0.1 %; see the tests).
* ``est_time_s`` (and ``est_time_min``): the execution model, the same for every planner:
  each synchronous move at the actuator velocity limits (the slowest joint sets the pace)
  plus a dwell of ``dwell_s`` (default 1 s) at every visited waypoint (vias: none).
* ``swept_coverage_in_margin``: the part of ``swept_coverage`` swept while the tip keeps the
  safety margin; ``tip_path_outside_margin_fraction``: the share of the tip path closer to the
  wall than the margin (moves between voxels, retractions through vias).
* Outcome measures: ``removed_ml`` / ``removed_fraction`` (the swept volume), ``residual_ml``,
  ``margin_loss_ml`` (hematoma minus the margin-shrunk volume), ``meets_residual_15ml``
  (MISTIE III's end-of-treatment target) and ``meets_reduction_70pct`` (its surgical-performance
  analysis).
* ``swept_coverage``: hematoma voxels within ``aspiration_radius`` mm of the
  sampled tip path; ``predicted_residual_ml``: what that leaves, flagged
  against the clinical target of at most 15 ml (MISTIE III, ENRICH).
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from .. import defaults
from ..robot.entry import transform_points
from .planner import Plan
from .suction import SuctionGrid
from ..robot.checks import path_length
from .workspace import Reachability, Workspace, motion_instants

#: Bound on the tip displacement between samples of the tip path (mm); chords this short
#: underestimate arcs of the 17 mm tube by < 1e-5 (a test checks convergence).
TIP_STEP_MM = 0.2
#: Clinical residual target (ml): MISTIE III and ENRICH aimed at <= 15 ml left.
RESIDUAL_TARGET_ML = defaults.RESIDUAL_TARGET_ML


def tip_path(ws: Workspace, q: np.ndarray, step: float) -> np.ndarray:
    """Robot-frame tip samples along every synchronous move of ``q``, at most ``step`` mm apart."""
    return tip_path_points(ws.robot, q, step)


def tip_path_points(robot, q: np.ndarray, step: float) -> np.ndarray:
    """Robot-frame tip samples along every synchronous move of ``q`` (``Robot``), at most ``step`` mm apart."""
    q = np.atleast_2d(q)
    if len(q) < 2:
        return robot.fk(q)
    qa, qb = q[:-1], q[1:]
    qs, _ = robot.sample_moves(qa, qb, np.maximum(motion_instants(robot, qa, qb, step), 2))
    return robot.fk(qs)


def tip_path_length(ws: Workspace, q: np.ndarray, step: float = TIP_STEP_MM) -> float:
    """distR3: the tip's path length (mm) under synchronous point-to-point motion, chords at most ``step``."""
    q = np.ascontiguousarray(np.atleast_2d(q), dtype=float)
    if len(q) < 2:
        return 0.0
    r = ws.robot
    qa, qb = np.ascontiguousarray(q[:-1]), np.ascontiguousarray(q[1:])
    counts = np.maximum(motion_instants(r, qa, qb, step), 2)
    dalpha = np.ascontiguousarray(r.angle_difference(qa[:, 2], qb[:, 2]))
    return float(path_length(qa, qb, dalpha, counts, r.Ls1, r.Ls2, r.Lc, r.kappa))


def swept_mask(ws: Workspace, tip_ras: np.ndarray, radius_mm: float) -> np.ndarray:
    """Hematoma voxels whose centre lies within ``radius_mm`` of a sampled tip position."""
    return within_radius(ws.hematoma, tip_ras, radius_mm)


def swept_by_plan(ws: Workspace, q: np.ndarray, radius_mm: float) -> np.ndarray:
    """Hematoma voxels within ``radius_mm`` of the tip path of configurations ``q`` (sampled at half a voxel)."""
    if not len(q):
        return np.zeros(ws.hematoma.shape, bool)
    pts = tip_path(ws, q, ws.hematoma.voxel_size / 2)
    return swept_mask(ws, transform_points(ws.robot_to_ras, pts), radius_mm)


def cleared_ml(grid, tip_ras: np.ndarray, radius_mm: float) -> float:
    """Volume (ml) of ``grid``'s mask within ``radius_mm`` of the RAS points: what suction at those
    tips clears (the score of a trajectory, the predicted removal of ``vcpp info``)."""
    if not len(tip_ras):
        return 0.0
    return float(within_radius(grid, tip_ras, radius_mm).sum() * grid.voxel_volume_mm3 / 1000)


def residual_pieces_ml(hematoma, removed: np.ndarray, n: int = 3) -> list[float]:
    """The ``n`` largest connected pieces (ml) of what is left of the hematoma after ``removed``."""
    left = hematoma.mask & ~removed
    if not left.any():
        return []
    lab, k = ndimage.label(left, structure=np.ones((3, 3, 3), bool))
    sizes = np.sort(np.bincount(lab.ravel())[1:])[::-1][:n]
    return [float(v * hematoma.voxel_volume_mm3 / 1000) for v in sizes]


def outcome(hematoma_ml: float, removed_ml: float, shrunk_ml: float) -> dict:
    """The outcome measures of a predicted removal: removed and residual volume, the volume lost to
    the margin, and the two thresholds of the trials (MISTIE III: residual <= 15 ml; its
    surgical-performance analysis: >= 70 % reduction)."""
    frac = removed_ml / hematoma_ml if hematoma_ml else 0.0
    residual = hematoma_ml - removed_ml
    return {"hematoma_ml": hematoma_ml, "removed_ml": removed_ml, "removed_fraction": frac, "residual_ml": residual,
            "margin_loss_ml": hematoma_ml - shrunk_ml, "meets_residual_15ml": bool(residual <= RESIDUAL_TARGET_ML),
            "meets_reduction_70pct": bool(frac >= defaults.REDUCTION_TARGET)}


def sweep_split(ws: Workspace, q: np.ndarray, radius_mm: float) -> tuple[np.ndarray, np.ndarray, float]:
    """What the tip path of ``q`` sweeps: all of it, the part swept while the tip keeps the safety
    margin (its nearest voxel in the margin-shrunk volume), and the share of the path's samples
    (half a voxel apart) where the tip is closer to the wall than the margin."""
    if not len(q):
        empty = np.zeros(ws.hematoma.shape, bool)
        return empty, empty, 0.0
    pts = transform_points(ws.robot_to_ras, tip_path(ws, q, ws.hematoma.voxel_size / 2))
    ijk = np.rint(ws.tips.ras_to_ijk_points(pts)).astype(np.int64)
    ok = np.all((ijk >= 0) & (ijk < np.array(ws.tips.shape)), axis=1)
    inside = np.zeros(len(pts), bool)
    inside[ok] = ws.tips.mask[tuple(ijk[ok].T)]
    return (swept_mask(ws, pts, radius_mm), swept_mask(ws, pts[inside], radius_mm),
            float(1.0 - inside.mean()) if len(pts) else 0.0)


def swept_until(ws: Workspace, q: np.ndarray, radius_mm: float) -> np.ndarray:
    """Per waypoint ``i``: the share of the hematoma's voxels swept by the tip path from the first
    waypoint to waypoint ``i`` (the same rule as ``swept_coverage``: voxels within ``radius_mm`` of the
    tip sampled at half a voxel, at its nearest voxel centre); the last value is the plan's
    ``swept_coverage``. What an execution's progress reports as it reaches each waypoint."""
    grid = ws.hematoma
    n = len(q)
    if n == 0 or not grid.voxels:
        return np.zeros(n)
    q = np.atleast_2d(q)
    robot = ws.robot
    if n == 1:
        samples, owner = robot.fk(q), np.zeros(1, np.int64)
    else:
        counts = np.maximum(motion_instants(robot, q[:-1], q[1:], grid.voxel_size / 2), 2)
        qs, starts = robot.sample_moves(q[:-1], q[1:], counts)
        samples = robot.fk(qs)
        move = np.repeat(np.arange(n - 1), counts)
        owner = move + (np.arange(len(qs)) != starts[move])  # a move's samples count once its end is reached
    ball = SuctionGrid(grid, radius_mm)
    ijk = ball.nearest(transform_points(ws.robot_to_ras, samples))
    ok = np.all((ijk >= 0) & (ijk < ball.shape), axis=1)
    flat, first = np.unique(ball.flat(ijk[ok]), return_index=True)  # each sample voxel at the first waypoint reaching it
    owner = owner[ok][first]
    nb = (flat[:, None] + ball.dflat[None]).ravel()
    who = np.repeat(owner, len(ball.dflat))
    keep = ball.pmask[nb]
    first = np.full(ball.size, n, np.int64)
    np.minimum.at(first, nb[keep], who[keep])  # each hematoma voxel at the first waypoint sweeping it
    per_waypoint = np.bincount(first[first < n], minlength=n)
    return np.cumsum(per_waypoint) / grid.voxels


def within_radius(grid, tip_ras: np.ndarray, radius_mm: float) -> np.ndarray:
    """Voxels of ``grid``'s mask whose centre lies within ``radius_mm`` of one of the RAS points
    (each point taken at its nearest voxel centre)."""
    mark = np.zeros(grid.shape, dtype=bool)
    ijk = np.rint(grid.ras_to_ijk_points(tip_ras)).astype(np.int64)
    ok = np.all((ijk >= 0) & (ijk < np.array(grid.shape)), axis=1)
    mark[tuple(ijk[ok].T)] = True
    if not mark.any():
        return mark
    if radius_mm <= 0:
        return mark & grid.mask
    # distance from each voxel centre to the nearest marked voxel centre, computed only on the
    # box the radius can reach around the marked voxels (the same answer, a fraction of the work)
    pad = np.ceil(radius_mm / np.asarray(grid.spacing, float)).astype(int) + 1
    lo = np.maximum(ijk[ok].min(axis=0) - pad, 0)
    hi = np.minimum(ijk[ok].max(axis=0) + pad + 1, np.array(grid.shape))
    box = tuple(slice(a, b) for a, b in zip(lo, hi))
    dist = ndimage.distance_transform_edt(~mark[box], sampling=grid.spacing)
    out = np.zeros(grid.shape, dtype=bool)
    out[box] = (dist <= radius_mm) & grid.mask[box]
    return out


def compute_metrics(ws: Workspace, reach: Reachability, plan: Plan, aspiration_radius: float = 2.0,
                    dwell_s: float = defaults.DWELL_S) -> dict:
    """All metrics of a plan (see the module docstring). Pure function of its inputs."""
    q = plan.q
    robot = ws.robot
    visits = np.nonzero(plan.visit_mask)[0] if len(plan) else []
    visited_voxels = np.unique(np.ravel_multi_index(plan.voxel[visits].T, ws.hematoma.shape)) if len(visits) else []
    n_h = ws.hematoma.voxels
    n_t = ws.tips.voxels
    if len(q) >= 2:
        dist_q = float(robot.joint_distance(q[:-1], q[1:]).sum())
        cost_sum = float(robot.cost(q[:-1], q[1:], plan.params.weights).sum())
        est_time = float(robot.move_time(q[:-1], q[1:]).sum()) + dwell_s * len(visits)
    else:
        dist_q = cost_sum = est_time = 0.0
    dist_r3 = tip_path_length(ws, q) if len(q) else 0.0
    swept, in_margin_swept, outside = sweep_split(ws, q, aspiration_radius)
    swept_ml = float(swept.sum() * ws.hematoma.voxel_volume_mm3 / 1000)
    result = outcome(ws.hematoma.volume_ml, swept_ml, ws.tips.volume_ml)
    residual = result["residual_ml"]
    return {
        "coverage": len(visited_voxels) / n_h if n_h else 0.0,
        "coverage_shrunk": len(visited_voxels) / n_t if n_t else 0.0,
        "reachable_fraction": reach.fraction,
        "reachable_voxels": reach.reachable_voxels,
        "unreachable": reach.counts(),
        "voxels": n_h,
        "shrunk_voxels": n_t,
        "visits": len(visits),
        "via_points": int(sum(k == "via" for k in plan.kind)),
        "waypoints": len(q),
        "dist_q": dist_q,
        "cost_sum": cost_sum,
        "dist_r3": dist_r3,
        "est_time_s": est_time,
        "est_time_min": est_time / 60.0,
        "dwell_s": float(dwell_s),
        "aspiration_radius_mm": float(aspiration_radius),
        "swept_coverage": float(swept.sum() / n_h) if n_h else 0.0,
        "swept_coverage_in_margin": float(in_margin_swept.sum() / n_h) if n_h else 0.0,
        "tip_path_outside_margin_fraction": outside,
        "predicted_residual_ml": float(residual),
        **result,  # removed_ml, removed_fraction, residual_ml, margin_loss_ml, the two trial thresholds
        "largest_residual_pieces_ml": residual_pieces_ml(ws.hematoma, swept),
        "residual_target_ml": RESIDUAL_TARGET_ML,
        "residual_within_target": result["meets_residual_15ml"],
        "shrunk_ml": ws.tips.volume_ml,
    }
