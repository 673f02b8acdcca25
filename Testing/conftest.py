"""Shared fixtures: analytic shapes written through independent writers, and the shipped phantoms."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PHANTOMS = ROOT / "Resources" / "Phantoms"


def rotation(ax: float, ay: float, az: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def labelmap_of(inside, spacing, rot, center, half_extent, label=1):
    """An int labelmap of the analytic shape ``inside(ras) -> bool`` on a grid with the given
    axis directions (columns of ``rot``) and spacing, covering ``center +- half_extent`` mm."""
    spacing = np.asarray(spacing, float)
    n = np.ceil(2 * half_extent / spacing).astype(int) + 1
    m = np.eye(4)
    m[:3, :3] = rot * spacing
    m[:3, 3] = np.asarray(center, float) - m[:3, :3] @ ((n - 1) / 2)
    ii, jj, kk = np.meshgrid(*(np.arange(v) for v in n), indexing="ij")
    ras = np.stack([ii, jj, kk], axis=-1) @ m[:3, :3].T + m[:3, 3]
    data = np.where(inside(ras), label, 0).astype(np.int16)
    return data, m


def sphere(center, radius):
    c = np.asarray(center, float)
    return lambda ras: np.linalg.norm(ras - c, axis=-1) <= radius


def ellipsoid(center, axes, rot):
    c = np.asarray(center, float)
    a = np.asarray(axes, float)

    def inside(ras):
        local = (ras - c) @ rot  # coordinates along the ellipsoid's axes
        return np.sum((local / a) ** 2, axis=-1) <= 1.0

    return inside


def write_nrrd_labelmap(path, data, ijk_to_ras, space="left-posterior-superior"):
    """A plain labelmap NRRD written with pynrrd directly (not through VCPP's writer)."""
    import nrrd

    m = np.asarray(ijk_to_ras, float)
    if space == "left-posterior-superior":
        m = np.diag([-1.0, -1.0, 1.0, 1.0]) @ m
    header = {"space": space, "space directions": m[:3, :3].T, "space origin": m[:3, 3], "kinds": ["domain"] * 3}
    nrrd.write(str(path), data, header, index_order="F")


@pytest.fixture(scope="session")
def phantom_paths():
    return {n: (PHANTOMS / f"case{n}.seg.nrrd", PHANTOMS / f"case{n}.trajectory.mrk.json") for n in range(1, 8)}


# ------------------------------------------------------------ robot link ---
def free_port() -> int:
    """A loopback port nothing listens on (just now)."""
    import socket

    s = socket.socket()
    s.bind(("127.0.0.1", 0))
    port = s.getsockname()[1]
    s.close()
    return port


@pytest.fixture(scope="session")
def plan_file(tmp_path_factory):
    """A real plan of the smallest shipped case with a 7 mm margin (546 waypoints: enough for every
    link scenario, a third of the messages of the 5 mm plan). Planned once per test process: no test
    writes to it (journals go to each test's own folder)."""
    from vcpp.outputs.files import write_outputs
    from vcpp.plan.document import PlanRequest
    from vcpp.planning.pipeline import run_plan
    from vcpp.robot.kinematics import robot_by_name
    from vcpp.volume.markups import read_trajectory

    e, t = read_trajectory(PHANTOMS / "case7.trajectory.mrk.json")
    res = run_plan(PlanRequest(str(PHANTOMS / "case7.seg.nrrd"), tuple(e), tuple(t), robot=robot_by_name("r17"),
                               margin_mm=7.0))
    out = tmp_path_factory.mktemp("plan")
    return write_outputs(res, out, picture=False)["plan"]


class Controller:
    """The controller as a separate process (``python -m vcpp controller``), on a free port."""

    def __init__(self, tmp: Path, *args: str, port: int = 0):
        self.log = tmp / f"controller-{time.monotonic_ns()}.log"
        self.proc = subprocess.Popen([sys.executable, "-m", "vcpp", "controller", "--port", str(port), "--log",
                                      str(self.log), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        assert "listening" in line, line + self.proc.stderr.read()
        self.port = int(line.split(":")[1].split()[0])

    def events(self, kind: str) -> list[dict]:
        out = []
        for line in (self.log.read_text().splitlines() if self.log.exists() else []):
            ev = json.loads(line)
            if ev["event"] == kind:
                out.append(ev)
        return out

    def close(self) -> None:
        self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(5)
        except subprocess.TimeoutExpired:
            self.proc.kill()


class BRPRobotProcess:
    """A plain BRP robot (``Testing/brp_robot.py``) as a separate process; what it received is logged."""

    def __init__(self, tmp: Path, *args: str):
        self.log = tmp / f"brp-robot-{time.monotonic_ns()}.jsonl"
        self.proc = subprocess.Popen([sys.executable, str(Path(__file__).with_name("brp_robot.py")), "--log",
                                      str(self.log), *args], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        assert "listening" in line, line + self.proc.stderr.read()
        self.port = int(line.rsplit(":", 1)[1])

    def received(self) -> list[dict]:
        return [json.loads(x) for x in self.log.read_text().splitlines()] if self.log.exists() else []

    def close(self) -> None:
        self.proc.kill()
        self.proc.wait()


def _process_fixture(kind):
    """A fixture that starts ``kind(tmp_path, *args)`` processes on demand and closes them afterwards."""

    @pytest.fixture
    def fixture(tmp_path):
        made = []

        def make(*args):
            made.append(kind(tmp_path, *args))
            return made[-1]

        yield make
        for proc in made:
            proc.close()

    return fixture


controller = _process_fixture(Controller)
brp_robot = _process_fixture(BRPRobotProcess)


def waypoint_count(plan_file) -> int:
    return len(json.loads(Path(plan_file).read_text())["waypoints"])


def fine_move_tips(ws, a, b, step=0.25):
    """An independent sampler of the synchronous move a -> b: the tip at most ``step`` mm apart (RAS)."""
    from vcpp.robot.entry import transform_points

    rough = ws.robot.fk(ws.robot.interpolate(a, b, np.linspace(0.0, 1.0, 65)))
    n = 2 + int(np.ceil(np.linalg.norm(np.diff(rough, axis=0), axis=1).sum() / step))
    return transform_points(ws.robot_to_ras, ws.robot.fk(ws.robot.interpolate(a, b, np.linspace(0.0, 1.0, n))))


def tips_inside_margin(ws, ras):
    """Whether every RAS point's nearest voxel lies in the workspace's margin-shrunk volume."""
    ijk = np.rint(ras @ ws.tips.ras_to_ijk[:3, :3].T + ws.tips.ras_to_ijk[:3, 3]).astype(int)
    ok = np.all((ijk >= 0) & (ijk < np.array(ws.tips.shape)), axis=1)
    return ok.all() and bool(ws.tips.mask[tuple(ijk.T)].all())
