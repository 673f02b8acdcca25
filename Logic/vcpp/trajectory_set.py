"""Plans of several trajectories: where one trajectory of the robot leaves too much of the clot.

One trajectory reaches only what its tube can reach from one entry (9-43 % of the planning volume
on clinical cases); surgeons treat large clots with re-angled passes or several catheters. This
module chooses up to ``K`` trajectories greedily, each for what it **adds** to what the earlier ones
sweep of the whole clot (every piece eligible), and plans each on what the earlier ones leave:

* **Candidates.** Re-angled passes through a burr hole already used (directions within ``cone_deg``
  of the hole's first direction, the hole fixed), and, while fewer than ``burr_holes`` holes are
  used, new holes (entries at the reference entry's distance from the target, in directions within
  ``cone_deg`` of the reference direction). A candidate's score is what suction at every voxel
  centre its tip can reach clears of the whole clot (the trajectory search's score), as a voxel set.
* **Re-angling first.** A second burr hole costs surgical time and tract bleeding (39.5 vs 61.4 min,
  tract haemorrhage 8.6 vs 27.3 % in one series): a new hole is taken only when it adds at least
  ``NEW_HOLE_FACTOR`` times what the best re-angled pass adds (and at least ``MIN_ADD_ML``).
* **Plans.** Trajectory ``k`` is planned (any registered planner) on the clot minus what trajectories
  ``1..k-1`` sweep, the tube allowed in the whole original clot (the evacuated part is cavity) and the
  margin kept from brain, as re-planning after a new CT does. The set's whole-clot figures are the union
  of the plans' sweeps over the original clot; ``by_count`` says what the first ``k`` leave.

The set is a document of its own (``plan_set.json``, :mod:`vcpp.plan.plan_set`) listing ordinary
``plan.json`` files, one folder each, that ``vcpp execute`` runs one after the other.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .errors import NothingLeftError, VCPPError
from .plan.document import PlanRequest
from .plan.plan_set import PlanSet, SetTrajectory

#: A new burr hole must add at least this many times what the best re-angled pass adds.
NEW_HOLE_FACTOR = 2.0
#: A trajectory that adds less than this (ml) of the whole clot is not worth another pass.
MIN_ADD_ML = 0.5


@dataclass
class Candidate:
    """One candidate trajectory: entry and target (RAS mm), its burr hole (index into the holes used
    so far, or -1 for a new one), and what its reachable suction balls clear (flat voxel indices)."""

    entry_ras: np.ndarray
    target_ras: np.ndarray
    hole: int
    cleared: np.ndarray = field(default_factory=lambda: np.zeros(0, np.int64))
    status: str = "ok"


def _reachable_clearing(request: PlanRequest, clot, margin, obstacles, entry, target) -> np.ndarray:
    """Flat indices of the clot's voxels suction clears at every voxel centre the tip reaches."""
    from .planning.metrics import within_radius
    from .trajectory import reachable_tips

    _, tips = reachable_tips(request, clot, margin, request.robot, entry, target, obstacles)
    if not len(tips):
        return np.zeros(0, np.int64)
    return np.flatnonzero(within_radius(clot, tips, request.aspiration_radius_mm))


def _directions_through(hole: np.ndarray, axis_target: np.ndarray, cone_deg: float, n: int) -> list[tuple]:
    """Re-angled passes through ``hole``: targets at the same depth in directions within the cone."""
    from .trajectory import cone_directions

    axis = axis_target - hole
    depth = float(np.linalg.norm(axis))
    return [(hole, hole + d * depth) for d in cone_directions(axis / depth, cone_deg, n)]


def _new_holes(entry: np.ndarray, target: np.ndarray, cone_deg: float, n: int) -> list[tuple]:
    """New burr holes: entries at the reference entry's distance from the target, within the cone."""
    from .trajectory import cone_directions

    axis = target - entry
    dist = float(np.linalg.norm(axis))
    return [(target - d * dist, target) for d in cone_directions(axis / dist, cone_deg, n)[1:]]


