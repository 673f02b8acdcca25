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
* Outcome measures, of the **whole clot** (every piece of the chosen segment or label, planned or
  not: what a surgeon judges): ``total_ml``, ``removed_ml`` / ``removed_fraction`` (the swept
  volume), ``residual_ml``, ``meets_residual_15ml`` (MISTIE III's end-of-treatment target) and
  ``meets_reduction_70pct`` (its surgical-performance analysis), the ``pieces`` table and what the
  pieces the plan does not work in hold (``left_out_ml``). The planned piece's own figures carry its
  name: ``planned_piece_ml``, ``planned_piece_residual_ml``, ... ``margin_loss_ml`` is the planned
  piece minus its margin-shrunk volume.
* ``swept_coverage``: planned-piece voxels whose centre lies within ``aspiration_radius`` mm of the
  tip path sampled at half a voxel (the exact distance from each sample).

Every measure's label, unit and meaning: :mod:`vcpp.measures`.
"""

from __future__ import annotations

import numpy as np
from scipy import ndimage

from .. import defaults
from ..jit import njit
from ..robot.entry import transform_points
from ..volume.grid import SPECK_ML, VoxelGrid
from .planner import Plan
from .suction import swept_exact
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
    return robot_move_samples(robot, np.eye(4), q, step)[0]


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


def outcome(total_ml: float, removed_ml: float) -> dict:
    """The outcome measures of a predicted removal from the whole clot (every piece): removed and
    residual volume, and the two thresholds of the trials (MISTIE III: residual <= 15 ml; its
    surgical-performance analysis: >= 70 % reduction)."""
    frac = removed_ml / total_ml if total_ml else 0.0
    residual = total_ml - removed_ml
    return {"total_ml": total_ml, "removed_ml": removed_ml, "removed_fraction": frac, "residual_ml": residual,
            "meets_residual_15ml": bool(residual <= RESIDUAL_TARGET_ML),
            "meets_reduction_70pct": bool(frac >= defaults.REDUCTION_TARGET)}


def clot_outcome(clot: VoxelGrid, planned: np.ndarray, swept: np.ndarray) -> dict:
    """:func:`outcome` of the whole clot ``clot`` (every piece) when ``swept`` (a mask on its grid) is
    removed, with a table of its pieces: ``pieces`` (largest first; those under ``SPECK_ML`` folded
    into one ``specks`` row): volume, whether the plan works in it (it touches ``planned``, the
    planned piece's mask), and what is left of it; ``left_out_ml``: what the pieces the plan does not
    work in hold; ``left_out_pieces`` how many they are."""
    v = clot.voxel_volume_mm3 / 1000.0
    swept = swept & clot.mask
    out = outcome(clot.volume_ml, float(np.count_nonzero(swept) * v))
    lab, n = ndimage.label(clot.mask, structure=np.ones((3, 3, 3), bool))
    size = np.bincount(lab.ravel(), minlength=n + 1)[1:]
    left = np.bincount(lab[clot.mask & ~swept], minlength=n + 1)[1:]
    worked = np.bincount(lab[planned & clot.mask], minlength=n + 1)[1:] > 0
    rows, specks = [], {"piece": "specks", "count": 0, "ml": 0.0, "planned": False, "residual_ml": 0.0}
    for rank, k in enumerate(np.argsort(-size, kind="stable")):
        ml, res = float(size[k] * v), float(left[k] * v)
        if ml >= SPECK_ML or worked[k]:
            rows.append({"piece": rank + 1, "ml": ml, "planned": bool(worked[k]), "residual_ml": res})
        else:
            specks["count"] += 1
            specks["ml"] += ml
            specks["residual_ml"] += res
    if specks["count"]:
        rows.append(specks)
    out.update(pieces=rows, left_out_pieces=int(np.count_nonzero(~worked)),
               left_out_ml=float(size[~worked].sum() * v))
    return out


def planned_piece_outcome(piece: VoxelGrid, swept: np.ndarray, shrunk_ml: float) -> dict:
    """The planned piece's own figures, under names that say so (the whole clot's are :func:`clot_outcome`)."""
    removed = float(np.count_nonzero(swept & piece.mask) * piece.voxel_volume_mm3 / 1000.0)
    ml = piece.volume_ml
    return {"planned_piece_ml": ml, "planned_piece_removed_ml": removed,
            "planned_piece_residual_ml": ml - removed, "planned_piece_removed_fraction": removed / ml if ml else 0.0,
            "shrunk_ml": shrunk_ml, "margin_loss_ml": ml - shrunk_ml}


def move_samples(ws: Workspace, q: np.ndarray, step: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RAS tip samples of every synchronous move of ``q`` (at most ``step`` mm apart), the waypoint each
    belongs to and the waypoint each move leads into (see :func:`robot_move_samples`)."""
    return robot_move_samples(ws.robot, ws.robot_to_ras, q, step)


def robot_move_samples(robot, robot_to_ras: np.ndarray, q: np.ndarray, step: float
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """RAS tip samples of every synchronous move of ``q`` (at most ``step`` mm apart); per sample the
    waypoint it belongs to in time (a move's samples to the waypoint it moves into, its first sample,
    the start of the move, to the waypoint it leaves) and the waypoint its move leads into (whose
    ``suction`` flag says whether it aspirates). One waypoint: one sample, of no move (index 0)."""
    q = np.atleast_2d(q)
    n = len(q)
    if n < 2:
        z = np.zeros(len(q), np.int64)
        return transform_points(robot_to_ras, robot.fk(q)), z, z
    counts = np.maximum(motion_instants(robot, q[:-1], q[1:], step), 2)
    qs, starts = robot.sample_moves(q[:-1], q[1:], counts)
    move = np.repeat(np.arange(n - 1), counts)
    owner = move + (np.arange(len(qs)) != starts[move])
    return transform_points(robot_to_ras, robot.fk(qs)), owner, move + 1


def _inside_margin(ws: Workspace, pts: np.ndarray) -> np.ndarray:
    """Whether each RAS point's nearest voxel is in the margin-shrunk volume."""
    return _inside_margin_ijk(ws, ws.tips.ras_to_ijk_points(pts))


def _inside_margin_ijk(ws: Workspace, ijk_f: np.ndarray) -> np.ndarray:
    ijk = np.rint(ijk_f).astype(np.int64)
    ok = np.all((ijk >= 0) & (ijk < np.array(ws.tips.shape)), axis=1)
    inside = np.zeros(len(ijk), bool)
    inside[ok] = ws.tips.mask[tuple(ijk[ok].T)]
    return inside


def moves_keep_margin(ws: Workspace, qa: np.ndarray, qb: np.ndarray) -> np.ndarray:
    """Per synchronous move ``qa[i] -> qb[i]``: whether the tip stays inside the margin-shrunk volume
    all the way. Samples a quarter voxel apart, each checked with the cube of half their spacing around
    it (its eight corners' nearest voxels): every point of the continuous motion lies within that cube of
    a sample, so no excursion between samples goes unseen, whatever sampler looks at it."""
    qa, qb = np.atleast_2d(qa), np.atleast_2d(qb)
    if not len(qa):
        return np.zeros(0, bool)
    robot = ws.robot
    counts = np.maximum(motion_instants(robot, qa, qb, ws.hematoma.voxel_size / 4), 2)
    qs, starts = robot.sample_moves(qa, qb, counts)
    return np.logical_and.reduceat(tips_keep_margin(ws, qs), starts)


def tips_keep_margin(ws: Workspace, q: np.ndarray) -> np.ndarray:
    """Per configuration: whether its tip is inside the margin-shrunk volume by the suction rule's cube
    (half a quarter voxel about it, every corner's nearest voxel in the volume; :func:`moves_keep_margin`)."""
    ijk = ws.tips.ras_to_ijk_points(transform_points(ws.robot_to_ras, ws.robot.fk(np.atleast_2d(q))))
    return _cube_inside(np.ascontiguousarray(ijk), 0.5 * (ws.hematoma.voxel_size / 4) / ws.tips.voxel_size, ws.tips.mask)


@njit(cache=True)
def _cube_inside(ijk, h, mask):  # pragma: no cover - compiled
    """Per point (continuous voxel indices): whether the nearest voxel of each corner of the cube of
    half-width ``h`` around it lies in ``mask``."""
    n0, n1, n2 = mask.shape
    out = np.ones(ijk.shape[0], np.bool_)
    for a in range(ijk.shape[0]):
        for dx in (-h, h):
            i = int(np.rint(ijk[a, 0] + dx))
            for dy in (-h, h):
                j = int(np.rint(ijk[a, 1] + dy))
                for dz in (-h, h):
                    k = int(np.rint(ijk[a, 2] + dz))
                    if i < 0 or j < 0 or k < 0 or i >= n0 or j >= n1 or k >= n2 or not mask[i, j, k]:
                        out[a] = False
                        break
                if not out[a]:
                    break
            if not out[a]:
                break
    return out


def suction_of_moves(ws: Workspace, q: np.ndarray, kind: list[str] | None = None) -> np.ndarray:
    """Per waypoint: whether suction is on during the move into it. On when the move keeps the tip
    inside the margin-shrunk volume all the way (:func:`moves_keep_margin`) and is no move into a
    sheathed via; off for the first waypoint (no move into it) and for relocations that leave the
    margin: a real suction system aspirates only where the plan lets it."""
    q = np.atleast_2d(q)
    on = np.zeros(len(q), bool)
    if len(q) < 2:
        return on
    on[1:] = moves_keep_margin(ws, q[:-1], q[1:])
    if kind is not None:
        on &= np.array([k != "via" for k in kind], bool)
    return on


def sweep_split(ws: Workspace, q: np.ndarray, radius_mm: float, clot: VoxelGrid | None = None,
                suction: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, float]:
    """What the tip path of ``q`` sweeps of ``clot`` (default the planned piece ``ws.hematoma``; the
    same lattice) with suction on (``suction``: per waypoint, during the move into it; default on
    throughout): all of it, the part swept while the tip keeps the safety margin (its nearest voxel in
    the margin-shrunk volume), and the share of the path's samples (half a voxel apart) where the tip
    is closer to the wall than the margin."""
    grid = ws.hematoma if clot is None else clot
    if not len(q):
        empty = np.zeros(grid.shape, bool)
        return empty, empty, 0.0
    pts, _, into = move_samples(ws, q, ws.hematoma.voxel_size / 2)
    inside = _inside_margin(ws, pts)
    on = np.ones(len(pts), bool) if suction is None else np.asarray(suction, bool)[into]
    return (swept_exact(grid, pts[on], radius_mm), swept_exact(grid, pts[on & inside], radius_mm),
            float(1.0 - inside.mean()) if len(pts) else 0.0)


def swept_until(ws: Workspace, q: np.ndarray, radius_mm: float, suction: np.ndarray | None = None) -> np.ndarray:
    """Per waypoint ``i``: the share of the hematoma's voxels swept by the tip path from the first
    waypoint to waypoint ``i`` with suction on (the same rule as ``swept_coverage``: voxels within
    ``radius_mm`` of the tip sampled at half a voxel); the last value is the plan's ``swept_coverage``.
    What an execution's progress reports as it reaches each waypoint."""
    grid = ws.hematoma
    n = len(q)
    if n == 0 or not grid.voxels:
        return np.zeros(n)
    pts, owner, into = move_samples(ws, np.atleast_2d(q), grid.voxel_size / 2)
    if suction is not None:  # a move sweeps, its start included, once it reaches its end
        on = np.asarray(suction, bool)[into]
        pts, owner = pts[on], into[on]
    first = swept_exact(grid, pts, radius_mm, owner, n).ravel()
    per_waypoint = np.bincount(first[first < n], minlength=n)
    return np.cumsum(per_waypoint) / grid.voxels


def within_radius(grid, tip_ras: np.ndarray, radius_mm: float) -> np.ndarray:
    """Voxels of ``grid``'s mask whose centre lies within ``radius_mm`` of one of the RAS points
    (the exact distance: :func:`.suction.swept_exact`)."""
    return swept_exact(grid, tip_ras, radius_mm)


def compute_metrics(ws: Workspace, reach: Reachability, plan: Plan, aspiration_radius: float = 2.0,
                    dwell_s: float = defaults.DWELL_S, clot: VoxelGrid | None = None,
                    suction: np.ndarray | None = None) -> dict:
    """All metrics of a plan (see the module docstring). ``clot``: the whole clot, every piece, on the
    planned piece's lattice (default: the planned piece is all of it); ``suction`` per waypoint (the move
    into it; default on throughout): only suction-on moves sweep. A planner that sweeps as it moves
    (``plan.dwell_at_visits`` False) has no dwell. Pure function of its inputs."""
    q = plan.q
    robot = ws.robot
    visits = np.nonzero(plan.visit_mask)[0] if len(plan) else []
    visited_voxels = np.unique(np.ravel_multi_index(plan.voxel[visits].T, ws.hematoma.shape)) if len(visits) else []
    n_h = ws.hematoma.voxels
    n_t = ws.tips.voxels
    if len(q) >= 2:
        dist_q = float(robot.joint_distance(q[:-1], q[1:]).sum())
        cost_sum = float(robot.cost(q[:-1], q[1:], plan.params.weights).sum())
        dwell_s = dwell_s if plan.dwell_at_visits else 0.0
        est_time = float(robot.move_time(q[:-1], q[1:]).sum()) + dwell_s * len(visits)
    else:
        dist_q = cost_sum = est_time = 0.0
    dist_r3 = tip_path_length(ws, q) if len(q) else 0.0
    clot = ws.hematoma if clot is None else clot
    swept_clot, in_margin_clot, outside = sweep_split(ws, q, aspiration_radius, clot, suction)
    swept, in_margin_swept = swept_clot & ws.hematoma.mask, in_margin_clot & ws.hematoma.mask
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
        "dwell_s": float(dwell_s if plan.dwell_at_visits else 0.0),
        "suction_off_moves": int(len(q) - 1 - np.count_nonzero(suction[1:])) if suction is not None and len(q) > 1 else 0,
        "aspiration_radius_mm": float(aspiration_radius),
        "swept_coverage": float(swept.sum() / n_h) if n_h else 0.0,
        "swept_coverage_in_margin": float(in_margin_swept.sum() / n_h) if n_h else 0.0,
        "tip_path_outside_margin_fraction": outside,
        **clot_outcome(clot, ws.hematoma.mask, swept_clot),  # the whole clot: total, removed, residual, meets, pieces
        **planned_piece_outcome(ws.hematoma, swept, ws.tips.volume_ml),
        "largest_residual_pieces_ml": residual_pieces_ml(clot, swept_clot),
        **time_bound(float(np.count_nonzero(swept_clot)) * clot.voxel_volume_mm3, aspiration_radius, robot.v_beta,
                     est_time),
    }


def time_bound(swept_mm3: float, radius_mm: float, tip_speed_mm_s: float, est_time_s: float) -> dict:
    """The fastest a tip moving at ``tip_speed_mm_s`` sweeps ``swept_mm3``: a ball of ``radius_mm`` sweeps
    pi r^2 v mm^3 a second at most (``sweep_bound_s``); ``time_over_bound`` = estimated / bound. The robot's
    tip can move faster than one tube's limit (turning the inner tube, or the tubes sliding against each
    other), so a plan may come under 1: the bound is a yardstick at the paper's tip speed, not a floor."""
    rate = np.pi * radius_mm ** 2 * tip_speed_mm_s
    if rate <= 0 or swept_mm3 <= 0:  # nothing swept: no bound to hold a time against
        return {"sweep_bound_s": 0.0, "time_over_bound": None, "tip_speed_mm_s": float(tip_speed_mm_s)}
    bound = swept_mm3 / rate
    return {"sweep_bound_s": float(bound), "time_over_bound": float(est_time_s / bound),
            "tip_speed_mm_s": float(tip_speed_mm_s)}
