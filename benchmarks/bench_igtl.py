"""OpenIGTLink codec speed, and streaming a 30 000-waypoint plan to the simulated controller.

    python benchmarks/bench_igtl.py

Prints the machine, messages per second for encode and decode of the message
types the robot link uses, then waypoints per second and the latency from
sending a waypoint to its REACHED report (p50 / p99) with the controller as a
separate process at time scale 0, on loopback: streamed (the extension) with 1, 8
and 32 in flight, and in plain BRP (TARGETING + TGT_ + MOVE_TO_TARGET per waypoint).
"""

from __future__ import annotations

import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_planning import machine  # noqa: E402

from vcpp.link.igtl import MessageReader, NDArrayMessage, StatusMessage, StringMessage, TransformMessage, encode  # noqa: E402
from vcpp.robot.kinematics import robot_by_name  # noqa: E402
from vcpp.link.execution import PlanExecution  # noqa: E402


def codec_rates(n: int = 20000) -> list[tuple[str, float, float]]:
    out = []
    for msg in (TransformMessage(device_name="TGT_123", matrix=np.eye(4)),
                NDArrayMessage(device_name="JNT_123", array=np.array([-160.0, -110.0, 1.0])),
                StatusMessage(device_name="MOVE_TO_TARGET", subcode=123, error_name="REACHED"),
                StringMessage(device_name="CMD_1", string="MOVE_TO_TARGET")):
        t0 = time.perf_counter()
        for _ in range(n):
            data = encode(msg)
        t1 = time.perf_counter()
        stream = data * n
        reader = MessageReader()
        t2 = time.perf_counter()
        got, _ = reader.feed_all(stream)
        t3 = time.perf_counter()
        assert len(got) == n
        out.append((msg.type_name, n / (t1 - t0), n / (t3 - t2)))
    return out


def synthetic_plan(path: Path, n: int = 30000) -> None:
    robot = robot_by_name("r17")
    t = np.linspace(0, 1, n)
    q = robot.config(40 + 30 * t, 5 + 20 * (0.5 + 0.5 * np.sin(40 * np.pi * t)), np.mod(60 * np.pi * t, 2 * np.pi) - np.pi)
    tips = robot.fk(q)
    doc = {"format": "vcpp-plan", "version": 1, "robot": robot.to_dict(), "robot_to_ras": np.eye(4).tolist(),
           "metrics": {"voxels": n}, "waypoints": [
               {"index": i, "kind": "start" if i == 0 else "visit", "q": q[i].tolist(), "tip_ras": tips[i].tolist()}
               for i in range(n)]}
    path.write_text(json.dumps(doc))


def main() -> None:
    print(f"machine: {machine()}")
    print(f"{'message':<12}{'encode/s':>12}{'decode/s':>12}")
    for name, e, d in codec_rates():
        print(f"{name:<12}{e:12.0f}{d:12.0f}")
    tmp = Path(tempfile.mkdtemp())
    plan = tmp / "plan.json"
    synthetic_plan(plan)
    for protocol, window in (("stream", 1), ("stream", 8), ("stream", 32), ("brp", 1)):
        # a fresh controller each time: it remembers how far a plan got
        proc = subprocess.Popen([sys.executable, "-m", "vcpp", "controller", "--port", "0", "--time-scale", "0"],
                                stdout=subprocess.PIPE, text=True)
        port = int(proc.stdout.readline().split(":")[1].split()[0])
        try:
            ex = PlanExecution(plan, port=port, window=window, protocol=protocol)
            t0 = time.perf_counter()
            rep = ex.run()
            dt = time.perf_counter() - t0
        finally:
            proc.terminate()
            proc.wait()
        lat = np.array(rep.latencies_s) * 1000
        how = f"streamed, window {window:>2}" if protocol == "stream" else "plain BRP (a cycle each)"
        print(f"30000 waypoints, {how:<25}: {rep.outcome}, {rep.reached / dt:7.0f} waypoints/s, "
              f"send -> reached latency p50 {np.percentile(lat, 50):.2f} ms, p99 {np.percentile(lat, 99):.2f} ms")


if __name__ == "__main__":
    main()
