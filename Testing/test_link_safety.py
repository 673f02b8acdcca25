"""The robot link under faults a robotics engineer tries: Ctrl-C to a real process, a latched
emergency stop, a plan for another robot, loose targets, foreign names, and a log-friendly progress."""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import Controller, waypoint_count
from vcpp.errors import VCPPError
from vcpp.link.execution import PlanExecution
from vcpp.link.igtl import NDArrayMessage, RawMessage, StatusMessage, StringMessage, TransformMessage, encode
from vcpp.link.protocol import Connection, command
from vcpp.plan.document import load_plan


def _reached(path) -> list[int]:
    return [json.loads(x)["index"] for x in path.read_text().splitlines() if '"reached"' in x]


def test_ctrl_c_to_a_real_process_sends_stop_flushes_the_journal_and_exits_130(plan_file, controller, tmp_path):
    ctl = controller("--time-scale", "0.02")
    journal = tmp_path / "j.jsonl"
    proc = subprocess.Popen([sys.executable, "-m", "vcpp", "execute", str(plan_file), "--port", str(ctl.port),
                             "--journal", str(journal)], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not journal.exists() or len(_reached(journal)) < 5):
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, out + err
    assert "Traceback" not in err and "stopped" in out
    halts = ctl.events("halt")
    assert halts and halts[-1]["phase"] == "STOP"
    time.sleep(0.3)
    reached_by_robot = [e["index"] for e in ctl.events("reached")]
    # the journal is not behind the controller: every waypoint the robot reached is recorded
    assert _reached(journal)[-1] == reached_by_robot[-1]
    assert json.loads(journal.read_text().splitlines()[-1])["event"] == "stopped"


def test_emergency_latch_is_cleared_only_by_the_operator(plan_file, controller, tmp_path):
    ctl = controller("--time-scale", "0")
    c = Connection.connect("127.0.0.1", ctl.port, 5.0)
    c.send(command(1, "EMERGENCY"))
    time.sleep(0.3)
    c.close()
    report = PlanExecution(plan_file, port=ctl.port, journal=tmp_path / "j.jsonl").run()
    assert report.outcome == "failed" and "emergency stop is latched" in report.message
    assert "clear-emergency" in report.message
    assert not ctl.events("reached")
    r = subprocess.run([sys.executable, "-m", "vcpp", "clear-emergency", "--port", str(ctl.port)],
                       capture_output=True, text=True, timeout=30)
    assert r.returncode == 0 and "cleared" in r.stdout
    report = PlanExecution(plan_file, port=ctl.port, journal=tmp_path / "j.jsonl", resume=True).run()
    assert report.outcome == "done" and report.reached == waypoint_count(plan_file)


def test_a_plan_for_another_tube_is_refused_before_any_move(plan_file, controller):
    ctl = controller("--time-scale", "0", "--tube", "r23")
    report = PlanExecution(plan_file, port=ctl.port).run()
    assert report.outcome == "failed"
    assert "r23" in report.message and "r17" in report.message and "ROBOT_MISMATCH" in report.message
    assert not ctl.events("reached") and ctl.events("robot_mismatch")


class Raw:
    """A navigation speaking to the controller message by message."""

    def __init__(self, port):
        self.c = Connection.connect("127.0.0.1", port, 5.0)
        self.n = 0

    def phase(self, name):
        """The phase's STATUS; PLANNING and CALIBRATION have none in BRP: their ACK then."""
        self.n += 1
        self.c.send(command(self.n, name))
        if name in ("PLANNING", "CALIBRATION"):
            return self.ack(f"ACK_{self.n}")
        return self.status(name)

    def first(self, kind, device, timeout=3.0):
        """The first message of type ``kind`` named ``device`` (others are skipped)."""
        end = time.monotonic() + timeout
        while time.monotonic() < end:
            m = self.c.recv(0.1)
            if isinstance(m, kind) and m.device_name == device:
                return m
        raise AssertionError(f"no {kind.__name__} {device}")

    def ack(self, device, timeout=3.0):
        return self.first(StringMessage, device, timeout)

    def status(self, device, timeout=3.0):
        return self.first(StatusMessage, device, timeout)

    def target(self, i, q, tgt=None):
        if tgt is not None:
            self.c.send(TransformMessage(device_name=f"TGT_{i}", matrix=tgt))
        self.c.send(NDArrayMessage(device_name=f"JNT_{i}", array=np.asarray(q)))
        return self.status("TARGET")


