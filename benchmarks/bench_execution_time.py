"""Does the robot take the time the plan estimates? Executed against the simulated controller.

    python benchmarks/bench_execution_time.py [--time-scale 0.01]

Plans each case with the aspiration planner, runs `vcpp controller --time-scale S` and `vcpp execute`
as a user does, and compares the execution's span (the journal's record of the plan's first waypoint
reached to its last, scaled back by 1/S; the move from wherever the robot was to the plan's start is
not in the plan) with the plan's est_time_s. The goal: within 5 %.

The motion runs S times faster, the link's own time per waypoint (a message each way, the
controller's loop) does not: scaling the span back by 1/S multiplies that overhead too. The table
therefore also gives that overhead per waypoint in real milliseconds (span minus S x est_time_s, over
the waypoints): what it adds at time scale 1.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_planning import machine  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PHANTOMS = ROOT / "Resources" / "Phantoms"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--time-scale", type=float, default=0.01)
    a = ap.parse_args()
    print(f"machine: {machine()}")
    print(f"{'case':<7}{'waypoints':>10}{'estimated s':>12}{'executed s':>11}{'ratio':>7}{'link ms/wp':>11}")
    tmp = Path(tempfile.mkdtemp())
    ctl = subprocess.Popen([sys.executable, "-m", "vcpp", "controller", "--port", "0", "--time-scale", str(a.time_scale)],
                           stdout=subprocess.PIPE, text=True)
    port = int(ctl.stdout.readline().split(":")[1].split()[0])
    try:
        for name in ("case7", "case5", "case6"):
            out = tmp / name
            subprocess.run([sys.executable, "-m", "vcpp", "plan", str(PHANTOMS / f"{name}.seg.nrrd"), "--trajectory",
                            str(PHANTOMS / f"{name}.trajectory.mrk.json"), "--planner", "aspiration", "--out", str(out)],
                           check=True, capture_output=True)
            plan = json.loads((out / "plan.json").read_text())
            journal = out / "journal.jsonl"
            subprocess.run([sys.executable, "-m", "vcpp", "execute", str(out / "plan.json"), "--port", str(port),
                            "--journal", str(journal), "--quiet"], check=True, capture_output=True)
            reached = [r for r in map(json.loads, journal.read_text().splitlines()) if r["event"] == "reached"]
            t = [reached[0]["t"], reached[-1]["t"]]  # from the plan's first waypoint to its last
            executed = (t[-1] - t[0]) / a.time_scale
            est = plan["metrics"]["est_time_s"]
            n = len(plan["waypoints"])
            overhead = ((t[-1] - t[0]) - a.time_scale * est) / n  # real seconds per waypoint
            print(f"{name:<7}{n:>10}{est:12.0f}{executed:11.1f}{executed / est:7.3f}{1000 * overhead:11.2f}", flush=True)
    finally:
        ctl.terminate()
    print(f"executed: the journal's span from the first waypoint reached to the last / {a.time_scale:g} (the stream "
          "window included)")


if __name__ == "__main__":
    main()
