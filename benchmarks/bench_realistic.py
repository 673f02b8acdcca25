"""The realistic phantom set: what plans remove, and what choosing the trajectory gains.

    python benchmarks/bench_realistic.py

For every shipped realistic case (Resources/Phantoms/realistic): volume, pieces, the share the
2 and 5 mm margins keep; at a 2 mm margin (5 mm leaves nothing of the thin shapes) the VCPP and
aspiration plans along the long axis (the shipped trajectory): reachable voxels, removal,
residual and the two trial thresholds; then `vcpp trajectory` (50 directions within 30 degrees x
tubes r17..r23) and the predicted residual of its best candidate against the long axis.
"""

from __future__ import annotations

import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_planning import machine  # noqa: E402

from vcpp.errors import VCPPError  # noqa: E402
from vcpp.plan.document import PlannerParams, PlanRequest  # noqa: E402
from vcpp.planning.pipeline import plan_prepared, prepare, warm_up  # noqa: E402
from vcpp.trajectory import search  # noqa: E402
from vcpp.volume.io import load_hematoma  # noqa: E402
from vcpp.volume.margin import apply_margin  # noqa: E402
from vcpp.volume.markups import read_trajectory  # noqa: E402

REAL = Path(__file__).resolve().parents[1] / "Resources" / "Phantoms" / "realistic"


def keep(grid, m: float) -> float:
    try:
        return apply_margin(grid, m).grid.voxels / grid.voxels
    except VCPPError:
        return 0.0


def main() -> None:
    print(f"machine: {machine()}")
    warm_up()
    head = (f"{'case':<6}{'kind':<9}{'ml':>6}{'pieces':>7}{'keep2':>6}{'keep5':>6} | {'planner':<10}{'reach':>6}"
            f"{'removed':>8}{'resid ml':>9}{'<=15':>5}{'>=70%':>6} | {'best resid':>10}{'long axis':>10}{'gain ml':>8}{'s':>6}")
    print(head)
    print("-" * len(head))
    from vcpp.volume.realistic import REALISTIC_SET

    for name, kind, _ in REALISTIC_SET:
        seg = REAL / f"{name}.seg.nrrd"
        e, t = read_trajectory(REAL / f"{name}.trajectory.mrk.json")
        lv = load_hematoma(seg, component="all")
        first = f"{name:<6}{kind:<9}{lv.grid.volume_ml:6.1f}{len(lv.grid.component_volumes_ml()):7d}" \
                f"{100 * keep(lv.grid, 2):5.0f}%{100 * keep(lv.grid, 5):5.0f}%"
        req = PlanRequest(str(seg), tuple(e), tuple(t), margin_mm=2.0)
        prep = prepare(req)
        t0 = time.perf_counter()
        res = search(req, target=tuple(t), cone_deg=30.0, candidates=50, tubes=["r17", "r19", "r21", "r23"])
        secs = time.perf_counter() - t0
        best, ref = res.best[0], res.reference
        tail = f" | {best.residual_ml:10.2f}{ref.residual_ml:10.2f}{ref.residual_ml - best.residual_ml:8.2f}{secs:6.1f}"
        for k, planner in enumerate(("vcpp", "aspiration")):
            m = plan_prepared(req, prep, PlannerParams(planner=planner)).metrics
            row = (f"{first if k == 0 else ' ' * len(first)} | {planner:<10}{m['reachable_voxels']:6d}"
                   f"{100 * m['removed_fraction']:7.1f}%{m['residual_ml']:9.2f}{'yes' if m['meets_residual_15ml'] else 'no':>5}"
                   f"{'yes' if m['meets_reduction_70pct'] else 'no':>6}")
            print(row + (tail if k == 0 else ""), flush=True)


if __name__ == "__main__":
    main()
