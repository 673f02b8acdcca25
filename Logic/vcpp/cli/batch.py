"""The batch simulation study (cases x entries x tubes x planners, with figures)."""

from __future__ import annotations

import time

from .. import defaults
from .options import planner_help, planners_arg


def cmd_study(args) -> int:
    from ..study import find_cases, parse_tubes, run_study, summarize

    cases = find_cases(args.cases)
    tubes = parse_tubes(args.radii)
    planners = planners_arg(args.planners)
    t0 = time.perf_counter()
    rows = run_study(cases, args.out, args.entries, tubes, planners, args.seed, args.margin, args.voxel_size,
                     args.workers, args.scheduler)
    s = summarize(rows)
    print(f"{len(rows)} plans in {time.perf_counter() - t0:.1f} s ({s['failed']} failed); results in {args.out}")
    for t, (m, sd, n) in s["per_tube"].items():
        print(f"  tube {t:<6} coverage (the paper's fcov) {100 * m:5.1f} % +- {100 * sd:4.1f} % "
              f"({n} {s['planners'][0]} plans)")
    for c, r in s["ratios"].items():
        print(f"  {c:<10} distQ VCPP / layered {r:.3f}")
    if s["pairs"]:
        print(f"  VCPP has the smaller distQ in {s['wins']} of {s['pairs']} paired runs")
    return 0


def register(command) -> None:
    """Add this group's commands; ``command(name, help)`` makes a sub-parser."""
    p = command("study", "batch simulation study: cases x entries x tubes x planners, with figures")
    p.add_argument("cases", help="folder of hematoma files, or 'phantoms' for the seven shipped cases")
    p.add_argument("--entries", type=int, default=10, help="random entry paths per case (at least 1)")
    p.add_argument("--radii", default="17,19,21,23", help="tubes: radii in mm, names, or FROM:TO:STEP")
    p.add_argument("--planners", default="vcpp,layered", help=f"comma-separated planners, or 'all'. {planner_help()}")
    p.add_argument("--seed", type=int, default=defaults.SEED, help="seed of the entry paths and the tie-breaking")
    p.add_argument("--margin", type=float, default=defaults.MARGIN_MM, help="safety margin in mm")
    p.add_argument("--voxel-size", type=float, default=defaults.VOXEL_SIZE_MM, help="isotropic voxel size in mm")
    p.add_argument("--workers", type=int, help="local processes (default: all cores)")
    p.add_argument("--scheduler", help="address of an existing Dask distributed scheduler (tcp://host:8786)")
    p.add_argument("--out", required=True, help="output folder (a new one, or a study's own to resume it)")
    p.set_defaults(func=cmd_study)
