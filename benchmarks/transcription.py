"""The yardstick: a plain numpy transcription of the paper's planner, as a Matlab port would be.

Per step it evaluates the cost over every unvisited voxel of the shell, takes
the least (ties to the seeded priority, as VCPP does), and checks the move with
the numpy tube-inside check; reachability uses the numpy check too. It makes
the same plan as :mod:`vcpp.planning.wavefront` (the benchmark asserts that) and exists
only to measure how much faster the library is.
"""

from __future__ import annotations

import time

import numpy as np

from vcpp.plan.document import PlanRequest
from vcpp.planning.wavefront import shell_width_mm
from vcpp.planning.workspace import build_workspace
from vcpp.robot.entry import EntryFrame, transform_points
from vcpp.volume.margin import apply_margin
from vcpp.volume.io import load_hematoma


def numpy_motion_ok(ws, qa, qb) -> bool:
    n = int(ws.motion_instants(qa, qb)[0])
    t = np.linspace(0, 1, n)
    dq = qb - qa
    dq[2] = ws.robot.angle_difference(qa[2], qb[2])
    qs = qa + t[:, None] * dq
    return bool((ws.robot.within_limits(qs) & ws.inside_numpy(qs)).all())


def transcription_plan(request: PlanRequest) -> dict:
    """Run the whole transcribed pipeline; returns the visit order (voxel indices) and timings."""
    t0 = time.perf_counter()
    lv = load_hematoma(request.input, request.segment, request.label, request.voxel_size)
    t1 = time.perf_counter()
    mr = apply_margin(lv.grid, request.margin_mm)
    t2 = time.perf_counter()
    ws = build_workspace(lv.grid, mr, request.robot, EntryFrame.from_points(request.entry_ras, request.target_ras))
    idx = ws.tips.indices()
    ras = ws.tips.ijk_to_ras_points(idx)
    q, ok = ws.robot.ik(transform_points(np.linalg.inv(ws.robot_to_ras), ras))
    ok[ok] = ws.inside_numpy(q[ok])
    cand = np.nonzero(ok)[0]
    q, tips = q[cand], ras[cand]
    t3 = time.perf_counter()
    # the greedy loop
    c = ws.hematoma.centroid_ras()
    width = shell_width_mm(ws, request.params.shells)
    start = int(np.argmin(np.linalg.norm(tips - c, axis=1)))
    shell = np.minimum((np.linalg.norm(tips - tips[start], axis=1) / width).astype(int), request.params.shells - 1)
    prio = np.random.default_rng(request.params.seed).permutation(len(cand))
    radial = ws.robot.tip_offset(q)
    on_axis = radial < 1e-6
    w1, w2, w3 = request.params.weights
    visited = np.zeros(len(cand), bool)
    alpha = q[:, 2].copy()
    order = [start]
    visited[start] = True
    cur = start
    blocked = 0
    for sh in range(request.params.shells):
        members = np.nonzero(shell == sh)[0]
        while True:
            cm = members[~visited[members]]
            if len(cm) == 0:
                break
            da = (q[cm, 2] - alpha[cur] + np.pi) % (2 * np.pi) - np.pi
            rot = np.where(on_axis[cm], 0.0, np.abs(da) * (radial[cur] + radial[cm]) / 2)
            cost = w1 * np.abs(q[cm, 0] - q[cur, 0]) + w2 * np.abs(q[cm, 1] - q[cur, 1]) + w3 * rot
            ties = cm[cost <= cost.min() + 1e-9]
            best = int(ties[np.argmin(prio[ties])])
            if on_axis[best]:
                alpha[best] = alpha[cur]
            qa, qb = q[cur].copy(), q[best].copy()
            qa[2], qb[2] = alpha[cur], alpha[best]
            if np.linalg.norm(tips[best] - tips[cur]) <= request.params.jump_mm and not numpy_motion_ok(ws, qa, qb):
                blocked += 1
            visited[best] = True
            order.append(best)
            cur = best
    t4 = time.perf_counter()
    return {
        "order_voxels": idx[cand[np.array(order)]],
        "read_s": t1 - t0,
        "grid_s": t2 - t1,
        "reachability_s": t3 - t2,
        "tour_s": t4 - t3,
        "total_s": t4 - t0,
        "blocked": blocked,
    }
