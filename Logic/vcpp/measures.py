"""The one table of measures: every figure a plan reports, with its label, unit, format and meaning.

The command line's table, the Slicer module's status, the study's CSV header and the measures page of
the documentation (``docs/measures.md``, written by ``python -m vcpp.measures``) all read this table,
as Slicer's SegmentStatistics plug-ins describe their measurements: a new measure is one row here
(and its computation in :mod:`vcpp.planning.metrics`).

Outcome measures count the **whole clot** (every piece of the chosen segment or label); the planned
piece's own figures say so in their key and label.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Iterable, Optional

from .defaults import REDUCTION_TARGET, RESIDUAL_TARGET_ML


@dataclass(frozen=True)
class Measure:
    """One reported figure: ``key`` in the metrics dict, plan.json and CSV; ``label`` as a reader sees
    it; ``unit`` of the shown value (``%`` for fractions, shown x100); ``digits`` after the point;
    ``meaning`` one line; ``table``: shown in the command line's plan table."""

    key: str
    label: str
    unit: str
    digits: int
    meaning: str
    table: bool = True

    def format(self, value: Any) -> str:
        """The value as a reader sees it (``yes``/``no`` for flags, ``-`` when missing)."""
        if value is None or (isinstance(value, float) and math.isnan(value)):
            return "-"
        if isinstance(value, bool):
            return "yes" if value else "no"
        if self.unit == "%":
            return f"{100 * float(value):.{self.digits}f} %"
        if self.unit == "min":
            return f"{float(value) / 60:.{self.digits}f}"  # stored in seconds
        if isinstance(value, int) and self.digits == 0:
            return str(value)
        return f"{float(value):.{self.digits}f}"

    def heading(self) -> str:
        """``label (unit)``, as a column or row heading."""
        unit = "" if self.unit in ("", "%") else f" ({self.unit})"
        return f"{self.label}{unit}"


_R = RESIDUAL_TARGET_ML
_P = int(round(100 * REDUCTION_TARGET))

#: Every measure, in the order reports show them.
MEASURES: tuple[Measure, ...] = (
    # the whole clot: what a surgeon judges
    Measure("total_ml", "whole clot, every piece", "ml", 2, "volume of every piece of the chosen segment or label"),
    Measure("removed_ml", "predicted removal", "ml", 2,
            "whole-clot volume whose voxel centres lie within the aspiration radius of the sampled tip path"),
    Measure("removed_fraction", "predicted removal of the whole clot", "%", 1, "removed_ml / total_ml"),
    Measure("residual_ml", "predicted residual of the whole clot", "ml", 2, "total_ml - removed_ml"),
    Measure("meets_residual_15ml", f"residual <= {_R:g} ml (MISTIE III)", "", 0,
            f"whole-clot residual at most {_R:g} ml, MISTIE III's end-of-treatment target"),
    Measure("meets_reduction_70pct", f">= {_P} % removed", "", 0,
            f"at least {_P} % of the whole clot removed (MISTIE III's surgical-performance analysis)"),
    Measure("left_out_ml", "in pieces the plan does not reach", "ml", 2,
            "volume of the pieces the tip path does not work in (they stay as they are)"),
    Measure("sweep_bound_s", "fastest sweep of it at the tip speed", "min", 1,
            "removed volume / (pi r_a^2 x tip_speed_mm_s): no tip path at that speed removes it sooner (moves "
            "that turn the inner tube or slide the tubes against each other can move the tip faster)", table=False),
    # the planned piece (the paper's metrics)
    Measure("planned_piece_ml", "planned piece", "ml", 2, "the piece the trajectory works in"),
    Measure("planned_piece_residual_ml", "planned piece's residual", "ml", 2, "what the plan leaves of the planned piece"),
    Measure("swept_coverage", "swept share of the planned piece", "%", 1,
            "planned-piece voxels within the aspiration radius of the tip path"),
    Measure("swept_coverage_in_margin", "  of it with the tip inside the margin", "%", 1,
            "the part of swept_coverage swept while the tip keeps the safety margin"),
    Measure("coverage", "voxels stopped at (paper's coverage)", "%", 1,
            "planned-piece voxels the tip stops at / all its voxels (the paper's fcov); small by design for a "
            "planner that sweeps as it moves"),
    Measure("coverage_shrunk", "  of the margin-shrunk piece", "%", 1, "voxels stopped at / margin-shrunk voxels"),
    Measure("reachable_fraction", "reachable share of the planned piece", "%", 1,
            "planned-piece voxels the tip can reach (IK, joint limits, tube inside)"),
    Measure("margin_loss_ml", "planned piece inside the margin band", "ml", 2,
            "planned piece minus its margin-shrunk volume: what the margin keeps the tip from"),
    Measure("tip_path_outside_margin_fraction", "tip path closer than the margin", "%", 1,
            "share of the sampled tip path nearer the wall than the margin"),
    # the motion
    Measure("waypoints", "waypoints", "", 0, "configurations of the plan, vias included"),
    Measure("visits", "visits", "", 0, "waypoints at a voxel"),
    Measure("via_points", "intermediate configurations (vias)", "", 0,
            "sheathed configurations a long or blocked move goes through"),
    Measure("dist_q", "distQ (sum |dq|)", "", 1, "Eq. (11): sum of joint-space steps (mm, mm, rad as numbers)"),
    Measure("cost_sum", "weighted cost sum", "", 1, "sum of Eq. (10)'s weighted cost"),
    Measure("dist_r3", "distR3 tip path", "mm", 1, "the tip's path length under synchronous motion"),
    Measure("est_time_s", "estimated execution", "min", 1,
            "moves at the actuator velocity limits plus the dwell at each visit"),
    Measure("time_over_bound", "  x the fastest sweep at the tip speed", "", 2, "est_time_s / sweep_bound_s",
            table=False),
    Measure("planning_time_s", "planning time", "s", 3, "reading, margin, reachability, planning and metrics"),
)

