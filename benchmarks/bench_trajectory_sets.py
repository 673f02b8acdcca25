"""What one, two and three trajectories leave of the whole clot, on the shipped realistic set.

    python benchmarks/bench_trajectory_sets.py [--margin 2] [--trajectories 3] [--burr-holes 2]

For each realistic phantom (every piece counted) at the given margin: `vcpp trajectory CASE
--trajectory T --trajectories K --burr-holes B` as a user runs it (a fresh process, end to end), then
the set's `by_count` (residual and removal with the first k trajectories), the burr holes it used and
the wall time. Also the 72 ml smooth phantom (case1), for the speed goal (K = 3 in <= 60 s).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_planning import machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT / "Resources" / "Phantoms" / "realistic"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--margin", type=float, default=2.0)
    ap.add_argument("--trajectories", type=int, default=3)
    ap.add_argument("--burr-holes", type=int, default=2)
    a = ap.parse_args()
    print(f"machine: {machine()}")
    print(f"margin {a.margin:g} mm, up to {a.trajectories} trajectories through up to {a.burr_holes} burr holes, "
          "aspiration planner, 2 mm suction, tube r17; residual / removal of the whole clot with the first k")
    cases = [(f"real{n}", REAL / f"real{n}.seg.nrrd", REAL / f"real{n}.trajectory.mrk.json") for n in range(1, 8)]
    cases.append(("case1", ROOT / "Resources" / "Phantoms" / "case1.seg.nrrd",
                  ROOT / "Resources" / "Phantoms" / "case1.trajectory.mrk.json"))
    head = f"{'case':<7}{'clot ml':>8}" + "".join(f"{f'k={k} ml':>9}{'%':>5}" for k in range(1, a.trajectories + 1))
    print(head + f"{'holes':>6}{'wall s':>8}")
    tmp = Path(tempfile.mkdtemp())
    for name, seg, traj in cases:
        out = tmp / name
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "-m", "vcpp", "trajectory", str(seg), "--trajectory", str(traj),
                            "--margin", str(a.margin), "--trajectories", str(a.trajectories), "--burr-holes",
                            str(a.burr_holes), "--out", str(out)], capture_output=True, text=True)
        wall = time.perf_counter() - t0
        if r.returncode:
            print(f"{name:<7} failed: {r.stderr.strip()}")
            continue
        s = json.loads((out / "plan_set.json").read_text())
        cells = ""
        for k in range(a.trajectories):
            if k < len(s["by_count"]):
                row = s["by_count"][k]
                cells += f"{row['residual_ml']:9.1f}{100 * row['removed_fraction']:5.0f}"
            else:
                cells += f"{'-':>9}{'':>5}"
        print(f"{name:<7}{s['total_ml']:8.1f}{cells}{s['burr_holes']:6d}{wall:8.1f}", flush=True)
    print("k=N ml: whole-clot residual with the first N trajectories (a '-': no further trajectory adds 0.5 ml); "
          "%: removed; holes: burr holes used")


if __name__ == "__main__":
    main()