def choose_trajectories(request: PlanRequest, clot, trajectories: int, burr_holes: int = 1, cone_deg: float = 30.0,
                        candidates: int = 40, progress: Optional[Callable[[int, int, str], None]] = None,
                        gone: Optional[np.ndarray] = None) -> tuple[list[Candidate], dict]:
    """Up to ``trajectories`` trajectories chosen greedily (see the module docstring), through at most
    ``burr_holes`` holes; returns them in order and the margin and obstacles used. ``gone``: voxels of
    ``clot`` (a mask on its grid) that count as swept already (the evacuated cavity: not brain, so the
    margin is not kept from it, but nothing to gain there)."""
    from .planning.pipeline import load_obstacles
    from .volume.margin import apply_margin

    if int(trajectories) < 1:
        raise VCPPError(f"the number of trajectories must be at least 1, got {trajectories}")
    if int(burr_holes) < 1:
        raise VCPPError(f"the number of burr holes must be at least 1, got {burr_holes}")
    margin = apply_margin(clot, request.margin_mm, request.margin_method)
    obstacles = load_obstacles(request)
    entry0, target0 = np.asarray(request.entry_ras, float), np.asarray(request.target_ras, float)
    tell = progress or (lambda d, n, w: None)
    cache: dict[tuple, np.ndarray] = {}

    def clearing(entry, target) -> np.ndarray:
        key = tuple(np.round(np.concatenate([entry, target]), 6))
        if key not in cache:
            try:
                cache[key] = _reachable_clearing(request, clot, margin, obstacles, entry, target)
            except VCPPError:  # e.g. the straight part crosses a structure to avoid: not a candidate
                cache[key] = None
        return cache[key]

    holes = [entry0]
    hole_target = [target0]
    swept = np.zeros(clot.mask.size, bool) if gone is None else np.asarray(gone, bool).ravel().copy()
    chosen: list[Candidate] = []
    v_ml = clot.voxel_volume_mm3 / 1000.0
    total_jobs = trajectories * candidates * (1 + (burr_holes > 1))
    done = 0
    for k in range(int(trajectories)):
        best_same, best_new = None, None
        pool = [(e, t, h) for h, (hole, ht) in enumerate(zip(holes, hole_target))
                for e, t in _directions_through(hole, ht, cone_deg, candidates)]
        if len(holes) < burr_holes:
            pool += [(e, t, -1) for e, t in _new_holes(entry0, target0, cone_deg, candidates)]
        for e, t, h in pool:
            cleared = clearing(e, t)
            done += 1
            tell(min(done, total_jobs), total_jobs, f"scoring trajectory {k + 1} of at most {trajectories}")
            if cleared is None or any(np.allclose(e, c.entry_ras) and np.allclose(t, c.target_ras) for c in chosen):
                continue
            gain = int(np.count_nonzero(~swept[cleared]))
            if h >= 0 and (best_same is None or gain > best_same[0]):
                best_same = (gain, Candidate(e, t, h, cleared))
            if h < 0 and (best_new is None or gain > best_new[0]):
                best_new = (gain, Candidate(e, t, len(holes), cleared))
        same = best_same[0] if best_same else 0
        new = best_new[0] if best_new else 0
        if best_new is not None and new * v_ml >= MIN_ADD_ML and new >= NEW_HOLE_FACTOR * max(same, 1):
            pick = best_new[1]
            holes.append(pick.entry_ras)
            hole_target.append(pick.target_ras)
        elif best_same is not None and same * v_ml >= MIN_ADD_ML:
            pick = best_same[1]
        else:
            break  # no candidate adds enough: more passes would buy nothing
        pick = _refine(pick, clearing, swept, cone_deg, candidates)
        chosen.append(pick)
        swept[pick.cleared] = True
    if not chosen:
        raise VCPPError("no trajectory through the entry reaches the clot inside the margin: aim the target inside "
                        "the clot, or choose another entry point, tube or margin")
    return chosen, {"margin": margin, "obstacles": obstacles, "holes": len(holes)}


#: Directions tried around the best candidate, within the spacing of the candidates' spiral.
REFINE_DIRECTIONS = 12


def _refine(pick: Candidate, clearing, swept: np.ndarray, cone_deg: float, candidates: int) -> Candidate:
    """The best of ``pick`` and directions through its burr hole within the candidates' spacing of it
    (the spiral is coarse: a small piece can lie between two of its directions)."""
    from .trajectory import cone_directions

    spacing = 2.0 * cone_deg / np.sqrt(max(candidates, 1))
    axis = pick.target_ras - pick.entry_ras
    depth = float(np.linalg.norm(axis))
    best, gain = pick, int(np.count_nonzero(~swept[pick.cleared]))
    for d in cone_directions(axis / depth, spacing, REFINE_DIRECTIONS)[1:]:
        t = pick.entry_ras + d * depth
        cleared = clearing(pick.entry_ras, t)
        if cleared is None:
            continue
        g = int(np.count_nonzero(~swept[cleared]))
        if g > gain:
            best, gain = Candidate(pick.entry_ras, t, pick.hole, cleared), g
    return best