def _ready(port, plan_id=True):
    nav = Raw(port)
    assert nav.phase("START_UP").code == 1
    nav.phase("PLANNING")
    if plan_id:
        nav.c.send(StringMessage(device_name="PLAN_ID", string="test-plan"))
    nav.phase("CALIBRATION")
    nav.c.send(TransformMessage(device_name="CLB_9", matrix=np.eye(4)))
    assert nav.status("CALIBRATION").code == 1
    assert nav.phase("TARGETING").code == 1
    # joint targets are streamed in MOVE_TO_TARGET only for a navigation that said which plan they are of
    assert nav.phase("MOVE_TO_TARGET").code == (1 if plan_id else 13)
    return nav


def test_loose_targets_are_refused(plan_file, controller):
    from vcpp.robot.kinematics import robot_by_name

    robot = robot_by_name("r17")
    good = np.array(load_plan(plan_file).q[0], float)
    ctl = controller("--time-scale", "0")
    nav = _ready(ctl.port, plan_id=False)
    assert nav.target(0, good).error_name == "NO_PLAN"  # joints without the plan they belong to
    nav.c.close()  # one navigation at a time
    time.sleep(0.2)
    nav = _ready(ctl.port)
    assert nav.target(0, good.astype(np.complex128)).error_name == "BAD_TARGET"  # complex values
    # after a refusal the sequence is broken: the next target is refused too, until MOVE_TO_TARGET again
    assert nav.target(0, good).error_name == "SEQUENCE_BROKEN"
    assert nav.phase("MOVE_TO_TARGET").code == 1
    assert nav.target(0, np.array([good[0], good[1], 1e300])).error_name == "BAD_TARGET"  # absurd rotation
    nav.phase("MOVE_TO_TARGET")
    assert nav.target(5000, good).error_name == "BAD_INDEX"  # far outside the sequence
    nav.phase("MOVE_TO_TARGET")
    far = np.eye(4)
    far[:3, 3] = robot.fk(good) + [1000.0, 0, 0]
    assert nav.target(0, good, tgt=far).error_name == "TARGET_MISMATCH"  # TGT 1000 mm from FK(JNT)
    nav.phase("MOVE_TO_TARGET")
    near = np.eye(4)
    near[:3, 3] = robot.fk(good) + [0.3, 0, 0]
    st = nav.target(0, good, tgt=near)
    assert st.code == 1 and st.error_name == "ACCEPTED"  # within 1 mm: the same waypoint
    assert not ctl.events("reached") or ctl.events("reached")[0]["index"] == 0


def test_a_utf8_device_name_from_a_peer_keeps_the_connection(controller):
    ctl = controller("--time-scale", "0")
    nav = Raw(ctl.port)
    # a peer's STRING whose device name is UTF-8 (not ASCII): read, ignored, the link stays up
    nav.c.send_raw(encode(RawMessage(raw_type="STRING", device_name="x", body=b"\x00\x03\x00\x02ok")).replace(
        b"x" + b"\x00" * 19, "Gerät".encode("utf-8").ljust(20, b"\x00"), 1))
    assert nav.phase("START_UP").code == 1
    with pytest.raises(VCPPError, match="not ASCII"):
        encode(StringMessage(device_name="Gerät", string="x"))


