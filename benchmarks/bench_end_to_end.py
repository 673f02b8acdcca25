"""What a user waits for: `vcpp plan` from process start to the last file written.

    python benchmarks/bench_end_to_end.py            # the end-to-end table of the README
    python benchmarks/bench_end_to_end.py --quick    # without the transcription (minutes faster)

For 13, 35, 72 and 150 ml it runs the real command in a fresh process (`python -m vcpp plan
CASE --trajectory T --out DIR`), measures the wall time from spawn to exit and the process's
peak memory (ru_maxrss of the child), and reads the phase times the command wrote into
plan.json (read, grid, reachability, tour, metrics, files, kernel loading). Beside each row:
the numpy transcription of the paper's greedy step (see transcription.py) on the same case,
in this process. Then the first run on a fresh machine: the same command with an empty numba
cache (NUMBA_CACHE_DIR), so it compiles every kernel, and `vcpp demo` end to end.
Each warm row is the best of 3 runs after one run that fills the numba cache.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_planning import machine  # noqa: E402
from transcription import transcription_plan  # noqa: E402

from vcpp.plan.document import PlanRequest  # noqa: E402
from vcpp.volume.markups import read_trajectory  # noqa: E402
from vcpp.volume.phantoms import make_phantom, write_phantom  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
PHANTOMS = ROOT / "Resources" / "Phantoms"


GNU_TIME = "/usr/bin/time"  # Debian's package "time": the child's own peak RSS (%M)


def run(cmd: list[str], env: dict | None = None) -> tuple[float, float, int]:
    """(wall s, peak RSS MB, exit code) of one child process.

    The peak comes from GNU time run as the child: a child forked from this (large) process
    would report this process's pages as its own high-water mark."""
    if not os.path.exists(GNU_TIME):
        raise SystemExit("this benchmark needs GNU time (apt-get install time) for the peak memory of a process")
    with tempfile.NamedTemporaryFile("r", suffix=".txt") as mem:
        t0 = time.perf_counter()
        r = subprocess.run([GNU_TIME, "-f", "%M", "-o", mem.name, *cmd], stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, env=env)
        wall = time.perf_counter() - t0
        if r.returncode:
            raise SystemExit(f"{' '.join(cmd)} failed: {r.stderr.decode()}")
        peak_kb = float(mem.read().split()[-1])
    return wall, peak_kb / 1024, r.returncode


def plan_cmd(seg: Path, traj: Path, out: Path) -> list[str]:
    return [sys.executable, "-m", "vcpp", "plan", str(seg), "--trajectory", str(traj), "--out", str(out)]


IMPORT_BUDGET_S = 0.2


def import_budget(cmd: list[str]) -> list[tuple[str, float]]:
    """Top-level imports of a command taking more than IMPORT_BUDGET_S (cumulative, s), from
    ``python -X importtime``; the picture's child process (matplotlib) reports its own imports too."""
    r = subprocess.run([cmd[0], "-X", "importtime", *cmd[1:]], stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                       text=True)
    out = []
    for line in r.stderr.splitlines():
        if not line.startswith("import time:") or "|" not in line:
            continue
        _, cum, name = (x.strip() for x in line[len("import time:"):].split("|"))
        if cum.isdigit() and not line.split("|")[2].startswith("  ") and int(cum) / 1e6 > IMPORT_BUDGET_S:
            out.append((name, int(cum) / 1e6))
    return list(dict.fromkeys(out))  # a forked child repeats its parent's buffered lines


def main() -> None:
    quick = "--quick" in sys.argv
    print(f"machine: {machine()}")
    tmp = Path(tempfile.mkdtemp())
    cases = [(n, PHANTOMS / f"{n}.seg.nrrd", PHANTOMS / f"{n}.trajectory.mrk.json") for n in ("case7", "case3", "case1")]
    big = make_phantom(150.0, 42)
    seg, traj = write_phantom(big, tmp, "big150")
    cases.append(("150 ml", seg, traj))
    run(plan_cmd(cases[0][1], cases[0][2], tmp / "warm"))  # fills the numba cache
    cols = ["case", "ml", "reach", "wall s", "peak MB", "read", "grid", "reach", "tour", "metric", "plan s",
            "files s", "kernels", "transcr. s", "x"]
    widths = [8, 7, 8, 7, 8, 6, 6, 6, 6, 7, 7, 8, 8, 11, 6]
    print("".join(f"{c:>{w}}" for c, w in zip(cols, widths)))
    for name, seg, traj in cases:
        best = None
        for k in range(3):
            out = tmp / f"{name.replace(' ', '')}-{k}"
            wall, mb, _ = run(plan_cmd(seg, traj, out))
            doc = json.loads((out / "plan.json").read_text())
            if best is None or wall < best[0]:
                best = (wall, mb, doc)
        wall, mb, doc = best
        tm, m = doc["timing"], doc["metrics"]
        tr = "-"
        ratio = "-"
        if not quick:
            e, t = read_trajectory(traj)
            res = transcription_plan(PlanRequest(str(seg), tuple(e), tuple(t)))
            tr, ratio = f"{res['total_s']:.2f}", f"{res['total_s'] / wall:.1f}"
        vals = [name, f"{m['total_ml']:.1f}", str(m["reachable_voxels"]), f"{wall:.2f}", f"{mb:.0f}",
                f"{tm['read_s']:.3f}", f"{tm['grid_s']:.3f}", f"{tm['reachability_s']:.3f}", f"{tm['tour_s']:.3f}",
                f"{tm['metrics_s']:.3f}", f"{m['planning_time_s']:.3f}", f"{tm['outputs_s']:.2f}",
                f"{tm['warm_up_s']:.2f}", tr, ratio]
        print("".join(f"{v:>{w}}" for v, w in zip(vals, widths)), flush=True)
    print("wall s: process start to exit (every file written); plan s: planning_time_s (read .. metrics); "
          "x: transcription's planning / our wall s (the goal: >= 2)")
    slow = import_budget(plan_cmd(cases[2][1], cases[2][2], tmp / "imports"))
    print(f"imports over {IMPORT_BUDGET_S:g} s in `vcpp plan` (cumulative; matplotlib is the picture's own process): "
          + (", ".join(f"{n} {t:.2f} s" for n, t in slow) or "none"))
    cold = dict(os.environ, NUMBA_CACHE_DIR=str(tmp / "empty-numba-cache"))
    wall, mb, _ = run(plan_cmd(cases[2][1], cases[2][2], tmp / "cold"), env=cold)
    doc = json.loads((tmp / "cold" / "plan.json").read_text())
    print(f"first run on a fresh install (empty numba cache), case1: wall {wall:.1f} s, of which compiling the "
          f"kernels {doc['timing']['warm_up_s']:.1f} s (not in planning_time_s {doc['metrics']['planning_time_s']:.3f} s)")
    wall, mb, _ = run([sys.executable, "-m", "vcpp", "demo", "--out", str(tmp / "demo")])
    print(f"vcpp demo end to end: {wall:.1f} s, peak {mb:.0f} MB")


if __name__ == "__main__":
    main()