def plan_trajectory_set(request: PlanRequest, out_dir: str | os.PathLike, trajectories: int, burr_holes: int = 1,
                        cone_deg: float = 30.0, candidates: int = 40,
                        progress: Optional[Callable[[int, int, str], None]] = None, replace_existing: bool = False,
                        hematoma=None) -> PlanSet:
    """Choose up to ``trajectories`` trajectories, plan each on what the earlier ones leave, and write
    the set (``plan_set.json``, one folder per plan, lines, a picture) into ``out_dir`` as one output
    set (see :func:`vcpp.atomic.staged_folder`). ``request``: the reference trajectory, the tube, the
    planner and its parameters; every piece of the clot is eligible whatever ``request.component``."""
    from .atomic import check_output_folder, staged_folder
    from .planning.metrics import clot_outcome, sweep_split
    from .planning.pipeline import plan_prepared, prepare, warm_up
    from .volume.io import LoadedVolume, load_hematoma

    check_output_folder(out_dir, replace_existing)
    t0 = time.perf_counter()
    warm_up()
    request = replace(request, component="all")
    lv = hematoma or load_hematoma(request.input, request.segment, request.label, request.voxel_size, "all")
    clot = lv.clot
    chosen, ctx = choose_trajectories(request, clot, trajectories, burr_holes, cone_deg, candidates, progress)
    tell = progress or (lambda d, n, w: None)
    residual = clot.mask.copy()
    swept_by: list[np.ndarray] = []
    results = []
    for k, c in enumerate(chosen):
        tell(k, len(chosen), f"planning trajectory {k + 1} of {len(chosen)}")
        req_k = replace(request, entry_ras=tuple(map(float, c.entry_ras)), target_ras=tuple(map(float, c.target_ras)))
        here = LoadedVolume(clot.with_mask(residual.copy()), lv.source_volume_ml, dict(lv.source), [],
                            lv.source_geometry)
        try:
            prep = prepare(req_k, hematoma=here, body_grid=clot if k else None, not_brain=clot if k else None,
                           obstacles=ctx["obstacles"])
        except NothingLeftError:
            break  # what is left lies in the margin band of brain: no further pass can take it
        res = plan_prepared(req_k, prep)
        if len(res.plan) == 0:
            break
        # with suction on only, as the plan's own figures count it
        swept, _, _ = sweep_split(prep.workspace, res.plan.q, request.aspiration_radius_mm, clot, res.suction)
        swept_by.append(swept & residual)
        residual &= ~swept
        results.append((c, res))
    if not results:
        raise VCPPError("no trajectory of the set reaches the clot inside the margin: aim the target inside the "
                        "clot, or choose another entry point, tube or margin")
    union = np.zeros(clot.shape, bool)
    by_count = []
    for k, s in enumerate(swept_by):
        union |= s
        o = clot_outcome(clot, union, union)
        by_count.append({"trajectories": k + 1, "residual_ml": o["residual_ml"], "removed_ml": o["removed_ml"],
                         "removed_fraction": o["removed_fraction"], "meets_residual_15ml": o["meets_residual_15ml"],
                         "meets_reduction_70pct": o["meets_reduction_70pct"]})
    whole = clot_outcome(clot, union, union)
    from .plan.plan_set import write_plan_set

    with staged_folder(out_dir, replace_existing) as stage:
        entries = []
        for k, ((c, res), s) in enumerate(zip(results, swept_by)):
            tell(k, len(results), f"writing trajectory {k + 1}")
            entries.append(_write_member(stage, k, c, res, s, clot, ctx["obstacles"]))
        pset = PlanSet(entries, request, whole, by_count, holes=len({e.burr_hole for e in entries}),
                       seconds=time.perf_counter() - t0)
        write_plan_set(stage / "plan_set.json", pset)
        _draw_set(stage / "plan_set.png", clot, swept_by, pset)
    return pset


def _write_member(folder: Path, k: int, c: Candidate, res, swept: np.ndarray, clot, obstacles) -> SetTrajectory:
    from .outputs.files import write_outputs
    from .volume.markups import write_trajectory

    sub = folder / f"trajectory_{k + 1}"
    files = write_outputs(res, sub, picture=False)
    write_trajectory(folder / f"trajectory_{k + 1}.mrk.json", c.entry_ras, c.target_ras,
                     name=f"VCPP trajectory {k + 1} ({res.request.robot.name or 'tube'})")
    return SetTrajectory(
        entry_ras=c.entry_ras.tolist(), target_ras=c.target_ras.tolist(), tube=res.request.robot.name or "",
        plan=f"trajectory_{k + 1}/{files['plan'].name}", burr_hole=int(c.hole) + 1,
        added_removed_ml=float(np.count_nonzero(swept) * clot.voxel_volume_mm3 / 1000.0),
        risk=_risk(res, obstacles))