#: The assumptions the figures rest on, shown beside them.
ASSUMPTIONS: tuple[Measure, ...] = (
    Measure("margin_mm", "safety margin", "mm", 1, "the tip keeps this distance from the clot's wall"),
    Measure("aspiration_radius_mm", "suction radius", "mm", 1, "suction clears voxel centres within it of the tip"),
    Measure("dwell_s", "dwell at each visit", "s", 1, "the stop at each visited voxel in the time estimate"),
    Measure("tip_speed_mm_s", "tip speed of the bound", "mm/s", 1,
            "sweep_bound_s's tip speed: the tubes' velocity limit v_beta (the paper's 2.5 mm/s)"),
)

_BY_KEY = {m.key: m for m in MEASURES + ASSUMPTIONS}


def measure(key: str) -> Measure:
    """The measure of ``key`` (KeyError for an unknown one: every reported key is in the table)."""
    return _BY_KEY[key]


def table_rows(metrics: Iterable[dict], keys: Optional[Iterable[str]] = None) -> list[tuple[str, list[str]]]:
    """``[(heading, [value per plan])]`` for the measures ``keys`` (default: those marked ``table``)
    that every plan's metrics hold."""
    metrics = list(metrics)
    chosen = [measure(k) for k in keys] if keys is not None else [m for m in MEASURES if m.table]
    return [(m.heading(), [m.format(d.get(m.key)) for d in metrics]) for m in chosen
            if all(m.key in d for d in metrics)]


def untouched_line(metrics: dict) -> Optional[str]:
    """One line a surgeon reads when pieces of the clot are left untouched, else None."""
    n, ml = metrics.get("left_out_pieces", 0), metrics.get("left_out_ml", 0.0)
    if not n:
        return None
    return (f"{ml:.1f} ml of the clot lies in {n} piece{'s' if n > 1 else ''} this trajectory does not reach: "
            f"they stay as they are (the residual of {metrics['residual_ml']:.1f} ml counts them)")


def verdict_line(metrics: dict) -> str:
    """The whole-clot outcome in one line, with what it assumes."""
    r, f = metrics["residual_ml"], metrics["removed_fraction"]
    a, m = metrics.get("aspiration_radius_mm"), metrics.get("margin_mm")
    assumes = [f"a {m:g} mm margin" if m is not None else "", f"{a:g} mm suction along the tip path" if a is not None else ""]
    assumes = [x for x in assumes if x]
    return (f"whole clot {metrics['total_ml']:.1f} ml: predicted residual {r:.1f} ml "
            f"({'meets' if metrics['meets_residual_15ml'] else 'misses'} <= {_R:g} ml), removal {100 * f:.0f} % "
            f"({'meets' if metrics['meets_reduction_70pct'] else 'misses'} >= {_P} %)"
            + (f"; assumes {' and '.join(assumes)}" if assumes else ""))


def bound_phrase(metrics: dict) -> str:
    """The estimated time against the sweep bound, with the tip speed it assumes (a plan's moves may take
    the tip faster: the bound is a yardstick, not a floor)."""
    v = metrics.get("tip_speed_mm_s")
    at = f" by a tip at {v:g} mm/s" if v else ""
    return f"{metrics['time_over_bound']:.1f}x the fastest sweep of what it removes{at}"


def markdown() -> str:
    """The measures page of the documentation."""
    lines = ["# Measures", "",
             "Every figure VCPP reports, as `vcpp plan`, `plan.json`, the study CSV and the Slicer module name it. "
             "Outcome measures count the whole clot (every piece of the chosen segment or label). "
             "Written by `python -m vcpp.measures`; do not edit by hand.", "",
             "| key | label | unit | meaning |", "|---|---|---|---|"]
    for m in MEASURES + ASSUMPTIONS:
        lines.append(f"| `{m.key}` | {m.label.strip()} | {m.unit} | {m.meaning} |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":  # pragma: no cover
    print(markdown(), end="")