@pytest.mark.parametrize("protocol", ["stream", "brp"])
def test_progress_without_a_terminal_is_a_few_lines(plan_file, controller, protocol):
    ctl = controller("--time-scale", "0")
    # (plain BRP runs a TARGETING and a MOVE_TO_TARGET per waypoint: those are not progress lines)
    r = subprocess.run([sys.executable, "-m", "vcpp", "execute", str(plan_file), "--port", str(ctl.port),
                        "--protocol", protocol], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert "\r" not in r.stderr and len(r.stderr) < 5000 and r.stderr.count("\n") < 60
    last = [line for line in r.stderr.splitlines() if "100.0 %" in line][-1]
    # the progress reports what the tip path has swept, ending at the plan's swept coverage
    swept = json.loads(plan_file.read_text())["metrics"]["swept_coverage"]
    assert f"swept {100 * swept:5.1f} %" in last


def test_watchdog_halts_the_robot_when_the_navigation_freezes(plan_file, controller, tmp_path):
    # slow enough that the targets already sent outlast the watchdog's 1 s (it guards a moving robot)
    ctl = controller("--time-scale", "0.05")
    journal = tmp_path / "j.jsonl"
    proc = subprocess.Popen([sys.executable, "-m", "vcpp", "execute", str(plan_file), "--port", str(ctl.port),
                             "--journal", str(journal), "--quiet"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not journal.exists() or len(_reached(journal)) < 3):
            time.sleep(0.05)
        proc.send_signal(signal.SIGSTOP)  # the navigation freezes (no keep-alive, nothing read)
        frozen_at = time.monotonic()
        halts = []
        while time.monotonic() < frozen_at + 30 and not halts:  # the watchdog's period is 1 s
            time.sleep(0.05)
            halts = [e for e in ctl.events("halt") if e.get("reason") == "watchdog"]
        assert halts and time.monotonic() - frozen_at > 0.9  # not before the watchdog's period
        n_then = len(ctl.events("reached"))
        time.sleep(1.0)
        assert len(ctl.events("reached")) == n_then  # halted: nothing moves while the navigation is frozen
    finally:
        proc.send_signal(signal.SIGCONT)
        out, err = proc.communicate(timeout=30)
    # the navigation, woken, learns the robot stopped and ends without moving it further
    assert proc.returncode == 3 and "WATCHDOG" in out


def test_one_navigation_at_a_time_and_others_are_told_why(plan_file, controller):
    ctl = controller("--time-scale", "0.02")
    ex = PlanExecution(plan_file, port=ctl.port).start()
    try:
        time.sleep(1.0)
        for _ in range(20):  # garbage and curious clients do not displace the executor
            c = Connection.connect("127.0.0.1", ctl.port, 5.0)
            m = None
            end = time.monotonic() + 3
            while m is None and time.monotonic() < end:
                m = c.recv(0.1)
            c.close()
            assert isinstance(m, StatusMessage) and m.device_name == "BUSY"
        ex.stop()
        report = ex.wait(20)
    finally:
        ex.stop()
    assert report.outcome == "stopped" and report.reconnects == 0
    assert len(ctl.events("refused_connection")) == 20


def test_a_client_that_never_reads_does_not_freeze_the_controller(controller):
    from vcpp.link.protocol import keepalive_query

    ctl = controller("--time-scale", "0")
    flood = Connection.connect("127.0.0.1", ctl.port, 5.0)
    flood.sock.setsockopt(__import__("socket").SOL_SOCKET, __import__("socket").SO_RCVBUF, 4096)
    blob = encode(keepalive_query()) * 5000
    t0 = time.monotonic()
    for _ in range(40):
        try:
            flood.send_raw(blob)  # 200 000 requests (18 MB of answers), none ever read
        except Exception:
            break
    # the controller is not blocked in a send: it drops the flooding client and serves the next one
    deadline = time.monotonic() + 10
    served = False
    from vcpp.link.protocol import ConnectionLost

    while time.monotonic() < deadline and not served:
        c = Connection.connect("127.0.0.1", ctl.port, 5.0)
        try:
            c.send(command(1, "START_UP"))
            end = time.monotonic() + 1.0
            while time.monotonic() < end:
                m = c.recv(0.1)
                if isinstance(m, StatusMessage) and m.device_name == "START_UP":
                    served = True
                    break
        except ConnectionLost:
            time.sleep(0.1)  # told BUSY while the flooding client is still connected: try again
        c.close()
    flood.close()
    assert served and time.monotonic() - t0 < 30
    # the flooding client was dropped because it did not read (its answers piled up past the bound)
    assert any("does not read" in e.get("reason", "") for e in ctl.events("disconnected"))


def _robot_reached(*controllers) -> list[int]:
    return [e["index"] for c in controllers for e in c.events("reached")]


def _crash_controller_mid_plan(plan_file, tmp_path, keep_state: bool):
    """Execute; kill -9 the controller after 20 waypoints; restart it on the same port (with its
    state file or without); return the report and the two controllers."""
    state = ["--state", str(tmp_path / "robot-state.json")] if keep_state else []
    c1 = Controller(tmp_path, "--time-scale", "0.005", *state)
    ex = PlanExecution(plan_file, port=c1.port, journal=tmp_path / "j.jsonl", reconnect_for_s=30).start()
    try:
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and len(_robot_reached(c1)) < 20:
            time.sleep(0.02)
        c1.proc.kill()  # a crash: no goodbye, REACHED reports in flight are lost
        c1.proc.wait()
        c2 = Controller(tmp_path, "--time-scale", "0", *state, port=c1.port)
        try:
            report = ex.wait(120)
        finally:
            c2.close()
    finally:
        ex.stop()
    return report, c1, c2


def test_a_controller_killed_and_restarted_mid_plan_runs_each_waypoint_once(plan_file, tmp_path):
    report, c1, c2 = _crash_controller_mid_plan(plan_file, tmp_path, keep_state=True)
    assert report.outcome == "done" and report.reconnects >= 1
    # the robot kept its joints and progress over the restart: every waypoint exactly once, in order.
    # The kill may fall between the state's save and its "reached" line: then the last waypoint the
    # first controller reached is in its state file only (the one the restart loaded)
    (loaded,) = c2.events("state_loaded")
    (last,) = loaded["progress"].values()
    first = _robot_reached(c1)
    assert first in (list(range(last + 1)), list(range(last)))
    assert first[:1] == [0] and last >= 19
    assert _robot_reached(c2) == list(range(last + 1, waypoint_count(plan_file)))


def test_a_robot_that_is_not_where_the_plan_left_it_is_refused(plan_file, tmp_path):
    report, _, c2 = _crash_controller_mid_plan(plan_file, tmp_path, keep_state=False)  # restarted at home
    assert report.outcome == "failed" and "not where the plan left it" in report.message
    assert _robot_reached(c2) == []  # not one move from home toward the plan's next waypoint


def test_query_ids_are_echoed_exactly_as_sent(controller):
    ctl = controller("--time-scale", "0")
    c = Connection.connect("127.0.0.1", ctl.port, 5.0)
    got = {}
    for qid in ("0001", "ab12"):
        c.send(StringMessage(device_name=f"CMD_{qid}", string="START_UP"))
    c.send(TransformMessage(device_name="CLB_0007", matrix=np.eye(4)))
    c.send(TransformMessage(device_name="TGT_x9", matrix=np.eye(4)))
    end = time.monotonic() + 3
    while time.monotonic() < end and len(got) < 4:
        m = c.recv(0.1)
        if m is not None and m.device_name.startswith("ACK_"):
            got[m.device_name] = m
    c.close()
    # a BRP navigation checks the acknowledgement against the query it sent, letter by letter
    assert set(got) == {"ACK_0001", "ACK_ab12", "ACK_0007", "ACK_x9"}
    assert got["ACK_0001"].string == "START_UP"


def test_a_second_navigation_waits_for_the_robot_and_gives_up_saying_why(plan_file, controller):
    ctl = controller("--time-scale", "0.02")
    first = PlanExecution(plan_file, port=ctl.port).start()
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline and not ctl.events("reached"):  # the first one drives the robot
            time.sleep(0.02)
        second = PlanExecution(plan_file, port=ctl.port, reconnect_for_s=1.0).run()
        # BUSY is retried (it may be our own half-open link) until the reconnect budget is spent
        assert second.outcome == "failed" and "serves another navigation" in second.message
        assert second.reconnects >= 2 and second.reached == 0
    finally:
        first.stop()
    assert first.wait(20).outcome == "stopped" and first.report.reconnects == 0


def test_a_plan_with_suction_off_moves_says_the_link_does_not_carry_the_flag(tmp_path, controller):
    from vcpp.outputs.files import write_outputs
    from vcpp.plan.document import PlannerParams, PlanRequest
    from vcpp.planning.pipeline import plan_prepared, prepare
    from vcpp.volume.markups import read_trajectory

    from conftest import PHANTOMS

    e, t = read_trajectory(PHANTOMS / "case7.trajectory.mrk.json")
    req = PlanRequest(str(PHANTOMS / "case7.seg.nrrd"), tuple(e), tuple(t), params=PlannerParams(planner="aspiration"))
    res = plan_prepared(req, prepare(req))
    off = int((~res.suction[1:]).sum())
    assert off > 0  # its relocations leave the margin
    plan = write_outputs(res, tmp_path / "p", picture=False)["plan"]
    rows = (tmp_path / "p" / "waypoints.csv").read_text().splitlines()
    assert rows[0].endswith(",suction") and sum(r.endswith(",off") for r in rows[2:]) == off
    ctl = controller("--time-scale", "0")
    r = subprocess.run([sys.executable, "-m", "vcpp", "execute", str(plan), "--port", str(ctl.port)],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert f"{off} of {len(res.plan) - 1} moves are planned with suction off" in r.stderr


def test_the_robot_executes_a_plan_in_its_estimated_time(tmp_path, controller):
    """The controller moves each waypoint at the actuator limits as the estimate does: the moves it
    makes add up to the plan's est_time_s (a planner that sweeps as it moves: no dwell). Counted in the
    robot's own motion time, not on a wall clock (the benchmark measures the wall clock)."""
    from vcpp.outputs.files import write_outputs
    from vcpp.plan.document import PlannerParams, PlanRequest
    from vcpp.planning.pipeline import plan_prepared, prepare
    from vcpp.volume.markups import read_trajectory

    from conftest import PHANTOMS

    e, t = read_trajectory(PHANTOMS / "case7.trajectory.mrk.json")
    req = PlanRequest(str(PHANTOMS / "case7.seg.nrrd"), tuple(e), tuple(t), params=PlannerParams(planner="aspiration"))
    res = plan_prepared(req, prepare(req))
    plan = write_outputs(res, tmp_path / "p", picture=False)["plan"]
    ctl = controller("--time-scale", "0")
    r = subprocess.run([sys.executable, "-m", "vcpp", "execute", str(plan), "--port", str(ctl.port), "--quiet"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    moves = [ev["motion_s"] for ev in ctl.events("reached") if ev["index"] >= 1]  # waypoint 0: from home
    assert len(moves) == len(res.plan) - 1
    assert sum(moves) == pytest.approx(res.metrics["est_time_s"], rel=1e-9)
