"""The ``vcpp`` command line.

Every user error ends with one line ``vcpp: error: ...`` and exit code 2; no
traceback, and no partial output file (all writers are atomic).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

from . import __version__
from .errors import VCPPError

PHANTOM_DIR = Path(__file__).resolve().parents[2] / "Resources" / "Phantoms"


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
    p.add_argument("--component", default="largest", help="disconnected pieces: largest (default), all, or a piece number")
    p.add_argument("--voxel-size", type=float, default=1.0, help="isotropic voxel size in mm (default 1, the paper's)")
    p.add_argument("--margin", type=float, default=5.0, help="safety margin in mm (default 5, the paper's)")
    p.add_argument("--margin-method", choices=["distance", "centroid"], default="distance",
                   help="distance-transform erosion (default) or the paper's centroid shrink, Eq. (1)")


def _add_robot(p: argparse.ArgumentParser) -> None:
    p.add_argument("--entry", type=_triple, help="entry point on the skull, R,A,S mm")
    p.add_argument("--target", type=_triple, help="a target point along the trajectory, R,A,S mm")
    p.add_argument("--trajectory", help="a Slicer markups line (.mrk.json): entry, target (instead of --entry/--target)")
    p.add_argument("--radius", type=float, help="curved tube radius in mm (Lc = r*pi, Ls1 = Ls2 = 160)")
    p.add_argument("--tube", help="a named tube: paper-physical, r17, r19, r21, r23 (default r17)")
    p.add_argument("--standoff", type=float, default=0.0, help="front plate to entry point distance in mm")
    p.add_argument("--body", choices=["hematoma", "shrunk"], default="hematoma",
                   help="volume the tube body must stay in (default the hematoma; tips always in the shrunk one)")
    p.add_argument("--avoid", action="append", default=[], help="segment of the same file to avoid (repeatable)")
    p.add_argument("--avoid-file", action="append", default=[], help="a labelmap file of a structure to avoid (repeatable)")
    p.add_argument("--clearance", type=float, default=1.0, help="clearance from avoided structures in mm (default 1)")


def _robot(args):
    from .robot import robot_by_name, robot_with_radius

    if args.radius is not None and args.tube:
        raise VCPPError("give either --radius or --tube, not both")
    if args.radius is not None:
        return robot_with_radius(args.radius)
    return robot_by_name(args.tube or "r17")


def _trajectory(args, required: bool = True):
    from .markups import read_trajectory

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


def _request(args, planner: str = "vcpp"):
    from .pipeline import PlanRequest
    from .planner import PlannerParams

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
    from .margin import apply_margin
    from .volume_io import load_hematoma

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
    traj = _trajectory(args, required=False)
    if traj is not None:
        from .entry import EntryFrame
        from .reachability import build_workspace, compute_reachability
        from .pipeline import PlanRequest, load_obstacles

        req = PlanRequest(args.input, traj[0], traj[1], segment=args.segment, voxel_size=args.voxel_size,
                          avoid=args.avoid, avoid_files=args.avoid_file, clearance_mm=args.clearance)
        ws = build_workspace(g, mr, _robot(args), EntryFrame.from_points(*traj, args.standoff), args.body,
                             load_obstacles(req))
        reach = compute_reachability(ws)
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
    if traj is not None:
        print(f"reachable        {info['reachable_voxels']} voxels = {100 * info['reachable_fraction']:.1f} % of the hematoma")
        for k, v in info["unreachable"].items():
            print(f"  unreachable    {k}: {v}")
    return 0


# -------------------------------------------------------------- phantom ----
def cmd_phantom(args) -> int:
    from .phantoms import make_phantom, write_phantom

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
    ("visits", "visits", str),
    ("via_points", "intermediate configurations", str),
    ("dist_q", "distQ (sum |dq|)", lambda v: f"{v:.1f}"),
    ("cost_sum", "weighted cost sum", lambda v: f"{v:.1f}"),
    ("dist_r3", "distR3 tip path (mm)", lambda v: f"{v:.1f}"),
    ("est_time_s", "estimated execution (min)", lambda v: f"{v / 60:.1f}"),
    ("swept_coverage", "swept coverage (aspiration radius)", lambda v: f"{100 * v:.1f} %"),
    ("predicted_residual_ml", "predicted residual (ml)", lambda v: f"{v:.2f}"),
    ("planning_time_s", "planning time (s)", lambda v: f"{v:.3f}"),
]


def print_metrics(results: list, names: list[str]) -> None:
    width = 36
    print(f"{'metric':<{width}}" + "".join(f"{n:>14}" for n in names))
    for key, label, fmt in METRIC_ROWS:
        print(f"{label:<{width}}" + "".join(f"{fmt(r.metrics[key]):>14}" for r in results))
    for r in results:
        if not r.metrics["residual_within_target"]:
            print(f"{r.plan.params.planner}: predicted residual {r.metrics['predicted_residual_ml']:.1f} ml is above the "
                  f"clinical target of {r.metrics['residual_target_ml']:g} ml")


def cmd_plan(args) -> int:
    from .pipeline import plan_prepared, prepare
    from .plan_files import write_outputs
    from .planner import PlannerParams
    from .render import plot_plans

    from .checks import warm_up

    planners = ["vcpp", "layered"] if args.planner == "both" else [args.planner]
    request = _request(args, planners[0])
    warm_up()  # load the compiled kernels before the clock starts
    prep = prepare(request)
    results = []
    for name in planners:
        params = PlannerParams(**{**request.params.__dict__, "planner": name})
        results.append(plan_prepared(request, prep, params))
    for w in results[0].warnings:
        print(f"warning: {w}", file=sys.stderr)
    out = Path(args.out)
    for r in results:
        prefix = f"{r.plan.params.planner}_" if len(results) > 1 else ""
        files = write_outputs(r, out, tube_at=args.tube_at, picture=len(results) == 1, prefix=prefix)
        for note in r.plan.notes:
            print(f"note ({r.plan.params.planner}): {note}")
        print(f"wrote {', '.join(str(f) for f in files.values())}")
    if len(results) > 1:
        plot_plans(out / "planners.png", results, titles=planners)
        print(f"wrote {out / 'planners.png'}")
    print_metrics(results, planners)
    if len(results) == 2:
        ratio = results[0].metrics["dist_q"] / results[1].metrics["dist_q"] if results[1].metrics["dist_q"] else float("nan")
        print(f"distQ ratio VCPP / layered: {ratio:.3f}")
    return 0


def cmd_compare_planners(args) -> int:
    args.planner = "both"
    return cmd_plan(args)


# ----------------------------------------------------------------- demo ----
def cmd_demo(args) -> int:
    from .margin import apply_margin
    from .markups import read_trajectory
    from .plan_files import write_outputs
    from .volume_io import load_hematoma

    case = PHANTOM_DIR / f"{args.case}.seg.nrrd"
    if not case.exists():
        raise VCPPError(f"demo case {case} is missing: reinstall VCPP from its source tree")
    entry, target = read_trajectory(PHANTOM_DIR / f"{args.case}.trajectory.mrk.json")
    out = Path(args.out)
    print(f"VCPP demo on the shipped phantom {case.name}; results go to {out.resolve()}")
    lv = load_hematoma(case)
    mr = apply_margin(lv.grid, 5.0)
    print(f"hematoma {lv.grid.volume_ml:.2f} ml ({lv.grid.voxels} voxels of 1 mm), source {lv.source_volume_ml:.2f} ml;"
          f" after the 5 mm margin {mr.volume_after_ml:.2f} ml ({mr.grid.voxels} voxels, {mr.components} piece(s))")
    ns = argparse.Namespace(
        input=str(case), segment=None, label=None, component="largest", voxel_size=1.0, margin=5.0,
        margin_method="distance", entry=tuple(entry), target=tuple(target), trajectory=None, radius=None,
        tube=args.tube, standoff=0.0, body="hematoma", avoid=[], avoid_file=[], clearance=1.0, weights=[0.7, 0.15, 0.15],
        shells=10, jump=15.0, seed=args.seed, start=None, final=None, aspiration_radius=2.0, planner="both",
        out=str(out), tube_at=None,
    )
    rc = cmd_plan(ns)
    if rc:
        return rc
    # the loop after the new CT: simulated aspiration of the VCPP plan, stopped a quarter of the way
    from .aspiration import aspirate, tip_path_ras, write_scan
    from .comparison import compare, format_report, write_comparison
    from .plan_files import load_plan
    from .replan import replan

    doc = load_plan(out / "vcpp_plan.json")
    upto = int(0.25 * (len(doc["waypoints"]) - 1))
    post_path = out / "post_op.seg.nrrd"
    write_scan(post_path, aspirate(lv.grid, tip_path_ras(doc, upto), 2.0))
    print(f"\nsimulated procedure: 2 mm aspiration along the tip path up to waypoint {upto}, "
          f"post-op scan on an oblique grid: {post_path}")
    cmp = compare(case, post_path, doc)
    write_comparison(cmp, out)
    print("Table I style report (pre vs simulated post-op):")
    print(format_report(cmp.report()))
    rr = replan(doc, post_path, np.array(doc["waypoints"][upto]["q"]))
    print(rr.message)
    if rr.status == "planned":
        files = write_outputs(rr.result, out, prefix="replan_", picture=True)
        ch = rr.changes
        print(f"re-plan from waypoint {upto}: {ch['new_waypoints']} waypoints, tip path {ch['new_dist_r3_mm']:.0f} mm, "
              f"reachable {100 * ch['reachable_fraction_of_residual']:.1f} % of the residual; wrote {files['plan']}")
    return 0


# ----------------------------------------------- compare, simulate, replan --
def _transform(args):
    from .comparison import read_transform

    return read_transform(args.transform) if getattr(args, "transform", None) else None


def cmd_compare(args) -> int:
    from .comparison import compare, format_report, write_comparison
    from .plan_files import load_plan

    doc = load_plan(args.plan) if args.plan else None
    cmp = compare(args.pre, args.post, doc, _transform(args), args.segment, args.post_segment, args.label,
                  args.post_label, args.voxel_size, args.journal)
    files = write_comparison(cmp, args.out)
    print(format_report(cmp.report()))
    print(f"wrote {', '.join(str(f) for f in files.values())}")
    return 0


def cmd_simulate(args) -> int:
    from .aspiration import aspirate, tip_path_ras, write_scan
    from .plan_files import load_plan
    from .volume_io import load_hematoma

    doc = load_plan(args.plan)
    inp = doc["inputs"]
    pre = load_hematoma(inp["input"], inp.get("segment"), inp.get("label"), float(inp.get("voxel_size_mm", 1.0)),
                        inp.get("component") or "largest")
    post = aspirate(pre.grid, tip_path_ras(doc, args.upto), args.radius)
    write_scan(args.out, post, oblique=not args.same_grid)
    print(f"simulated aspiration (radius {args.radius:g} mm) of {pre.grid.volume_ml:.2f} ml: {post.volume_ml:.2f} ml "
          f"left; wrote {args.out}{'' if args.same_grid else ' on an oblique 0.6 x 0.6 x 3 mm grid'}")
    return 0


def cmd_replan(args) -> int:
    from .plan_files import load_plan, write_outputs
    from .replan import current_q_from_journal, replan

    doc = load_plan(args.plan)
    if args.q is not None and args.journal:
        raise VCPPError("give either --journal or --q, not both")
    if args.q is not None:
        q = np.array(args.q, float)
    elif args.journal:
        q = current_q_from_journal(args.journal, doc)
    else:
        raise VCPPError("where is the robot? give --journal (the execution journal) or --q BETA1,BETA2,ALPHA")
    from .checks import warm_up

    warm_up()
    rr = replan(doc, args.post, q, args.segment, args.label, _transform(args), args.body)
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
    planners = [p.strip() for p in args.planners.split(",") if p.strip()]
    for p in planners:
        if p not in ("vcpp", "layered"):
            raise VCPPError(f"unknown planner '{p}': use vcpp and/or layered")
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
    from .pipeline import PlanRequest
    from .study import parse_tubes, select_tube
    from .checks import warm_up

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


# -------------------------------------------------------------- execute ----
def cmd_execute(args) -> int:
    from .robot_link import PlanExecution, format_progress

    def show(ev):
        if ev.kind == "reached":
            if not args.quiet:
                print("\r" + format_progress(ev), end="", file=sys.stderr, flush=True)
        elif ev.kind in ("reconnecting", "phase") and not args.quiet:
            print(f"\r{ev.kind}: {ev.message}" + " " * 20, file=sys.stderr, flush=True)

    ex = PlanExecution(args.plan, args.host, args.port, journal=args.journal, resume=args.resume, window=args.window,
                       connect_timeout=args.timeout, callback=show, header_version=2 if args.igtl_v2 else 1)
    ex.start()
    try:
        while ex.wait(0.2) is None:
            pass
    except KeyboardInterrupt:
        ex.stop(emergency=args.emergency)
        ex.wait()
    r = ex.report
    print(file=sys.stderr)
    print(f"{r.outcome}: {r.reached} of {r.total} waypoints executed (last index {r.last_index}), "
          f"{r.reconnects} reconnection(s){': ' + r.message if r.message else ''}")
    return 0 if r.outcome == "done" else (130 if r.outcome == "stopped" else 3)


def cmd_controller(args) -> int:
    from .controller import Faults, run_controller
    from .robot import robot_by_name, robot_with_radius

    robot = robot_with_radius(args.radius) if args.radius else robot_by_name(args.tube)
    faults = Faults(args.drop_every, args.stall_after, args.stall_seconds, args.corrupt_sent, args.refuse)
    run_controller(args.host, args.port, robot, args.time_scale, args.log, faults)
    return 0


# ----------------------------------------------------------------- main ----
def _add_planner(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", type=float, nargs=3, default=[0.7, 0.15, 0.15], metavar=("W1", "W2", "W3"),
                   help="cost weights of beta1, beta2, alpha (default 0.7 0.15 0.15)")
    p.add_argument("--shells", type=int, default=10, help="number of spherical shells N (default 10)")
    p.add_argument("--jump", type=float, default=15.0, help="tip jump (mm) above which vias are added (default 15)")
    p.add_argument("--seed", type=int, default=0, help="seed of the random tie-breaking (default 0)")
    p.add_argument("--start", type=_triple, help="start tip point R,A,S (default: the centroid)")
    p.add_argument("--final", type=_triple, help="final tip point R,A,S (optional)")
    p.add_argument("--aspiration-radius", type=float, default=2.0, help="radius (mm) cleared around the tip path (default 2)")
    p.add_argument("--tube-at", type=int, action="append", help="waypoint index to draw the tube at in path.vtp (repeatable)")
    p.add_argument("--out", required=True, help="output folder")


def build_parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="vcpp", description="3-D volume coverage path planning for robotic ICH evacuation")
    ap.add_argument("--version", action="version", version=f"vcpp {__version__}")
    sub = ap.add_subparsers(dest="command", required=True)

    p = sub.add_parser("info", help="volume, grid, margin and reachability of a hematoma")
    _add_input(p)
    _add_robot(p)
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.set_defaults(func=cmd_info)

    p = sub.add_parser("phantom", help="write a seeded synthetic hematoma (.seg.nrrd) and its trajectory")
    p.add_argument("--volume", type=float, default=30.0, help="volume in ml (default 30)")
    p.add_argument("--seed", type=int, default=1, help="random seed (default 1)")
    p.add_argument("--name", default="phantom", help="file name stem (default phantom)")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_phantom)

    p = sub.add_parser("plan", help="plan coverage of a hematoma and write the plan files")
    _add_input(p)
    _add_robot(p)
    p.add_argument("--planner", choices=["vcpp", "layered", "both"], default="vcpp")
    _add_planner(p)
    p.set_defaults(func=cmd_plan)

    p = sub.add_parser("compare-planners", help="VCPP and the layer-by-layer baseline side by side")
    _add_input(p)
    _add_robot(p)
    _add_planner(p)
    p.set_defaults(func=cmd_compare_planners)

    p = sub.add_parser("compare", help="pre- vs post-operative segmentation: removed, remaining, outside (segments + report)")
    p.add_argument("--pre", required=True, help="pre-operative segmentation (any input format)")
    p.add_argument("--post", required=True, help="post-operative segmentation (any input format, any grid)")
    p.add_argument("--plan", help="the plan.json that was executed (adds planned coverage)")
    p.add_argument("--journal", help="the execution journal (adds the duration)")
    p.add_argument("--transform", help="registration POST RAS -> PRE RAS: a 4x4 matrix text file or an ITK .tfm/.txt")
    p.add_argument("--segment", help="segment of the pre-op file")
    p.add_argument("--post-segment", help="segment of the post-op file")
    p.add_argument("--label", type=int)
    p.add_argument("--post-label", type=int)
    p.add_argument("--voxel-size", type=float, default=1.0)
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_compare)

    p = sub.add_parser("simulate", help="simulated aspiration of a plan: write a synthetic post-op segmentation")
    p.add_argument("plan", help="plan.json")
    p.add_argument("--radius", type=float, default=2.0, help="aspiration radius around the tip path in mm (default 2)")
    p.add_argument("--upto", type=int, help="simulate only up to this waypoint index (a procedure stopped mid-plan)")
    p.add_argument("--same-grid", action="store_true", help="write on the planning grid instead of a new oblique scan grid")
    p.add_argument("--out", required=True, help="output .seg.nrrd")
    p.set_defaults(func=cmd_simulate)

    p = sub.add_parser("replan", help="plan the residual hematoma from the robot's current configuration")
    p.add_argument("--post", required=True, help="post-operative segmentation")
    p.add_argument("--plan", required=True, help="the original plan.json (entry frame, tube, parameters)")
    p.add_argument("--journal", help="execution journal: the robot is at its last reached waypoint")
    p.add_argument("--q", type=_triple, help="the robot's configuration as --q=BETA1,BETA2,ALPHA (mm, mm, rad; write it with = since the values are negative)")
    p.add_argument("--transform", help="registration POST RAS -> PRE RAS")
    p.add_argument("--segment", help="segment of the post-op file")
    p.add_argument("--label", type=int)
    p.add_argument("--body", choices=["original+residual", "residual"], default="original+residual",
                   help="where the tube may be: the original hematoma plus the residual (default), or the residual only")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_replan)

    p = sub.add_parser("study", help="batch simulation study: cases x entries x tubes x planners, with figures")
    p.add_argument("cases", help="folder of hematoma files, or 'phantoms' for the seven shipped cases")
    p.add_argument("--entries", type=int, default=10, help="random entry paths per case (default 10)")
    p.add_argument("--radii", default="17,19,21,23", help="tubes: radii in mm, names, or FROM:TO:STEP (default 17,19,21,23)")
    p.add_argument("--planners", default="vcpp,layered")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--margin", type=float, default=5.0)
    p.add_argument("--voxel-size", type=float, default=1.0)
    p.add_argument("--workers", type=int, help="local processes (default: all cores)")
    p.add_argument("--scheduler", help="address of an existing Dask distributed scheduler (tcp://host:8786)")
    p.add_argument("--out", required=True)
    p.set_defaults(func=cmd_study)

    p = sub.add_parser("tubes", help="compare the tubes of a set on one case and recommend one")
    _add_input(p)
    _add_robot(p)
    p.add_argument("--radii", default="17,19,21,23,paper-physical", help="tubes: radii in mm, names, or FROM:TO:STEP")
    p.set_defaults(func=cmd_tubes)

    p = sub.add_parser("execute", help="send a plan to the robot controller over OpenIGTLink and monitor it")
    p.add_argument("plan", help="plan.json")
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=18944)
    p.add_argument("--timeout", type=float, default=5.0, help="connect timeout in s (default 5)")
    p.add_argument("--window", type=int, default=8, help="waypoints in flight at most (default 8)")
    p.add_argument("--journal", help="journal file (JSON lines) recording every reached waypoint")
    p.add_argument("--resume", action="store_true", help="continue the execution recorded in --journal")
    p.add_argument("--emergency", action="store_true", help="Ctrl-C sends EMERGENCY (latched) instead of STOP")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--igtl-v2", action="store_true", help="send OpenIGTLink header version 2 (default 1, or 2 once the peer does)")
    p.set_defaults(func=cmd_execute)

    p = sub.add_parser("controller", help="run the simulated actuator controller (an OpenIGTLink server)")
    p.add_argument("--host", default="127.0.0.1", help="address to bind (default loopback)")
    p.add_argument("--port", type=int, default=18944)
    p.add_argument("--tube", default="r17")
    p.add_argument("--radius", type=float)
    p.add_argument("--time-scale", type=float, default=1.0, help="x real motion time; 0 = arrive at once")
    p.add_argument("--log", help="JSON-lines log of every message received and waypoint reached")
    p.add_argument("--drop-every", type=int, default=0, help="fault: close the connection after every N messages")
    p.add_argument("--stall-after", type=int, default=0, help="fault: stop answering after N messages ...")
    p.add_argument("--stall-seconds", type=float, default=3.0, help="... for this many seconds")
    p.add_argument("--corrupt-sent", type=int, default=0, help="fault: corrupt the Nth message sent")
    p.add_argument("--refuse", type=int, default=-1, help="fault: refuse the target with this waypoint index")
    p.set_defaults(func=cmd_controller)

    p = sub.add_parser("demo", help="plan a shipped phantom with both planners and write the results")
    p.add_argument("--case", default="case3", help="shipped phantom case1 .. case7 (default case3)")
    p.add_argument("--tube", default="r17", help="tube (default r17)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default="vcpp-demo", help="output folder (default ./vcpp-demo)")
    p.set_defaults(func=cmd_demo)
    return ap


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except VCPPError as exc:
        print(f"vcpp: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:  # the file system said no (an output path that is a file, no permission, disk full)
        where = f" ({exc.filename})" if getattr(exc, "filename", None) else ""
        print(f"vcpp: error: {exc.strerror or exc}{where}: check the paths and permissions", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("vcpp: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