def _risk(res, obstacles) -> dict:
    """What the trajectory risks: the length of the straight path through tissue before it meets the
    clot (mm), and per structure to avoid the least distance of any part of the robot at any waypoint
    from its voxels (mm, from voxel centres)."""
    from scipy.spatial import cKDTree

    from .robot.entry import transform_points

    ws = res.prepared.workspace
    enters = ws.retraction_point_ras()
    tissue = float(np.linalg.norm(enters - np.asarray(res.request.entry_ras, float))) if enters is not None else None
    out = {"tissue_path_mm": tissue, "least_distance_mm": {}}
    if obstacles and len(res.plan):
        step = max(1, len(res.plan.q) // 400)  # every waypoint of short plans, every k-th of long ones
        pts = np.vstack([transform_points(ws.robot_to_ras, ws.robot.backbone(q, step=1.0)) for q in res.plan.q[::step]])
        for ob in obstacles:
            centres = ob.grid.centers_ras()
            if len(centres):
                out["least_distance_mm"][ob.name] = float(cKDTree(centres).query(pts)[0].min())
    return out


def _draw_set(path: Path, clot, swept_by: list[np.ndarray], pset: PlanSet) -> None:
    """The clot in three projections, each voxel coloured by the trajectory that sweeps it first
    (grey: left), with a legend of ml per trajectory and orientation letters."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Patch

    from .atomic import write_with
    from .outputs.render import orientation_letters

    label = np.zeros(clot.shape, np.int16)  # 0 outside, 1 left, 2.. trajectory k
    label[clot.mask] = 1
    for k, s in enumerate(swept_by):
        label[s] = k + 2
    colors = ["#ffffff", "#9e9e9e"] + list(plt.cm.tab10.colors)[: len(swept_by)]
    pts = clot.ijk_to_ras_points(np.argwhere(clot.mask))
    lab = label[clot.mask]
    fig, axes = plt.subplots(1, 3, figsize=(15, 5.4), dpi=100, layout="constrained")
    from matplotlib.colors import ListedColormap

    for ax, (h, v) in zip(axes, ((0, 1), (0, 2), (1, 2))):
        # a 1 mm pixel shows the first trajectory that sweeps anything in its column, else the residual
        lo = pts[:, [h, v]].min(axis=0) - 1
        ij = np.floor(pts[:, [h, v]] - lo).astype(int)
        img = np.full(tuple(ij.max(axis=0) + 1), 999, np.int16)
        code = np.where(lab >= 2, lab, 998)
        np.minimum.at(img, (ij[:, 0], ij[:, 1]), code)
        img = np.where(img == 999, 0, np.where(img == 998, 1, img))
        ax.imshow(img.T, origin="lower", interpolation="nearest", cmap=ListedColormap(colors), vmin=0,
                  vmax=len(colors) - 1, extent=(lo[0], lo[0] + img.shape[0], lo[1], lo[1] + img.shape[1]))
        for k, t in enumerate(pset.trajectories):
            e, g = np.asarray(t.entry_ras), np.asarray(t.target_ras)
            d = g - e
            far = g + 0.3 * d
            ax.plot([e[h], far[h]], [e[v], far[v]], color=colors[k + 2], linewidth=1.5)
        lo, hi = pts.min(axis=0) - 8, pts.max(axis=0) + 8
        ax.set_xlim(lo[h], hi[h])
        ax.set_ylim(lo[v], hi[v])
        ax.set_aspect("equal")
        ax.set_xlabel(f"{'RAS'[h]} (mm)")
        ax.set_ylabel(f"{'RAS'[v]} (mm)")
        orientation_letters(ax, "RAS"[h], "RAS"[v])
    handles = [Patch(color=colors[k + 2], label=f"trajectory {k + 1} (burr hole {t.burr_hole}): "
                     f"{t.added_removed_ml:.1f} ml") for k, t in enumerate(pset.trajectories)]
    handles.append(Patch(color=colors[1], label=f"left: {pset.outcome['residual_ml']:.1f} ml"))
    fig.legend(handles=handles, loc="outside lower center", ncol=min(len(handles), 4), frameon=False, fontsize=9)
    o = pset.outcome
    fig.suptitle(f"{len(pset.trajectories)} trajectories remove {100 * o['removed_fraction']:.0f} % of the "
                 f"{o['total_ml']:.1f} ml clot (residual {o['residual_ml']:.1f} ml; "
                 f"{pset.request.margin_mm:g} mm margin, {pset.request.aspiration_radius_mm:g} mm suction)",
                 fontsize=11, fontweight="bold")
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"), suffix=".png")
    plt.close(fig)


__all__ = ["choose_trajectories", "plan_trajectory_set", "MIN_ADD_ML", "NEW_HOLE_FACTOR"]
