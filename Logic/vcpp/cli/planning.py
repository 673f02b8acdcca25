"""Commands that look at a hematoma and plan: info, phantom, plan, compare-planners, tubes, margins,
trajectory, demo."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import numpy as np

from .. import defaults
from ..errors import VCPPError
from .options import (add_input, add_output, add_plan_request, add_robot, add_suction, planner_help,
                      planners_arg, request_from_args, trajectory_of)
from .report import print_plan_table


# ---------------------------------------------------------------- info -----
def cmd_info(args) -> int:
    from ..planning.metrics import cleared_ml, outcome
    from ..volume.io import load_hematoma
    from ..volume.margin import apply_margin

    lv = load_hematoma(args.input, args.segment, args.label, args.voxel_size, args.component)
    mr = apply_margin(lv.grid, args.margin, args.margin_method)
    g, clot = lv.grid, lv.clot
    info = {
        "input": str(args.input),
        "source": lv.source,
        "source_volume_ml": lv.source_volume_ml,
        "total_ml": clot.volume_ml,
        "pieces_ml": clot.component_volumes_ml(),
        "planned_piece_ml": g.volume_ml,
        "voxels": g.voxels,
        "voxel_size_mm": g.voxel_size,
        "spacing_mm": g.spacing.tolist(),
        "shape": list(g.shape),
        "ijk_to_ras": g.ijk_to_ras.tolist(),
        "bounds_ras": g.bounds_ras().tolist(),
        "centroid_ras": g.centroid_ras().tolist(),
        "components": len(clot.components()),
        "margin_mm": args.margin,
        "margin_method": args.margin_method,
        "margin_voxels": mr.grid.voxels,
        "margin_volume_ml": mr.volume_after_ml,
        "margin_loss_ml": g.volume_ml - mr.volume_after_ml,
        "components_after_margin": mr.components,
        "component_volumes_after_margin_ml": mr.component_volumes_ml,
        "aspiration_radius_mm": args.aspiration_radius,
        "warnings": lv.warnings + mr.warnings,
    }
    # without a trajectory: what suction at every voxel inside the margin would clear (the upper bound)
    best = cleared_ml(clot, mr.grid.ijk_to_ras_points(mr.grid.indices()), args.aspiration_radius)
    info.update(outcome(clot.volume_ml, best),
                outcome_basis=f"every voxel of the planned piece inside the margin, {args.aspiration_radius:g} mm "
                              "suction (no trajectory); the whole clot counted")
    traj = trajectory_of(args, required=False)
    if traj is not None:
        from ..planning.pipeline import prepare

        prep = prepare(request_from_args(args, entry=traj[0], target=traj[1]), hematoma=lv)
        ws, reach = prep.workspace, prep.reach
        cleared = cleared_ml(clot, reach.tips_ras[reach.reachable], args.aspiration_radius)
        info.update(outcome(clot.volume_ml, cleared),
                    outcome_basis=f"the voxels reachable from the trajectory, {args.aspiration_radius:g} mm suction; "
                                  "the whole clot counted")
        info["warnings"] = info["warnings"] + list(ws.axis_warnings)
        info["axis_notes"] = list(ws.axis_notes)
        info.update(
            reachable_fraction=reach.fraction,
            reachable_voxels=reach.reachable_voxels,
            unreachable=reach.counts(),
            robot=ws.robot.to_dict(),
            axis_enters_ras=None if ws.retraction_point_ras() is None else ws.retraction_point_ras().tolist(),
            axis_leaves_ras=None if ws.exit_point_ras() is None else ws.exit_point_ras().tolist(),
        )
    if args.json:
        print(json.dumps(info, indent=2))
        return 0
    for w in info["warnings"]:
        print(f"warning: {w}")
    print(f"input            {info['input']}")
    print(f"whole clot       {clot.volume_ml:.2f} ml in {info['components']} piece(s) (source {lv.source_volume_ml:.2f} ml)")
    print(f"planned piece    {g.volume_ml:.2f} ml on {g.voxels} voxels of {g.voxel_size:g} mm")
    print(f"after margin     {mr.volume_after_ml:.2f} ml on {mr.grid.voxels} voxels ({args.margin:g} mm, {args.margin_method})")
    print(f"centroid RAS     {np.round(g.centroid_ras(), 2).tolist()}")
    b = g.bounds_ras()
    print(f"bounds RAS       {np.round(b[0], 1).tolist()} .. {np.round(b[1], 1).tolist()}")
    print("IJK->RAS         " + "\n                 ".join(" ".join(f"{v:9.4f}" for v in row) for row in g.ijk_to_ras))
    print(f"predicted        removal {info['removed_ml']:.2f} ml ({100 * info['removed_fraction']:.0f} % of the whole "
          f"clot), residual {info['residual_ml']:.2f} ml, {info['margin_loss_ml']:.2f} ml inside the margin band; "
          f"residual <= 15 ml: {'yes' if info['meets_residual_15ml'] else 'no'}, >= 70 % reduction: "
          f"{'yes' if info['meets_reduction_70pct'] else 'no'} ({info['outcome_basis']})")
    if traj is not None:
        print(f"reachable        {info['reachable_voxels']} voxels = {100 * info['reachable_fraction']:.1f} % of the planned piece")
        for k, v in info["unreachable"].items():
            print(f"  unreachable    {k}: {v}")
    return 0


# -------------------------------------------------------------- phantom ----
def cmd_phantom(args) -> int:
    from ..volume.phantoms import make_phantom, write_phantom

    if args.realistic:
        from ..volume.realistic import make_realistic_phantom

        ph = make_realistic_phantom(args.kind, args.seed)
        seg, traj = write_phantom(ph, args.out, args.name)
        print(f"wrote {seg} (a realistic {args.kind} hematoma of {ph.volume_ml:.2f} ml, seed {args.seed}: thick tilted "
              f"slices, partial volume, {len(ph.grid.components())} piece(s)) and {traj} (along its long axis)")
        return 0
    ph = make_phantom(args.volume, args.seed)
    seg, traj = write_phantom(ph, args.out, args.name)
    print(f"wrote {seg} ({ph.volume_ml:.2f} ml, seed {args.seed}) and {traj}")
    print(f"entry {np.round(ph.entry_ras, 2).tolist()}  target {np.round(ph.target_ras, 2).tolist()}")
    return 0


# ----------------------------------------------------------------- plan ----
def _print_made(made, planners: list[str]) -> None:
    results = made.results
    for w in results[0].warnings:
        print(f"warning: {w}", file=sys.stderr)
    for r, files in zip(results, made.files):
        for note in r.plan.notes:
            print(f"note ({r.plan.params.planner}): {note}")
        print(f"wrote {', '.join(str(f) for f in files.values())}")
    if made.overview_picture:
        print(f"wrote {made.overview_picture}")
    print_plan_table(results, planners)


def cmd_plan(args) -> int:
    from ..progress import ProgressReporter
    from ..workflows import plan_and_write

    planners = planners_arg(args.planner)
    request = request_from_args(args, planners[0])
    made = plan_and_write(request, planners, args.out, tube_at=args.tube_at, progress=ProgressReporter(),
                          replace_existing=args.force, picture=args.picture)
    _print_made(made, planners)
    names = [r.plan.params.planner for r in made.results]
    if "vcpp" in names and "layered" in names:
        a, b = (made.results[names.index(n)].metrics["dist_q"] for n in ("vcpp", "layered"))
        print(f"distQ ratio VCPP / layered: {a / b if b else float('nan'):.3f}")
    return 0


def cmd_compare_planners(args) -> int:
    args.planner = "both"
    return cmd_plan(args)


# ----------------------------------------------------------------- tubes ---
def cmd_tubes(args) -> int:
    from ..planning.pipeline import warm_up
    from ..study import parse_tubes, select_tube

    req = request_from_args(args)
    warm_up()
    rows, best = select_tube(req, parse_tubes(args.radii))
    print(f"{'tube':<16}{'r mm':>6}{'reachable':>11}{'swept':>9}{'residual ml':>13}{'distR3 mm':>11}{'waypoints':>11}")
    for r in rows:
        print(f"{r['tube']:<16}{r['r_mm']:6.2f}{100 * r['reachable_fraction']:10.1f}%{100 * r['swept_coverage']:8.1f}%"
              f"{r['residual_ml']:13.2f}{r['dist_r3']:11.0f}{r['waypoints']:11d}")
    print(f"recommended: {best['tube']} (the least whole-clot residual, then the shortest tip path)")
    return 0


# -------------------------------------------------------------- margins ---
def cmd_margins(args) -> int:
    from ..margins import margin_tradeoff, write_margins

    try:
        margins = [float(v) for v in args.margins.split(",") if v.strip()]
    except ValueError:
        raise VCPPError(f"--margins must be numbers of mm separated by commas, got {args.margins!r}") from None
    rows = margin_tradeoff(request_from_args(args), margins)
    print(f"{'margin mm':>9} {'reachable':>10} {'removed ml':>11} {'removed':>8} {'residual ml':>12} "
          f"{'in band ml':>11}  <=15 ml  >=70 %")
    for r in rows:
        print(f"{r['margin_mm']:9.1f} {r['reachable_voxels']:10d} {r['removed_ml']:11.2f} {100 * r['removed_fraction']:7.1f}% "
              f"{r['residual_ml']:12.2f} {r['margin_loss_ml']:11.2f}  {'yes' if r['meets_residual_15ml'] else 'no':>7}"
              f"  {'yes' if r['meets_reduction_70pct'] else 'no':>6}" + ("" if r["status"] == "ok" else f"  ({r['status']})"))
    files = write_margins(rows, args.out, f"{Path(args.input).name}: what each millimetre of margin costs")
    print(f"wrote {', '.join(str(f) for f in files.values())}")
    return 0


# ----------------------------------------------------------- trajectory ---
def cmd_trajectory(args) -> int:
    from dataclasses import replace

    from ..atomic import check_output_folder
    from ..progress import ProgressReporter
    from ..robot.kinematics import resolve_robot
    from ..study import parse_tubes
    from ..trajectory import search, write_search
    from ..workflows import plan_and_write

    if args.best < 0:
        raise VCPPError(f"--plans must be 0 or more, got {args.best}")
    check_output_folder(args.out, args.force)  # before the search, not after it
    tubes = parse_tubes(args.tubes)
    # the reference trajectory: --trajectory, or the given entry (or the centre of the entry region) to the
    # target (or, with 'auto', to the point deepest inside the hematoma)
    target = args.target
    if args.trajectory:
        entry, tgt = trajectory_of(args)
        target = tgt
    else:
        if args.entry is None and not args.entry_region:
            raise VCPPError("give the reference trajectory: --trajectory FILE.mrk.json, --entry R,A,S (the cone is "
                            "around it), or --entry-region FILE")
        tgt = target
        if target == "auto":
            from ..trajectory import deepest_point
            from ..volume.io import load_hematoma

            tgt = tuple(deepest_point(load_hematoma(args.input, args.segment, args.label, args.voxel_size,
                                                    args.component).grid))
        if args.entry is not None:
            entry = args.entry
        else:
            from ..volume.markups import read_control_points

            entry = tuple(read_control_points(args.entry_region)[1].mean(axis=0))
    robot = None if (args.tube or args.radius) else resolve_robot(tubes[0])
    req = request_from_args(args, args.planner, entry=entry, target=tgt, robot=robot)
    if args.trajectories is not None:
        return _trajectory_set(args, req)
    report = ProgressReporter()
    res = search(req, target, args.entry_region, args.cone, args.candidates, tubes,
                 progress=lambda d, n, w: report.update(d, n, w))
    report.close()
    files = write_search(res, args.out, args.best)
    ok = res.best
    print(f"{len(res.candidates)} candidates ({sum(c.status != 'ok' for c in res.candidates)} refused) scored in "
          f"{res.seconds:.1f} s; {res.hematoma_ml:.1f} ml clot, target {np.round(res.target_ras, 1).tolist()}")
    print(f"{'rank':>4} {'tube':<8}{'from ref.':>10}{'reachable':>10}{'residual ml':>12}{'removed':>9}")
    for i, c in enumerate(ok[:max(args.best, 5)]):
        print(f"{i + 1:>4} {c.tube:<8}{c.angle_deg:9.1f}°{c.reachable_voxels:10d}{c.residual_ml:12.2f}"
              f"{100 * c.covered_ml / res.hematoma_ml:8.1f}%")
    if res.reference is not None and res.reference.status == "ok" and ok:
        gain = res.reference.residual_ml - ok[0].residual_ml
        print(f"the given trajectory leaves {res.reference.residual_ml:.2f} ml; the best {ok[0].residual_ml:.2f} ml "
              f"({gain:+.2f} ml less)")
    for i, c in enumerate(ok[:args.best]):
        preq = replace(req, entry_ras=tuple(c.entry_ras), target_ras=tuple(c.target_ras), robot=resolve_robot(c.tube),
                       params=replace(req.params, planner=args.planner))
        made = plan_and_write(preq, [args.planner], Path(args.out) / f"plan_{i + 1}", replace_existing=True)
        m = made.results[0].metrics
        print(f"plan {i + 1}: {m['waypoints']} waypoints, about {m['est_time_min']:.0f} min, predicted whole-clot "
              f"residual {m['residual_ml']:.2f} ml; wrote {made.files[0]['plan']}")
    print(f"wrote {', '.join(str(f) for f in files.values())}")
    return 0


def _trajectory_set(args, req) -> int:
    from ..progress import ProgressReporter
    from ..trajectory_set import plan_trajectory_set

    if args.trajectories < 1:
        raise VCPPError(f"--trajectories must be at least 1, got {args.trajectories}")
    if args.burr_holes < 1:
        raise VCPPError(f"--burr-holes must be at least 1, got {args.burr_holes}")
    report = ProgressReporter()
    pset = plan_trajectory_set(req, args.out, args.trajectories, args.burr_holes, args.cone, args.candidates,
                               progress=lambda d, n, w: report.update(d, n, w), replace_existing=args.force)
    report.close()
    o = pset.outcome
    print(f"{len(pset.trajectories)} trajectories through {pset.holes} burr hole(s), chosen and planned in "
          f"{pset.seconds:.1f} s ({req.params.planner} planner, tube {req.robot.name}, {req.margin_mm:g} mm margin, "
          f"{req.aspiration_radius_mm:g} mm suction)")
    print(f"{'#':>2} {'burr hole':>9} {'adds ml':>8} {'through tissue mm':>18}  least distance to avoided structures")
    for k, t in enumerate(pset.trajectories, start=1):
        dist = ", ".join(f"{n} {d:.1f} mm" for n, d in t.risk.get("least_distance_mm", {}).items()) or "-"
        tissue = t.risk.get("tissue_path_mm")
        print(f"{k:>2} {t.burr_hole:>9} {t.added_removed_ml:8.2f} {tissue if tissue is None else round(tissue, 1):>18}  {dist}")
    print(f"{'with':>6} {'residual ml':>12} {'removed':>8}  <=15 ml  >=70 %")
    for row in pset.by_count:
        print(f"{row['trajectories']:>6} {row['residual_ml']:12.2f} {100 * row['removed_fraction']:7.1f}%  "
              f"{'yes' if row['meets_residual_15ml'] else 'no':>7}  {'yes' if row['meets_reduction_70pct'] else 'no':>6}")
    from ..measures import verdict_line

    print(verdict_line({**o, "margin_mm": req.margin_mm, "aspiration_radius_mm": req.aspiration_radius_mm}))
    out = Path(args.out)
    print(f"wrote {out / 'plan_set.json'}, {out / 'plan_set.png'}, trajectory_N.mrk.json and trajectory_N/ (a plan each); "
          f"run them with: vcpp execute {out / 'plan_set.json'}")
    return 0


def cmd_outputs(args) -> int:
    from ..workflows import rewrite_outputs

    files = rewrite_outputs(args.plan, args.out, replace_existing=args.force)
    print(f"wrote {', '.join(str(f) for f in files.values())} (from {args.plan}; nothing planned again)")
    return 0


# ----------------------------------------------------------------- demo ----
def cmd_demo(args) -> int:
    from ..plan.document import PlannerParams, PlanRequest
    from ..postop.comparison import format_report
    from ..robot.kinematics import resolve_robot
    from ..volume.markups import read_trajectory
    from ..volume.phantoms import shipped_phantoms_dir
    from ..workflows import plan_and_write, simulated_round

    folder = shipped_phantoms_dir()
    case = folder / f"{args.case}.seg.nrrd"
    if not case.exists():
        raise VCPPError(f"demo case {args.case} is not shipped: choose one of case1 .. case7")
    entry, target = read_trajectory(folder / f"{args.case}.trajectory.mrk.json")
    out = Path(args.out)
    print(f"VCPP demo on the shipped phantom {case.name}; results go to {out.resolve()}")
    request = PlanRequest(str(case), tuple(entry), tuple(target), robot=resolve_robot(args.tube),
                          params=PlannerParams(seed=args.seed))
    planners = ["vcpp", "layered", "aspiration"]
    made = plan_and_write(request, planners, out, replace_existing=True)  # the demo's folder is its own
    prep = made.results[0].prepared
    lv, mr = prep.loaded, prep.margin
    print(f"hematoma {lv.clot.volume_ml:.2f} ml ({lv.grid.voxels} voxels of {lv.grid.voxel_size:g} mm), source "
          f"{lv.source_volume_ml:.2f} ml; after the {request.margin_mm:g} mm margin {mr.volume_after_ml:.2f} ml "
          f"({mr.grid.voxels} voxels, {mr.components} piece(s))")
    for files in made.files:
        print(f"wrote {', '.join(str(f) for f in files.values())}")
    print(f"wrote {made.overview_picture}")
    print_plan_table(made.results, planners)
    v, lay, asp = (r.metrics for r in made.results)
    print(f"distQ ratio VCPP / layered: {v['dist_q'] / lay['dist_q'] if lay['dist_q'] else float('nan'):.3f}; "
          f"the aspiration planner needs {v['waypoints'] / max(asp['waypoints'], 1):.0f}x fewer waypoints and "
          f"{v['est_time_s'] / max(asp['est_time_s'], 1e-9):.1f}x less time than VCPP")
    # the loop after the new CT: simulated aspiration of the VCPP plan, stopped a quarter of the way
    loop = simulated_round(made.files[0]["plan"], out, stop_fraction=0.25, radius_mm=request.aspiration_radius_mm)
    print(f"\nsimulated procedure: {request.aspiration_radius_mm:g} mm aspiration along the tip path up to waypoint "
          f"{loop.upto}, post-op scan on an oblique grid: {loop.post_path}")
    print("Table I style report (pre vs simulated post-op):")
    print(format_report(loop.comparison.report()))
    rr = loop.replan
    print(rr.message)
    if rr.status == "planned":
        ch = rr.changes
        print(f"re-plan from waypoint {loop.upto}: {ch['new_waypoints']} waypoints, tip path {ch['new_dist_r3_mm']:.0f} mm, "
              f"reachable {100 * ch['reachable_fraction_of_residual']:.1f} % of the residual; wrote {loop.replan_files['plan']}")
    return 0


# ------------------------------------------------------------- register ---
def register(command) -> None:
    """Add this group's commands; ``command(name, help)`` makes a sub-parser."""
    p = command("info", "volume, grid, margin and reachability of a hematoma")
    add_input(p)
    add_robot(p)
    add_suction(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_info)

    p = command("phantom", "write a seeded synthetic hematoma (.seg.nrrd) and its trajectory")
    p.add_argument("--volume", type=float, default=30.0, help="volume in ml (the smooth phantoms)")
    p.add_argument("--realistic", action="store_true", help="a realistic hematoma as clinical CT segmentations "
                   "look: thick tilted slices, jagged walls, specks and satellites")
    p.add_argument("--kind", default="lobar", choices=["lobar", "deep", "thalamic", "crescent", "flat"],
                   help="shape of the realistic hematoma")
    p.add_argument("--seed", type=int, default=1, help="random seed")
    p.add_argument("--name", default="phantom", help="file name stem")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_phantom)

    p = command("plan", "plan coverage of a hematoma and write the plan files")
    add_plan_request(p)
    p.add_argument("--planner", default=defaults.PLANNER,
                   help=f"a planner, a comma-separated list, 'both' (vcpp,layered) or 'all'. {planner_help()}")
    _add_plan_outputs(p)
    p.set_defaults(func=cmd_plan)

    p = command("compare-planners", "VCPP and the layer-by-layer baseline side by side")
    add_plan_request(p)
    _add_plan_outputs(p)
    p.set_defaults(func=cmd_compare_planners)

    p = command("tubes", "compare the tubes of a set on one case and recommend one")
    add_plan_request(p)
    p.add_argument("--radii", default="17,19,21,23,paper-physical", help="tubes: radii in mm, names, or FROM:TO:STEP")
    p.set_defaults(func=cmd_tubes)

    p = command("margins", "predicted removal and residual for each safety margin (what each millimetre costs)")
    add_plan_request(p)
    p.add_argument("--margins", default="1,2,3,4,5", help="margins to compare, mm, comma-separated")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_margins)

    p = command("trajectory", "rank candidate trajectories and tubes by the residual they leave; plan the best")
    add_plan_request(p, target_auto=True)
    p.add_argument("--entry-region", help="a markups file whose control points are the candidate entry points")
    p.add_argument("--cone", type=float, default=30.0, help="candidate directions within this many degrees of the "
                   "reference trajectory (--entry -> target)")
    p.add_argument("--candidates", type=int, default=50, help="candidate directions (each with every tube)")
    p.add_argument("--tubes", default=defaults.TUBE, help="tubes to try: radii in mm, names, or FROM:TO:STEP")
    p.add_argument("--plans", dest="best", type=int, default=3, help="full plans (and markups lines) for the best N")
    p.add_argument("--trajectories", type=int, help="a plan set of up to K trajectories, each chosen for what it adds "
                   "to the earlier ones and planned on what they leave (plan_set.json)")
    p.add_argument("--burr-holes", type=int, default=1, help="with --trajectories: burr holes at most (re-angling "
                   "through the first comes before a new one)")
    p.add_argument("--planner", default="aspiration", help=f"planner of those plans. {planner_help()}")
    add_output(p, "search")
    p.set_defaults(func=cmd_trajectory)

    p = command("outputs", "write a plan's files again from its plan.json alone (curve, segments, CSV, VTK, picture)")
    p.add_argument("plan", help="plan.json (its input file must still be where it says)")
    add_output(p)
    p.set_defaults(func=cmd_outputs)

    p = command("demo", "plan a shipped phantom with the three planners, simulate a partial procedure, compare and re-plan")
    p.add_argument("--case", default="case3", help="shipped phantom case1 .. case7")
    p.add_argument("--tube", default=defaults.TUBE, help="tube")
    p.add_argument("--seed", type=int, default=defaults.SEED, help="seed of the tie-breaking")
    p.add_argument("--out", default="vcpp-demo", help="output folder")
    p.set_defaults(func=cmd_demo)


def _add_plan_outputs(p) -> None:
    p.add_argument("--tube-at", type=int, action="append",
                   help="waypoint index to draw the tube at in path.vtp (repeatable; default the first and last)")
    p.add_argument("--no-picture", dest="picture", action="store_false",
                   help="write no path.png (a batch that reads the numbers saves about a second per plan)")
    add_output(p)
