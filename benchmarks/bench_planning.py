"""Planning speed and scale: the library against the numpy transcription, and 13 -> 150 ml.

    python benchmarks/bench_planning.py            # the table of the README

Prints the machine, then one row per hematoma: voxels, reachable voxels, and the
time of each step (read, grid = resample + margin, reachability, tour,
metrics) and their sum (``planning_time_s``). The 72 ml row is also run as the
transcription. Each library time is the best of 3 runs, after one warm-up
run that loads the compiled kernels.
"""

from __future__ import annotations

import os
import platform
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from transcription import transcription_plan  # noqa: E402

from vcpp.volume.phantoms import make_phantom, write_phantom  # noqa: E402
from vcpp.plan.document import PlanRequest  # noqa: E402
from vcpp.planning.pipeline import plan_prepared, prepare  # noqa: E402
from vcpp.plan.document import PlannerParams  # noqa: E402
from vcpp.robot.kinematics import robot_by_name  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]


def machine() -> str:
    cpu = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{cpu}, {os.cpu_count()} cores, Python {platform.python_version()}, numpy {np.__version__}"


def best_of(request: PlanRequest, planner: str, runs: int = 3) -> dict:
    best = None
    for _ in range(runs):
        res = plan_prepared(request, prepare(request), PlannerParams(planner=planner))
        if best is None or res.metrics["planning_time_s"] < best.metrics["planning_time_s"]:
            best = res
    return best


def main() -> None:
    print(f"machine: {machine()}")
    cases = []
    tmp = Path(tempfile.mkdtemp())
    from vcpp.volume.markups import read_trajectory

    for name in ("case7", "case5", "case3", "case1"):
        e, t = read_trajectory(ROOT / "Resources" / "Phantoms" / f"{name}.trajectory.mrk.json")
        cases.append((name, ROOT / "Resources" / "Phantoms" / f"{name}.seg.nrrd", e, t))
    big = make_phantom(150.0, 42)
    seg, _ = write_phantom(big, tmp, "big150")
    cases.append(("150 ml", seg, big.entry_ras, big.target_ras))
    warm = PlanRequest(str(cases[0][1]), tuple(cases[0][2]), tuple(cases[0][3]), robot=robot_by_name("r17"))
    plan_prepared(warm, prepare(warm))  # load the compiled kernels
    header = f"{'case':<8}{'planner':<9}{'ml':>7}{'voxels':>8}{'reach':>7}{'read':>7}{'grid':>7}{'reach s':>8}{'tour':>7}{'metric':>7}{'total s':>8}"
    print(header)
    print("-" * len(header))
    rows = {}
    for name, path, e, t in cases:
        req = PlanRequest(str(path), tuple(e), tuple(t), robot=robot_by_name("r17"))
        for planner in ("vcpp", "layered"):
            res = best_of(req, planner)
            m, tm = res.metrics, res.timing
            rows[(name, planner)] = res
            print(f"{name:<8}{planner:<9}{m['total_ml']:7.1f}{m['voxels']:8d}{m['reachable_voxels']:7d}"
                  f"{tm['read_s']:7.3f}{tm['grid_s']:7.3f}{tm['reachability_s']:8.3f}{tm['tour_s']:7.3f}"
                  f"{tm['metrics_s']:7.3f}{m['planning_time_s']:8.3f}")
    # the yardstick on the 72 ml case
    name, path, e, t = cases[3]
    req = PlanRequest(str(path), tuple(e), tuple(t), robot=robot_by_name("r17"))
    tr = transcription_plan(req)
    lib = rows[(name, "vcpp")]
    lib_order = lib.plan.voxel[lib.plan.visit_mask]
    same = np.array_equal(lib_order, tr["order_voxels"])
    print()
    print(f"numpy transcription on {name} (72 ml): read {tr['read_s']:.3f} s, grid {tr['grid_s']:.3f} s, "
          f"reachability {tr['reachability_s']:.3f} s, greedy loop {tr['tour_s']:.2f} s, total {tr['total_s']:.2f} s")
    print(f"same visiting order as the library: {same}")
    print(f"speed-up: tour {tr['tour_s'] / lib.timing['tour_s']:.1f}x, whole pipeline "
          f"{tr['total_s'] / lib.metrics['planning_time_s']:.1f}x (library {lib.metrics['planning_time_s']:.3f} s)")
    v13, v150 = rows[("case7", "vcpp")], rows[("150 ml", "vcpp")]
    grow_t = v150.metrics["planning_time_s"] / v13.metrics["planning_time_s"]
    grow_n = v150.metrics["voxels"] / v13.metrics["voxels"]
    grow_r = v150.metrics["reachable_voxels"] / v13.metrics["reachable_voxels"]
    per13 = 1e6 * v13.metrics["planning_time_s"] / v13.metrics["reachable_voxels"]
    per150 = 1e6 * v150.metrics["planning_time_s"] / v150.metrics["reachable_voxels"]
    print(f"scaling 13 -> 150 ml: hematoma voxels x{grow_n:.1f}, planned (reachable) voxels x{grow_r:.1f}, "
          f"planning time x{grow_t:.1f}; {per13:.0f} -> {per150:.0f} us per planned voxel")


if __name__ == "__main__":
    main()
