"""The ``vcpp`` command line: argument parsing and printing only; the work is done by the
library (:mod:`vcpp.workflows`, :mod:`vcpp.planning.pipeline`, :mod:`vcpp.postop`, ...).

Every user error ends with one line ``vcpp: error: ...`` and exit code 2; no
traceback, and no partial output file (all writers are atomic).
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import time
from pathlib import Path

import numpy as np

from . import __version__, defaults
from .errors import OutputExistsError, VCPPError
from .planning.registry import planner_names, planner_summary

EXIT_CODES = """exit codes:
  0    done
  1    some runs of a batch failed (see their rows)
  2    bad input or an impossible request: the message says what to change; nothing was written
  3    execute: the robot refused or the link failed (the robot is halted; see the message)
  130  interrupted (Ctrl-C): the robot was sent STOP (or EMERGENCY with --emergency)
"""


def _triple(text: str) -> tuple[float, float, float]:
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected R,A,S in mm (three numbers), got {text!r}") from None
    if len(vals) != 3 or not all(np.isfinite(vals)):
        raise argparse.ArgumentTypeError(f"expected R,A,S in mm (three finite numbers), got {text!r}")
    return vals  # type: ignore[return-value]


def _add_input(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="hematoma: .seg.nrrd, .nrrd/.nhdr labelmap, .nii/.nii.gz, or .stl/.ply/.obj/.vtk/.vtp")
    p.add_argument("--segment", help="segment name or ID (Slicer .seg.nrrd)")
    p.add_argument("--label", type=int, help="label value (labelmaps)")
    p.add_argument("--component", default="largest", help="disconnected pieces: largest, all, or a piece number")
    p.add_argument("--voxel-size", type=float, default=defaults.VOXEL_SIZE_MM, help="isotropic voxel size in mm (the paper's 1)")
    p.add_argument("--margin", type=float, default=defaults.MARGIN_MM, help="safety margin from the wall in mm (the paper's 5)")
    p.add_argument("--margin-method", choices=["distance", "centroid"], default=defaults.MARGIN_METHOD,
                   help="distance-transform erosion, or the paper's centroid shrink, Eq. (1)")


def _triple_or_auto(text: str):
    return "auto" if text == "auto" else _triple(text)


def _add_robot(p: argparse.ArgumentParser, target_auto: bool = False) -> None:
    p.add_argument("--entry", type=_triple, help="entry point on the skull, R,A,S mm")
    if target_auto:
        p.add_argument("--target", type=_triple_or_auto, default="auto",
                       help="target point R,A,S mm, or 'auto': the point deepest inside the hematoma")
    else:
        p.add_argument("--target", type=_triple, help="a target point along the trajectory, R,A,S mm")
    p.add_argument("--trajectory", help="a Slicer markups line (.mrk.json): entry, target (instead of --entry/--target)")
    p.add_argument("--radius", type=float, help="curved tube radius in mm (Lc = r*pi, Ls1 = Ls2 = 160)")
    p.add_argument("--tube", help=f"a named tube: paper-physical, r17, r19, r21, r23 (default: {defaults.TUBE})")
    p.add_argument("--standoff", type=float, default=0.0, help="front plate to entry point distance in mm")
    p.add_argument("--body", choices=["hematoma", "shrunk"], default="hematoma",
                   help="volume the tube body must stay in (tips are always in the shrunk one)")
    p.add_argument("--avoid", action="append", default=[], help="segment of the same file to avoid (repeatable)")
    p.add_argument("--avoid-file", action="append", default=[], help="a labelmap file of a structure to avoid (repeatable)")
    p.add_argument("--clearance", type=float, default=defaults.CLEARANCE_MM, help="clearance from avoided structures in mm")


def _robot(args):
    from .robot.kinematics import resolve_robot

    return resolve_robot(args.tube, args.radius)


def _trajectory(args, required: bool = True):
    from .volume.markups import read_trajectory

    if args.trajectory:
        if args.entry or args.target:
            raise VCPPError("give either --trajectory or --entry/--target, not both")
        e, t = read_trajectory(args.trajectory)
        return tuple(e), tuple(t)
    if args.entry is None or args.target is None:
        if required:
            raise VCPPError("the trajectory is missing: give --entry R,A,S and --target R,A,S, or --trajectory FILE.mrk.json")
        return None
    return args.entry, args.target


def _request(args, planner: str = defaults.PLANNER):
    from .plan.document import PlannerParams, PlanRequest

    entry, target = _trajectory(args)
    params = PlannerParams(planner=planner, weights=tuple(args.weights), shells=args.shells, jump_mm=args.jump,
                           seed=args.seed, start_ras=args.start, final_ras=args.final)
    return PlanRequest(
        input=args.input, entry_ras=entry, target_ras=target, robot=_robot(args), segment=args.segment,
        label=args.label, component=args.component, voxel_size=args.voxel_size, margin_mm=args.margin,
        margin_method=args.margin_method, body=args.body, standoff=args.standoff, avoid=args.avoid,
        avoid_files=args.avoid_file, clearance_mm=args.clearance, aspiration_radius_mm=args.aspiration_radius,
        params=params,
    )


# ---------------------------------------------------------------- info -----
def cmd_info(args) -> int:
    from .volume.margin import apply_margin
    from .volume.io import load_hematoma

    lv = load_hematoma(args.input, args.segment, args.label, args.voxel_size, args.component)
    mr = apply_margin(lv.grid, args.margin, args.margin_method)
    g = lv.grid
    info = {
        "input": str(args.input),
        "source": lv.source,
        "source_volume_ml": lv.source_volume_ml,
        "volume_ml": g.volume_ml,
        "voxels": g.voxels,
        "voxel_size_mm": g.voxel_size,
        "spacing_mm": g.spacing.tolist(),
        "shape": list(g.shape),
        "ijk_to_ras": g.ijk_to_ras.tolist(),
        "bounds_ras": g.bounds_ras().tolist(),
        "centroid_ras": g.centroid_ras().tolist(),
        "components": len(g.components()),
        "margin_mm": args.margin,
        "margin_method": args.margin_method,
        "margin_voxels": mr.grid.voxels,
        "margin_volume_ml": mr.volume_after_ml,
        "components_after_margin": mr.components,
        "component_volumes_after_margin_ml": mr.component_volumes_ml,
        "warnings": lv.warnings + mr.warnings,
    }
    from .planning.metrics import cleared_ml, outcome

    # without a trajectory: what suction at every voxel inside the margin would clear (the upper bound)
    best = cleared_ml(g, mr.grid.ijk_to_ras_points(mr.grid.indices()), args.aspiration_radius)
    info.update(outcome(g.volume_ml, best, mr.volume_after_ml),
                outcome_basis=f"every voxel inside the margin, {args.aspiration_radius:g} mm suction (no trajectory)")
    traj = _trajectory(args, required=False)
    if traj is not None:
        from .plan.document import PlanRequest
        from .planning.pipeline import prepare

        req = PlanRequest(args.input, traj[0], traj[1], robot=_robot(args), segment=args.segment, label=args.label,
                          component=args.component, voxel_size=args.voxel_size, margin_mm=args.margin,
                          margin_method=args.margin_method, body=args.body, standoff=args.standoff, avoid=args.avoid,
                          avoid_files=args.avoid_file, clearance_mm=args.clearance)
        prep = prepare(req, hematoma=lv)
        ws, reach = prep.workspace, prep.reach
        cleared = cleared_ml(g, reach.tips_ras[reach.reachable], args.aspiration_radius)
        info.update(outcome(g.volume_ml, cleared, mr.volume_after_ml),
                    outcome_basis=f"the voxels reachable from the trajectory, {args.aspiration_radius:g} mm suction")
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
    print(f"volume           {g.volume_ml:.2f} ml on {g.voxels} voxels of {g.voxel_size:g} mm (source {lv.source_volume_ml:.2f} ml)")
    print(f"after margin     {mr.volume_after_ml:.2f} ml on {mr.grid.voxels} voxels ({args.margin:g} mm, {args.margin_method})")
    print(f"components       {info['components']} before, {mr.components} after the margin")
    print(f"centroid RAS     {np.round(g.centroid_ras(), 2).tolist()}")
    b = g.bounds_ras()
    print(f"bounds RAS       {np.round(b[0], 1).tolist()} .. {np.round(b[1], 1).tolist()}")
    print("IJK->RAS         " + "\n                 ".join(" ".join(f"{v:9.4f}" for v in row) for row in g.ijk_to_ras))
    print(f"predicted        removal {info['removed_ml']:.2f} ml ({100 * info['removed_fraction']:.0f} %), residual "
          f"{info['residual_ml']:.2f} ml, {info['margin_loss_ml']:.2f} ml inside the margin band; "
          f"residual <= 15 ml: {'yes' if info['meets_residual_15ml'] else 'no'}, >= 70 % reduction: "
          f"{'yes' if info['meets_reduction_70pct'] else 'no'} ({info['outcome_basis']})")
    if traj is not None:
        print(f"reachable        {info['reachable_voxels']} voxels = {100 * info['reachable_fraction']:.1f} % of the hematoma")
        for k, v in info["unreachable"].items():
            print(f"  unreachable    {k}: {v}")
    return 0


# -------------------------------------------------------------- phantom ----
def cmd_phantom(args) -> int:
    from .volume.phantoms import make_phantom, write_phantom

    if args.realistic:
        from .volume.realistic import make_realistic_phantom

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
METRIC_ROWS = [
    ("coverage", "coverage of the hematoma", lambda v: f"{100 * v:.1f} %"),
    ("coverage_shrunk", "coverage of the shrunk hematoma", lambda v: f"{100 * v:.1f} %"),
    ("reachable_fraction", "reachable fraction", lambda v: f"{100 * v:.1f} %"),
    ("waypoints", "waypoints", str),
    ("visits", "visits", str),
    ("via_points", "intermediate configurations", str),
    ("dist_q", "distQ (sum |dq|)", lambda v: f"{v:.1f}"),
    ("cost_sum", "weighted cost sum", lambda v: f"{v:.1f}"),
    ("dist_r3", "distR3 tip path (mm)", lambda v: f"{v:.1f}"),
    ("est_time_s", "estimated execution (min)", lambda v: f"{v / 60:.1f}"),
    ("swept_coverage", "swept coverage (aspiration radius)", lambda v: f"{100 * v:.1f} %"),
    ("swept_coverage_in_margin", "  of it with the tip inside the margin", lambda v: f"{100 * v:.1f} %"),
    ("tip_path_outside_margin_fraction", "tip path closer than the margin", lambda v: f"{100 * v:.1f} %"),
    ("removed_fraction", "predicted removal", lambda v: f"{100 * v:.1f} %"),
    ("predicted_residual_ml", "predicted residual (ml)", lambda v: f"{v:.2f}"),
    ("margin_loss_ml", "volume inside the margin band (ml)", lambda v: f"{v:.2f}"),
    ("planning_time_s", "planning time (s)", lambda v: f"{v:.3f}"),
]
TIMING_ROWS = [
    ("outputs_s", "writing the files (s)", lambda v: f"{v:.3f}"),
    ("total_s", "planning + files (s)", lambda v: f"{v:.3f}"),
    ("warm_up_s", "kernels loaded/compiled (s)", lambda v: f"{v:.3f}"),
]


def print_metrics(results: list, names: list[str]) -> None:
    width = 36
    print(f"{'metric':<{width}}" + "".join(f"{n:>14}" for n in names))
    for key, label, fmt in METRIC_ROWS:
        print(f"{label:<{width}}" + "".join(f"{fmt(r.metrics[key]):>14}" for r in results))
    for key, label, fmt in TIMING_ROWS:
        if all(key in r.timing for r in results):
            print(f"{label:<{width}}" + "".join(f"{fmt(r.timing[key]):>14}" for r in results))
    for r in results:
        m = r.metrics
        verdict = []
        verdict.append(f"residual {m['residual_ml']:.1f} ml {'meets' if m['meets_residual_15ml'] else 'misses'} "
                       f"the <= {m['residual_target_ml']:g} ml target (MISTIE III)")
        verdict.append(f"removal {100 * m['removed_fraction']:.0f} % {'meets' if m['meets_reduction_70pct'] else 'misses'} "
                       f"the >= 70 % reduction")
        print(f"{r.plan.params.planner}: predicted " + "; ".join(verdict))


def _planners(text: str) -> list[str]:
    """``both`` (vcpp and layered), ``all``, or a comma-separated list of registered planners."""
    from .planning.registry import check_planner_name

    if text == "both":
        return ["vcpp", "layered"]
    if text == "all":
        return list(planner_names())
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise VCPPError(f"name at least one planner: {', '.join(planner_names())}")
    return [check_planner_name(n) for n in names]


def cmd_plan(args) -> int:
    from .workflows import plan_and_write

    planners = _planners(args.planner)
    request = _request(args, planners[0])
    from .progress import ProgressReporter

    made = plan_and_write(request, planners, args.out, tube_at=args.tube_at, progress=ProgressReporter(),
                          replace_existing=args.force)
    results = made.results
    for w in results[0].warnings:
        print(f"warning: {w}", file=sys.stderr)
    for r, files in zip(results, made.files):
        for note in r.plan.notes:
            print(f"note ({r.plan.params.planner}): {note}")
        print(f"wrote {', '.join(str(f) for f in files.values())}")
    if made.overview_picture:
        print(f"wrote {made.overview_picture}")
    print_metrics(results, planners)
    names = [r.plan.params.planner for r in results]
    if "vcpp" in names and "layered" in names:
        a, b = (results[names.index(n)].metrics["dist_q"] for n in ("vcpp", "layered"))
        print(f"distQ ratio VCPP / layered: {a / b if b else float('nan'):.3f}")
    return 0


def cmd_compare_planners(args) -> int:
    args.planner = "both"
    return cmd_plan(args)


# ----------------------------------------------------------------- demo ----
def cmd_demo(args) -> int:
    from .plan.document import PlannerParams, PlanRequest
    from .postop.comparison import format_report
    from .robot.kinematics import resolve_robot
    from .volume.markups import read_trajectory
    from .volume.phantoms import shipped_phantoms_dir
    from .workflows import plan_and_write, simulated_round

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
    print(f"hematoma {lv.grid.volume_ml:.2f} ml ({lv.grid.voxels} voxels of {lv.grid.voxel_size:g} mm), source "
          f"{lv.source_volume_ml:.2f} ml; after the {request.margin_mm:g} mm margin {mr.volume_after_ml:.2f} ml "
          f"({mr.grid.voxels} voxels, {mr.components} piece(s))")
    for files in made.files:
        print(f"wrote {', '.join(str(f) for f in files.values())}")
    print(f"wrote {made.overview_picture}")
    print_metrics(made.results, planners)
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


# ----------------------------------------------- compare, simulate, replan --
def _transform(args):
    from .postop.comparison import read_transform

    return read_transform(args.transform) if getattr(args, "transform", None) else None


def cmd_compare(args) -> int:
    from .plan.document import load_plan
    from .postop.comparison import compare, format_report, write_comparison

    doc = load_plan(args.plan) if args.plan else None
    cmp = compare(args.pre, args.post, doc, _transform(args), args.segment, args.post_segment, args.label,
                  args.post_label, args.voxel_size, args.journal)
    files = write_comparison(cmp, args.out)
    print(format_report(cmp.report()))
    print(f"wrote {', '.join(str(f) for f in files.values())}")
    return 0


def cmd_simulate(args) -> int:
    from .plan.document import load_plan
    from .postop.aspiration import aspirate, tip_path_ras, write_scan
    from .volume.io import load_hematoma

    doc = load_plan(args.plan)
    req = doc.inputs("vcpp simulate")
    pre = load_hematoma(req.input, req.segment, req.label, req.voxel_size, req.component)
    post = aspirate(pre.grid, tip_path_ras(doc, args.upto), args.radius)
    write_scan(args.out, post, oblique=not args.same_grid)
    print(f"simulated aspiration (radius {args.radius:g} mm) of {pre.grid.volume_ml:.2f} ml: {post.volume_ml:.2f} ml "
          f"left; wrote {args.out}{'' if args.same_grid else ' on an oblique 0.6 x 0.6 x 3 mm grid'}")
    return 0


def cmd_replan(args) -> int:
    from .outputs.files import write_outputs
    from .plan.document import load_plan
    from .planning.pipeline import warm_up
    from .postop.replan import current_q_from_journal, replan

    doc = load_plan(args.plan)
    if args.q is not None and args.journal:
        raise VCPPError("give either --journal or --q, not both")
    if args.q is not None:
        q = np.array(args.q, float)
    elif args.journal:
        q = current_q_from_journal(args.journal, doc)
    else:
        raise VCPPError("where is the robot? give --journal (the execution journal) or --q BETA1,BETA2,ALPHA")
    warm_up()
    rr = replan(doc, args.post, q, args.segment, args.label, _transform(args), args.body, cavity=args.cavity,
                cavity_segment=args.cavity_segment)
    print(rr.message)
    if rr.status != "planned":
        return 0
    files = write_outputs(rr.result, args.out, prefix="replan_")
    ch = rr.changes
    print(f"residual {ch['residual_ml']:.2f} ml (was {ch['original_hematoma_ml'] or float('nan'):.2f} ml); "
          f"reachable {100 * ch['reachable_fraction_of_residual']:.1f} % of it, swept coverage "
          f"{100 * ch['swept_coverage_of_residual']:.1f} %; {ch['new_waypoints']} waypoints "
          f"(was {ch['original_waypoints']}), tip path {ch['new_dist_r3_mm']:.0f} mm "
          f"(was {ch['original_dist_r3_mm'] or float('nan'):.0f} mm), about {ch['new_est_time_s'] / 60:.1f} min")
    for t in rr.other_tubes:
        print(f"  tube {t['tube']:<15} reaches {t['reachable_voxels']} voxels ({100 * t['reachable_fraction']:.1f} % of the residual)")
    print(f"wrote {', '.join(str(f) for f in files.values())}")
    return 0


# ---------------------------------------------------------- study, tubes ---
def cmd_study(args) -> int:
    from .study import find_cases, parse_tubes, run_study, summarize

    cases = find_cases(args.cases)
    tubes = parse_tubes(args.radii)
    planners = _planners(args.planners)
    t0 = time.perf_counter()
    rows = run_study(cases, args.out, args.entries, tubes, planners, args.seed, args.margin, args.voxel_size,
                     args.workers, args.scheduler)
    s = summarize(rows)
    print(f"{len(rows)} runs in {time.perf_counter() - t0:.1f} s ({s['failed']} failed); results in {args.out}")
    for t, (m, sd, n) in s["per_tube"].items():
        print(f"  tube {t:<6} coverage {100 * m:5.1f} % +- {100 * sd:4.1f} % ({n} runs)")
    for c, r in s["ratios"].items():
        print(f"  {c:<10} distQ VCPP / layered {r:.3f}")
    if s["pairs"]:
        print(f"  VCPP has the smaller distQ in {s['wins']} of {s['pairs']} paired runs")
    return 0


def cmd_tubes(args) -> int:
    from .plan.document import PlanRequest
    from .planning.pipeline import warm_up
    from .study import parse_tubes, select_tube

    entry, target = _trajectory(args)
    warm_up()
    req = PlanRequest(args.input, entry, target, segment=args.segment, label=args.label, voxel_size=args.voxel_size,
                      margin_mm=args.margin)
    rows, best = select_tube(req, parse_tubes(args.radii))
    print(f"{'tube':<16}{'r mm':>6}{'reachable':>11}{'coverage':>10}{'distR3 mm':>11}{'waypoints':>11}")
    for r in rows:
        print(f"{r['tube']:<16}{r['r_mm']:6.2f}{100 * r['reachable_fraction']:10.1f}%{100 * r['coverage']:9.1f}%"
              f"{r['dist_r3']:11.0f}{r['waypoints']:11d}")
    print(f"recommended: {best['tube']} (largest coverage, then the shortest tip path)")
    return 0


# ------------------------------------------------------------ procedure ---
def cmd_procedure(args) -> int:
    from .postop.procedure import run_procedure

    planners = _planners(args.planner)
    req = _request(args, planners[0])
    proc = run_procedure(req, args.out, args.rounds, args.stop_ml, args.shift, args.min_removed, args.moved_scanner,
                         args.seed, progress=lambda s: print(s, file=sys.stderr, flush=True))
    print(f"{'round':>5} {'planner':<11}{'waypoints':>10}{'executed':>9}{'removed ml':>11}{'residual ml':>12}"
          f"{'on new CT':>10}{'reachable ml':>13}{'model min':>10}")
    print(f"{0:>5} {'':<11}{'':>10}{'':>9}{'':>11}{proc.hematoma_ml:12.2f}")
    for r in proc.rounds:
        print(f"{r.round:>5} {r.planner:<11}{r.waypoints:10d}{r.executed:9d}{r.removed_ml:11.2f}{r.residual_ml:12.2f}"
              f"{r.measured_residual_ml:10.2f}{r.reachable_residual_ml:13.2f}{r.duration_min:10.1f}")
    print(f"stopped: {proc.stop_reason}")
    print(f"wrote {Path(args.out) / 'rounds.csv'}, {Path(args.out) / 'procedure.json'}, {Path(args.out) / 'residual.png'} "
          "and round*/ (plan, journal, post-op scan, comparison)")
    return 0


# -------------------------------------------------------------- margins ---
def cmd_margins(args) -> int:
    from .margins import margin_tradeoff, write_margins
    from .plan.document import PlanRequest

    try:
        margins = [float(v) for v in args.margins.split(",") if v.strip()]
    except ValueError:
        raise VCPPError(f"--margins must be numbers of mm separated by commas, got {args.margins!r}") from None
    entry, target = _trajectory(args)
    req = PlanRequest(args.input, entry, target, robot=_robot(args), segment=args.segment, label=args.label,
                      component=args.component, voxel_size=args.voxel_size, margin_method=args.margin_method,
                      body=args.body, standoff=args.standoff, avoid=args.avoid, avoid_files=args.avoid_file,
                      clearance_mm=args.clearance, aspiration_radius_mm=args.aspiration_radius)
    rows = margin_tradeoff(req, margins)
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

    from .plan.document import PlannerParams, PlanRequest
    from .progress import ProgressReporter
    from .study import parse_tubes
    from .trajectory import search, write_search
    from .workflows import plan_and_write

    if args.entry is None and not args.entry_region:
        raise VCPPError("give the reference entry point --entry R,A,S (the cone is around it), or --entry-region FILE")
    if args.best < 0:
        raise VCPPError(f"--plans must be 0 or more, got {args.best}")
    from .atomic import check_output_folder

    check_output_folder(args.out, args.force)  # before the search, not after it
    target = args.target
    tubes = parse_tubes(args.tubes)
    # the reference trajectory: the given entry (or the centre of the entry region) to the target
    # (or, with 'auto', to the point deepest inside the hematoma)
    tgt = target
    if target == "auto":
        from .trajectory import deepest_point
        from .volume.io import load_hematoma

        tgt = tuple(deepest_point(load_hematoma(args.input, args.segment, args.label, args.voxel_size,
                                                args.component).grid))
    if args.entry is not None:
        entry = args.entry
    else:
        from .volume.markups import read_control_points

        entry = tuple(read_control_points(args.entry_region)[1].mean(axis=0))
    req = PlanRequest(args.input, entry, tgt,
                      robot=_robot(args) if (args.tube or args.radius) else _robot_named(tubes[0]),
                      segment=args.segment, label=args.label, component=args.component, voxel_size=args.voxel_size,
                      margin_mm=args.margin, margin_method=args.margin_method, avoid=args.avoid,
                      avoid_files=args.avoid_file, clearance_mm=args.clearance,
                      aspiration_radius_mm=args.aspiration_radius)
    report = ProgressReporter()
    res = search(req, target, args.entry_region, args.cone, args.candidates, tubes,
                 progress=lambda d, n, w: report.update(d, n, w))
    report.close()
    files = write_search(res, args.out, args.best)
    ok = res.best
    print(f"{len(res.candidates)} candidates ({sum(c.status != 'ok' for c in res.candidates)} refused) scored in "
          f"{res.seconds:.1f} s; {res.hematoma_ml:.1f} ml hematoma, target {np.round(res.target_ras, 1).tolist()}")
    print(f"{'rank':>4} {'tube':<8}{'from ref.':>10}{'reachable':>10}{'residual ml':>12}{'removed':>9}")
    for i, c in enumerate(ok[:max(args.best, 5)]):
        print(f"{i + 1:>4} {c.tube:<8}{c.angle_deg:9.1f}°{c.reachable_voxels:10d}{c.residual_ml:12.2f}"
              f"{100 * c.covered_ml / res.hematoma_ml:8.1f}%")
    if res.reference is not None and res.reference.status == "ok" and ok:
        gain = res.reference.residual_ml - ok[0].residual_ml
        print(f"the given trajectory leaves {res.reference.residual_ml:.2f} ml; the best {ok[0].residual_ml:.2f} ml "
              f"({gain:+.2f} ml less)")
    for i, c in enumerate(ok[:args.best]):
        preq = replace(req, entry_ras=tuple(c.entry_ras), target_ras=tuple(c.target_ras), robot=_robot_named(c.tube),
                       params=PlannerParams(planner=args.planner))
        made = plan_and_write(preq, [args.planner], Path(args.out) / f"plan_{i + 1}", replace_existing=True)
        m = made.results[0].metrics
        print(f"plan {i + 1}: {m['waypoints']} waypoints, about {m['est_time_min']:.0f} min, predicted residual "
              f"{m['residual_ml']:.2f} ml ({res.hematoma_ml * (1 - m['swept_coverage_in_margin']):.2f} ml counting only "
              f"what is swept with the tip inside the margin); "
              f"wrote {made.files[0]['plan']}")
    print(f"wrote {', '.join(str(f) for f in files.values())}")
    return 0


def _robot_named(tube: str):
    from .robot.kinematics import resolve_robot

    return resolve_robot(tube)


# -------------------------------------------------------------- execute ----
def cmd_execute(args) -> int:
    import signal

    from .link.execution import PlanExecution
    from .progress import ProgressReporter

    bar = ProgressReporter(enabled=not args.quiet, quiet_s=0.0)

    def show(ev):
        if ev.kind == "reached":
            bar.update(ev.reached, ev.total, f"waypoints  swept {100 * ev.coverage:5.1f} %  left "
                       + ("--:--" if not np.isfinite(ev.eta_s) else f"{int(ev.eta_s // 60):02d}:{int(ev.eta_s % 60):02d}"))
        elif ev.kind in ("reconnecting", "phase") and not args.quiet:
            bar.close()
            print(f"{ev.kind}: {ev.message}", file=sys.stderr, flush=True)

    ex = PlanExecution(args.plan, args.host, args.port, journal=args.journal, resume=args.resume, window=args.window,
                       connect_timeout=args.timeout, callback=show, header_version=2 if args.igtl_v2 else 1,
                       protocol=args.protocol)
    interrupted = []

    def on_sigint(signum, frame):
        # Ctrl-C: STOP (or EMERGENCY) goes out from the execution thread, which then waits for the
        # robot's STATUS and writes the journal; this process waits for that before it exits
        if not interrupted:
            print(f"\nvcpp: interrupted: sending {'EMERGENCY' if args.emergency else 'STOP'} to the robot...",
                  file=sys.stderr, flush=True)
        interrupted.append(signum)
        ex.stop(emergency=args.emergency)

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        ex.start()
        while ex.wait(0.2) is None:
            pass
    finally:
        # the command's work is done (or refused): as a program, a late Ctrl-C changes nothing now;
        # called as a function, the caller's handler is back
        signal.signal(signal.SIGINT, signal.SIG_IGN if argv is None else previous)
    bar.close()
    r = ex.report
    link = {"stream": "streaming extension", "brp": "plain BRP"}.get(r.protocol, "no session")
    print(f"{r.outcome}: {r.reached} of {r.total} waypoints executed (last index {r.last_index}), "
          f"{r.reconnects} reconnection(s), {link}{': ' + r.message if r.message else ''}")
    if interrupted or r.outcome == "stopped":
        return 130
    return 0 if r.outcome == "done" else 3


def cmd_clear_emergency(args) -> int:
    from .link.protocol import STATUS_OK, Connection, command
    from .link.igtl import StatusMessage

    try:
        conn = Connection.connect(args.host, args.port, args.timeout)
    except OSError as exc:
        raise VCPPError(f"cannot reach the robot controller at {args.host}:{args.port} ({exc})") from None
    try:
        conn.send(command(1, "START_UP"))
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            m = conn.recv(0.2)
            if isinstance(m, StatusMessage) and m.device_name == "START_UP":
                if m.code != STATUS_OK:
                    raise VCPPError(f"the controller did not clear the emergency stop: {m.error_name} {m.status_string}")
                print(f"the emergency stop of the robot at {args.host}:{args.port} is cleared; it is in START_UP. "
                      "Resume with vcpp execute --resume.")
                return 0
        raise VCPPError(f"no answer from the controller at {args.host}:{args.port} within {args.timeout:g} s")
    finally:
        conn.close()


def cmd_controller(args) -> int:
    from .link.controller import Faults, run_controller
    from .robot.kinematics import resolve_robot

    robot = resolve_robot(None if args.radius else args.tube, args.radius)
    faults = Faults(args.drop_every, args.stall_after, args.stall_seconds, args.corrupt_sent, args.refuse,
                    args.startup_error, args.hardware_error_after)
    run_controller(args.host, args.port, robot, args.time_scale, args.log, faults, args.state)
    return 0


# ----------------------------------------------------------------- main ----
class _HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Adds "(default: X)" to every option that has a default worth saying."""

    def _get_help_string(self, action):
        text = action.help or ""
        d = action.default
        if "%(default)" in text or d is None or d is False or d == [] or d is argparse.SUPPRESS or not action.option_strings:
            return text
        shown = " ".join(map(str, d)) if isinstance(d, (list, tuple)) else d
        return f"{text} (default: {shown})"


