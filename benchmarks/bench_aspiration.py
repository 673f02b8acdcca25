"""The aspiration planner against VCPP and the layered baseline on every shipped case.

    python benchmarks/bench_aspiration.py [CASE ...]

On the seven phantoms (5 mm margin) and the seven realistic phantoms (2 mm margin), for
aspiration radii 1.5, 2 and 3 mm: waypoints, estimated execution (minutes: moves at the
velocity limits plus a 1 s dwell per visited waypoint for the planners that stop at every voxel;
none for the aspiration planner, which sweeps as it moves),
swept coverage (all of it, and the part swept with the tip inside the safety margin; suction-on
moves only), the predicted whole-clot residual, the share of the tip path closer to the wall than
the margin (out %), the estimated time over the fastest sweep of what it removes by a tip at 2.5 mm/s (x bound),
and the ratios VCPP / aspiration. Planning time of the aspiration planner
in the last column.

First, the aspiration planner alone at 2 and 3 mm margins (2 mm suction, every shipped case): the
estimated time, the sweep bound of what it removes and their ratio, the swept coverage inside the
margin, the whole clot's residual, and the wall time a user waits for (reading the file, margin,
reachability, planning).

    python benchmarks/bench_aspiration.py [--margins-only] [CASE ...]
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_planning import machine  # noqa: E402

from vcpp.plan.document import PlannerParams, PlanRequest  # noqa: E402
from vcpp.planning.pipeline import plan_prepared, prepare, warm_up  # noqa: E402
from vcpp.volume.markups import read_trajectory  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def margins_table(cases) -> None:
    """The aspiration planner at 2 and 3 mm margins, 2 mm suction."""
    head = (f"{'case':<6}{'margin':>7}{'est min':>8}{'bound min':>10}{'x bound':>8}{'in-margin %':>12}"
            f"{'residual ml':>12}{'wall s':>7}")
    print(head)
    print("-" * len(head))
    for case, folder, _ in cases:
        e, t = read_trajectory(folder / f"{case}.trajectory.mrk.json")
        for margin in (2.0, 3.0):
            t0 = time.perf_counter()
            req = PlanRequest(str(folder / f"{case}.seg.nrrd"), tuple(e), tuple(t), margin_mm=margin)
            m = plan_prepared(req, prepare(req), PlannerParams(planner="aspiration")).metrics
            wall = time.perf_counter() - t0
            print(f"{case:<6}{margin:7.1f}{m['est_time_min']:8.1f}{m['sweep_bound_s'] / 60:10.1f}"
                  f"{m['time_over_bound']:8.2f}{100 * m['swept_coverage_in_margin']:12.1f}{m['residual_ml']:12.2f}"
                  f"{wall:7.2f}", flush=True)
    print()


def main() -> None:
    print(f"machine: {machine()}")
    warm_up()
    args = sys.argv[1:]
    margins_only = "--margins-only" in args
    only = [a for a in args if a != "--margins-only"]  # case names to run (default all)
    shipped = [(f"case{c}", ROOT / "Resources" / "Phantoms", {}) for c in range(1, 8)]
    shipped += [(f"real{c}", ROOT / "Resources" / "Phantoms" / "realistic", {"margin_mm": 2.0}) for c in range(1, 8)]
    margins_table([c for c in shipped if not only or c[0] in only])
    if margins_only:
        return
    head = (f"{'case':<6}{'r mm':>5}{'planner':>11}{'wayp.':>7}{'min':>7}{'swept %':>8}{'in-margin %':>12}"
            f"{'residual ml':>12}{'out %':>6}{'x bound':>8}{'wp x':>6}{'time x':>7}{'d swept':>8}{'d in-m.':>8}{'plan s':>7}")
    print(head)
    print("-" * len(head))
    # the phantoms at the default 5 mm margin, the realistic ones at 2 mm (5 mm leaves nothing of
    # the thin shapes), as benchmarks/bench_realistic.py plans them
    for case, folder, kw in shipped:
        if only and case not in only:
            continue
        e, t = read_trajectory(folder / f"{case}.trajectory.mrk.json")
        for r in (1.5, 2.0, 3.0):
            req = PlanRequest(str(folder / f"{case}.seg.nrrd"), tuple(e), tuple(t), aspiration_radius_mm=r, **kw)
            prep = prepare(req)
            res = {}
            for planner in ("vcpp", "layered", "aspiration"):
                t0 = time.perf_counter()
                res[planner] = plan_prepared(req, prep, PlannerParams(planner=planner)).metrics
                res[planner]["_s"] = time.perf_counter() - t0
            v = res["vcpp"]
            for planner, m in res.items():
                extra = ""
                if planner == "aspiration":
                    extra = (f"{v['waypoints'] / m['waypoints']:6.1f}{v['est_time_min'] / m['est_time_min']:7.1f}"
                             f"{100 * (m['swept_coverage'] - v['swept_coverage']):+8.2f}"
                             f"{100 * (m['swept_coverage_in_margin'] - v['swept_coverage_in_margin']):+8.2f}"
                             f"{m['_s']:7.2f}")
                print(f"{case:<6}{r:5.1f}{planner:>11}{m['waypoints']:7d}{m['est_time_min']:7.1f}"
                      f"{100 * m['swept_coverage']:8.1f}{100 * m['swept_coverage_in_margin']:12.1f}"
                      f"{m['residual_ml']:12.2f}{100 * m['tip_path_outside_margin_fraction']:6.1f}"
                      f"{m['time_over_bound'] or float('nan'):8.1f}{extra}", flush=True)


if __name__ == "__main__":
    main()
