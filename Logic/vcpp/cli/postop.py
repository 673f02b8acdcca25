"""Commands after a new CT: compare, simulate, replan, and the simulated intraoperative loop (procedure)."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from .. import defaults
from ..errors import VCPPError
from .options import add_plan_request, planner_help, planners_arg, request_from_args, triple


def _transform(args):
    from ..postop.comparison import read_transform

    return read_transform(args.transform) if getattr(args, "transform", None) else None


def cmd_compare(args) -> int:
    from ..plan.document import load_plan
    from ..postop.comparison import compare, format_report, write_comparison

    doc = load_plan(args.plan) if args.plan else None
    cmp = compare(args.pre, args.post, doc, _transform(args), args.segment, args.post_segment, args.label,
                  args.post_label, args.voxel_size, args.journal)
    files = write_comparison(cmp, args.out)
    print(format_report(cmp.report()))
    print(f"wrote {', '.join(str(f) for f in files.values())}")
    return 0


def cmd_simulate(args) -> int:
    from ..plan.document import load_plan
    from ..postop.aspiration import aspirate, tip_path_ras, write_scan
    from ..volume.io import load_hematoma

    doc = load_plan(args.plan)
    req = doc.inputs("vcpp simulate")
    pre = load_hematoma(req.input, req.segment, req.label, req.voxel_size, req.component)
    post = aspirate(pre.clot, tip_path_ras(doc, args.upto), args.radius)
    write_scan(args.out, post, oblique=not args.same_grid)
    print(f"simulated aspiration (radius {args.radius:g} mm) of the whole {pre.clot.volume_ml:.2f} ml clot: "
          f"{post.volume_ml:.2f} ml left; wrote {args.out}{'' if args.same_grid else ' on an oblique 0.6 x 0.6 x 3 mm grid'}")
    return 0


def cmd_replan(args) -> int:
    from ..outputs.files import write_outputs
    from ..link.set_execution import current_member
    from ..plan.document import load_plan
    from ..plan.plan_set import is_plan_set
    from ..planning.pipeline import warm_up
    from ..postop.replan import current_q_from_journal, replan

    if args.q is not None and args.journal:
        raise VCPPError("give either --journal or --q, not both")
    if is_plan_set(args.plan):
        # a set: the robot is on the last plan whose journal says it moved; that plan's trajectory,
        # tube and registration are the re-plan's
        k, plans, journal = current_member(args.plan)
        doc, n = plans[k - 1], len(plans)
        if args.q is None and not args.journal and journal is not None:
            args.journal = str(journal)
        print(f"re-planning with trajectory {k} of the set's {n} (the last its journals say the robot ran); "
              f"the set's later trajectories are not changed: plan a new set on the post-op scan for them")
    else:
        doc = load_plan(args.plan)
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


def cmd_procedure(args) -> int:
    from ..postop.procedure import run_procedure

    planners = planners_arg(args.planner)
    req = request_from_args(args, planners[0])
    proc = run_procedure(req, args.out, args.rounds, args.stop_ml, args.shift, args.min_removed, args.moved_scanner,
                         args.seed, progress=lambda s: print(s, file=sys.stderr, flush=True),
                         trajectories=args.trajectories, cone_deg=args.cone)
    print(f"{'round':>5} {'traj.':>5} {'planner':<11}{'waypoints':>10}{'executed':>9}{'removed ml':>11}{'residual ml':>12}"
          f"{'on new CT':>10}{'reachable ml':>13}{'model min':>10}")
    print(f"{0:>5} {'':>5} {'':<11}{'':>10}{'':>9}{'':>11}{proc.hematoma_ml:12.2f}")
    for r in proc.rounds:
        print(f"{r.round:>5} {r.trajectory:>5} {r.planner:<11}{r.waypoints:10d}{r.executed:9d}{r.removed_ml:11.2f}"
              f"{r.residual_ml:12.2f}{r.measured_residual_ml:10.2f}{r.reachable_residual_ml:13.2f}{r.duration_min:10.1f}")
    print(f"stopped: {proc.stop_reason}")
    print(f"wrote {Path(args.out) / 'rounds.csv'}, {Path(args.out) / 'procedure.json'}, {Path(args.out) / 'residual.png'} "
          "and round*/ (plan, journal, post-op scan, comparison)")
    return 0


def register(command) -> None:
    """Add this group's commands; ``command(name, help)`` makes a sub-parser."""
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
    p.add_argument("--plan", required=True, help="the original plan.json (entry frame, tube, parameters), or the "
                   "plan_set.json of a set (its journals say which trajectory the robot is on)")
    p.add_argument("--journal", help="execution journal: the robot is at its last reached waypoint (a set: found "
                   "beside it)")
    p.add_argument("--q", type=triple, help="the robot's configuration as --q=BETA1,BETA2,ALPHA (mm, mm, rad; write it "
                   "with = since the values are negative)")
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

    p = command("procedure", "the simulated intraoperative loop: plan, execute, aspirate, new CT, compare, re-plan")
    add_plan_request(p)
    p.add_argument("--planner", default="aspiration", help=f"planner of every round. {planner_help()}")
    p.add_argument("--rounds", type=int, default=4, help="rounds at most")
    p.add_argument("--stop-ml", type=float, default=defaults.RESIDUAL_TARGET_ML, help="stop when the residual is at most this (ml)")
    p.add_argument("--min-removed", type=float, default=0.5, help="stop when a round removes less than this (ml)")
    p.add_argument("--shift", type=float, default=0.0, help="brain-shift model: the share of the cavity that closes "
                   "after each round (0-0.9; a model to exercise the loop, not a prediction)")
    p.add_argument("--moved-scanner", action="store_true", help="write each new CT in a scanner frame of its own, "
                   "with the registration (post_to_pre.txt) the comparison and re-plan use")
    p.add_argument("--trajectories", type=int, default=1, help="trajectories at most: when one reaches no more of the "
                   "residual, the next round re-angles through the burr hole toward what the new CT shows")
    p.add_argument("--cone", type=float, default=30.0, help="re-angle within this many degrees of the first trajectory")
    p.add_argument("--out", required=True, help="output folder")
    p.set_defaults(func=cmd_procedure)