def _add_planner(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", type=float, nargs=3, default=list(defaults.WEIGHTS), metavar=("W1", "W2", "W3"),
                   help="cost weights of beta1, beta2, alpha, Eq. (10)")
    p.add_argument("--shells", type=int, default=defaults.SHELLS, help="number of spherical shells N of VCPP")
    p.add_argument("--jump", type=float, default=defaults.JUMP_MM,
                   help="tip jump (mm) above which a move goes through sheathed vias")
    p.add_argument("--seed", type=int, default=defaults.SEED, help="seed of the random tie-breaking")
    p.add_argument("--start", type=_triple, help="start tip point R,A,S mm (default: the voxel nearest the centroid)")
    p.add_argument("--final", type=_triple, help="final tip point R,A,S mm (optional)")
    p.add_argument("--aspiration-radius", type=float, default=defaults.ASPIRATION_RADIUS_MM,
                   help="radius (mm) the suction clears around the tip path")
    p.add_argument("--tube-at", type=int, action="append",
                   help="waypoint index to draw the tube at in path.vtp (repeatable; default the first and last)")
    p.add_argument("--out", required=True, help="output folder (created if needed)")
    p.add_argument("--force", action="store_true", help="replace an earlier plan's output folder at --out")


def _planner_help() -> str:
    return "; ".join(f"{n}: {planner_summary(n)}" for n in planner_names())


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vcpp", description="3-D volume coverage path planning for robotic ICH evacuation",
                                 epilog=EXIT_CODES, formatter_class=_HelpFormatter)
    ap.add_argument("--version", action="version", version=f"vcpp {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    def command(name: str, help: str) -> argparse.ArgumentParser:
        return sub.add_parser(name, help=help, description=help, epilog=EXIT_CODES, formatter_class=_HelpFormatter)

    p = command("info", "volume, grid, margin and reachability of a hematoma")
    _add_input(p)
    _add_robot(p)
    p.add_argument("--aspiration-radius", type=float, default=defaults.ASPIRATION_RADIUS_MM,
                   help="radius (mm) the suction clears, for the predicted removal")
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
    _add_input(p)
    _add_robot(p)
    p.add_argument("--planner", default=defaults.PLANNER,
                   help=f"a planner, a comma-separated list, 'both' (vcpp,layered) or 'all'. {_planner_help()}")
    _add_planner(p)
    p.set_defaults(func=cmd_plan)

    p = command("compare-planners", "VCPP and the layer-by-layer baseline side by side")
    _add_input(p)
    _add_robot(p)
    _add_planner(p)
    p.set_defaults(func=cmd_compare_planners)

    p = command("compare", "pre- vs post-operative segmentation: removed, remaining, outside (segments + report)")
    p.add_argument("--pre", required=True, help="pre-operative segmentation (any input format)")
    p.add_argument("--post", required=True, help="post-operative segmentation (any input format, any grid)")
    p.add_argument("--plan", help="the plan.json that was executed (adds planned coverage)")
    p.add_argument("--journal", help="the execution journal (adds the duration)")
    p.add_argument("--transform", help="registration POST RAS -> PRE RAS: a 4x4 matrix text file or an ITK .tfm/.txt")
    p.add_argument("--segment", help="segment (name or ID) of the pre-op file")
    p.add_argument("--post-segment", help="segment (name or ID) of the post-op file")
    p.add_argument("--label", type=int, help="label value of the pre-op labelmap")
    p.add_argument("--post-label", type=int, help="label value of the post-op labelmap")
    p.add_argument("--voxel-size", type=float, default=defaults.VOXEL_SIZE_MM,
                   help="voxel size of the pre-op lattice in mm (the plan's, with --plan)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_compare)

    p = command("simulate", "simulated aspiration of a plan: write a synthetic post-op segmentation")
    p.add_argument("plan", help="plan.json")
    p.add_argument("--radius", type=float, default=defaults.ASPIRATION_RADIUS_MM,
                   help="aspiration radius around the tip path in mm")
    p.add_argument("--upto", type=int, help="simulate only up to this waypoint index (a procedure stopped mid-plan)")
    p.add_argument("--same-grid", action="store_true", help="write on the planning grid instead of a new oblique scan grid")
    p.add_argument("--out", required=True, help="output .seg.nrrd")
    p.set_defaults(func=cmd_simulate)

    p = command("replan", "plan the residual hematoma from the robot's current configuration")
    p.add_argument("--post", required=True, help="post-operative segmentation")
    p.add_argument("--plan", required=True, help="the original plan.json (entry frame, tube, parameters)")
    p.add_argument("--journal", help="execution journal: the robot is at its last reached waypoint")
    p.add_argument("--q", type=_triple, help="the robot's configuration as --q=BETA1,BETA2,ALPHA (mm, mm, rad; write it with = since the values are negative)")
    p.add_argument("--transform", help="registration POST RAS -> PRE RAS: a 4x4 matrix text file or an ITK .tfm/.txt")
    p.add_argument("--segment", help="segment (name or ID) of the post-op file")
    p.add_argument("--label", type=int, help="label value of the post-op labelmap")
    p.add_argument("--body", choices=["original+residual", "residual"], default="original+residual",
                   help="where the tube may be: the original hematoma plus the residual, or the residual only")
    p.add_argument("--cavity-segment", help="the evacuated cavity as a segment of the post-op file: the margin is kept "
                   "from brain around the residual and the cavity (default: the cavity derived from pre/post)")
    p.add_argument("--cavity", help="the cavity as a file of its own (any input format)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_replan)

    p = command("study", "batch simulation study: cases x entries x tubes x planners, with figures")
    p.add_argument("cases", help="folder of hematoma files, or 'phantoms' for the seven shipped cases")
    p.add_argument("--entries", type=int, default=10, help="random entry paths per case (at least 1)")
    p.add_argument("--radii", default="17,19,21,23", help="tubes: radii in mm, names, or FROM:TO:STEP")
    p.add_argument("--planners", default="vcpp,layered", help=f"comma-separated planners, or 'all'. {_planner_help()}")
    p.add_argument("--seed", type=int, default=defaults.SEED, help="seed of the entry paths and the tie-breaking")
    p.add_argument("--margin", type=float, default=defaults.MARGIN_MM, help="safety margin in mm")
    p.add_argument("--voxel-size", type=float, default=defaults.VOXEL_SIZE_MM, help="isotropic voxel size in mm")
    p.add_argument("--workers", type=int, help="local processes (default: all cores)")
    p.add_argument("--scheduler", help="address of an existing Dask distributed scheduler (tcp://host:8786)")
    p.add_argument("--out", required=True, help="output folder (a new one, or a study's own to resume it)")
    p.set_defaults(func=cmd_study)

    p = command("tubes", "compare the tubes of a set on one case and recommend one")
    _add_input(p)
    _add_robot(p)
    p.add_argument("--radii", default="17,19,21,23,paper-physical", help="tubes: radii in mm, names, or FROM:TO:STEP")
    p.set_defaults(func=cmd_tubes)

    p = command("procedure", "the simulated intraoperative loop: plan, execute, aspirate, new CT, compare, re-plan")
    _add_input(p)
    _add_robot(p)
    p.add_argument("--planner", default="aspiration", help=f"planner of every round. {_planner_help()}")
    p.add_argument("--rounds", type=int, default=4, help="rounds at most")
    p.add_argument("--stop-ml", type=float, default=defaults.RESIDUAL_TARGET_ML, help="stop when the residual is at most this (ml)")
    p.add_argument("--min-removed", type=float, default=0.5, help="stop when a round removes less than this (ml)")
    p.add_argument("--shift", type=float, default=0.0, help="brain-shift model: the share of the cavity that closes "
                   "after each round (0-0.9; a model to exercise the loop, not a prediction)")
    p.add_argument("--moved-scanner", action="store_true", help="write each new CT in a scanner frame of its own, "
                   "with the registration (post_to_pre.txt) the comparison and re-plan use")
    _add_planner(p)
    p.set_defaults(func=cmd_procedure)

    p = command("margins", "predicted removal and residual for each safety margin (what each millimetre costs)")
    _add_input(p)
    _add_robot(p)
    p.add_argument("--margins", default="1,2,3,4,5", help="margins to compare, mm, comma-separated")
    p.add_argument("--aspiration-radius", type=float, default=defaults.ASPIRATION_RADIUS_MM,
                   help="radius (mm) the suction clears around the tip")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_margins)

    p = command("trajectory", "rank candidate trajectories and tubes by the residual they leave; plan the best")
    _add_input(p)
    _add_robot(p, target_auto=True)
    p.add_argument("--entry-region", help="a markups file whose control points are the candidate entry points")
    p.add_argument("--cone", type=float, default=30.0, help="candidate directions within this many degrees of the "
                   "reference trajectory (--entry -> target)")
    p.add_argument("--candidates", type=int, default=50, help="candidate directions (each with every tube)")
    p.add_argument("--tubes", default=defaults.TUBE, help="tubes to try: radii in mm, names, or FROM:TO:STEP")
    p.add_argument("--aspiration-radius", type=float, default=defaults.ASPIRATION_RADIUS_MM,
                   help="radius (mm) the suction clears around the tip")
    p.add_argument("--plans", dest="best", type=int, default=3, help="full plans (and markups lines) for the best N")
    p.add_argument("--planner", default="aspiration", help=f"planner of those plans. {_planner_help()}")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--force", action="store_true", help="replace an earlier search's output folder at --out")
    p.set_defaults(func=cmd_trajectory)

    p = command("execute", "send a plan to the robot controller over OpenIGTLink and monitor it")
    p.add_argument("plan", help="plan.json")
    p.add_argument("--host", default=defaults.HOST, help="the controller's address")
    p.add_argument("--port", type=int, default=defaults.PORT, help="the controller's OpenIGTLink port")
    p.add_argument("--timeout", type=float, default=defaults.CONNECT_TIMEOUT_S, help="connect timeout in s")
    p.add_argument("--window", type=int, default=defaults.WINDOW, help="waypoints in flight at most")
    p.add_argument("--journal", help="journal file (JSON lines) recording every reached waypoint")
    p.add_argument("--resume", action="store_true", help="continue the execution recorded in --journal")
    p.add_argument("--emergency", action="store_true", help="Ctrl-C sends EMERGENCY (latched) instead of STOP")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--igtl-v2", action="store_true", help="send OpenIGTLink header version 2")
    p.add_argument("--protocol", choices=("auto", "stream", "brp"), default="auto",
                   help="auto: the streaming extension when the controller announces it, plain BRP otherwise; "
                   "stream: require the extension; brp: plain BRP (one TARGETING + TGT_ + MOVE_TO_TARGET per waypoint)")
    p.set_defaults(func=cmd_execute)

    p = command("clear-emergency", "clear a latched emergency stop (an operator's decision: check the patient and "
                "the robot first); the robot goes to START_UP")
    p.add_argument("--host", default=defaults.HOST, help="the controller's address")
    p.add_argument("--port", type=int, default=defaults.PORT, help="the controller's OpenIGTLink port")
    p.add_argument("--timeout", type=float, default=defaults.CONNECT_TIMEOUT_S, help="seconds to wait for the answer")
    p.set_defaults(func=cmd_clear_emergency)

    p = command("controller", "run the simulated actuator controller: an OpenIGTLink server speaking BRP and the "
                "vcpp streaming extension")
    p.add_argument("--host", default=defaults.HOST, help="address to bind")
    p.add_argument("--port", type=int, default=defaults.PORT, help="port to listen on")
    p.add_argument("--tube", default=defaults.TUBE, help="the robot's tube: paper-physical, r17, r19, r21, r23")
    p.add_argument("--radius", type=float, help="a simulation tube of this radius in mm instead of --tube")
    p.add_argument("--time-scale", type=float, default=1.0, help="x real motion time; 0 = arrive at once")
    p.add_argument("--log", help="JSON-lines log of every message received and waypoint reached")
    p.add_argument("--state", help="file where the controller keeps the joints and each plan's last reached waypoint, "
                   "saved before each REACHED: a restarted controller goes on from it, as a robot with encoders")
    p.add_argument("--drop-every", type=int, default=0, help="fault: close the connection after every N messages (0: never)")
    p.add_argument("--stall-after", type=int, default=0, help="fault: stop answering after N messages ... (0: never)")
    p.add_argument("--stall-seconds", type=float, default=3.0, help="... for this many seconds")
    p.add_argument("--corrupt-sent", type=int, default=0, help="fault: corrupt the Nth message sent (0: none)")
    p.add_argument("--refuse", type=int, default=-1, help="fault: refuse the target with this waypoint index (-1: none)")
    p.add_argument("--startup-error", action="store_true", help="fault: START_UP answers NOT_READY (hardware not present)")
    p.add_argument("--hardware-error-after", type=float, default=0.0,
                   help="fault: the actuators fail this many seconds into the first move (0: never)")
    p.set_defaults(func=cmd_controller)

    p = command("demo", "plan a shipped phantom with the three planners, simulate a partial procedure, compare and re-plan")
    p.add_argument("--case", default="case3", help="shipped phantom case1 .. case7")
    p.add_argument("--tube", default=defaults.TUBE, help="tube")
    p.add_argument("--seed", type=int, default=defaults.SEED, help="seed of the tie-breaking")
    p.add_argument("--out", default="vcpp-demo", help="output folder")
    p.set_defaults(func=cmd_demo)
    return ap


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    interrupted = []
    previous = signal.getsignal(signal.SIGINT)

    def on_sigint(signum, frame):
        # remember Ctrl-C: one arriving inside an import surfaces as an ImportError, not a KeyboardInterrupt
        interrupted.append(signum)
        raise KeyboardInterrupt

    if previous is signal.default_int_handler:
        signal.signal(signal.SIGINT, on_sigint)
    try:
        return int(args.func(args) or 0)
    except KeyboardInterrupt:
        print("vcpp: interrupted", file=sys.stderr)
        return 130
    except OutputExistsError as exc:
        print(f"vcpp: error: {exc} (--force replaces it)", file=sys.stderr)
        return 2
    except VCPPError as exc:
        print(f"vcpp: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the file system said no (an output path that is a file, no permission, disk full)
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"vcpp: error: {exc.strerror or exc}{where}: check the paths and permissions", file=sys.stderr)
        return 2
    except Exception:
        if interrupted:
            print("vcpp: interrupted", file=sys.stderr)
            return 130
        raise
    finally:
        # the command's work is done (or refused): as a program, a late Ctrl-C changes nothing now;
        # called as a function, the caller's handler is back
        signal.signal(signal.SIGINT, signal.SIG_IGN if argv is None else previous)


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
