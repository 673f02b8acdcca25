"""The plan table a command prints, read from the one table of measures (:mod:`vcpp.measures`)."""

from __future__ import annotations

from ..measures import bound_phrase, table_rows, untouched_line, verdict_line

#: Seconds of a command that are not measures of the plan (how long writing took), shown under them.
TIMING_ROWS = [
    ("outputs_s", "writing the files (s)"),
    ("total_s", "planning + files (s)"),
    ("warm_up_s", "kernels loaded/compiled (s)"),
]
WIDTH = 40


def print_plan_table(results: list, names: list[str]) -> None:
    """Every plan's measures side by side, then each one's whole-clot verdict and what it assumes."""
    print(f"{'measure':<{WIDTH}}" + "".join(f"{n:>14}" for n in names))
    for heading, values in table_rows([r.metrics for r in results]):
        print(f"{heading:<{WIDTH}}" + "".join(f"{v:>14}" for v in values))
    for key, heading in TIMING_ROWS:
        if all(key in r.timing for r in results):
            print(f"{heading:<{WIDTH}}" + "".join(f"{r.timing[key]:>14.3f}" for r in results))
    for r in results:
        m = r.metrics
        bound = ""
        if m.get("time_over_bound"):
            bound = f"; estimated {m['est_time_s'] / 60:.0f} min ({bound_phrase(m)})"
        print(f"{r.plan.params.planner}: {verdict_line(m)}{bound}")
    line = untouched_line(results[0].metrics)
    if line:
        print(line)
