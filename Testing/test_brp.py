"""The BRP protocol in both directions, written from the ProstateBRP protocol (not from its code).

Robot side: `vcpp controller` through the ten scenarios of the BRP reference suite, each message
checked in order as its navigation simulator checks them (type, name, code, ACK IDs as sent, STRING
encoding 3). The targets are ones this robot's tubes reach: the suite's own (20, 40, 50) mm is a
prostate robot's and lies 45 mm off this robot's axis. Navigation side: `vcpp execute` against a
plain BRP robot process (``brp_robot.py``) that knows nothing of the streaming extension.
"""

from __future__ import annotations

import json
import math
import time

import numpy as np
import pytest

from conftest import rotation, waypoint_count
from vcpp.link.execution import PlanExecution
from vcpp.link.igtl import QueryMessage, StatusMessage, StringMessage, TransformMessage
from vcpp.link.protocol import Connection

R = 17.0  # the controller's default tube (r17): curvature radius, mm


def reachable_tip(l1: float = 20.0, l2: float = 10.0, alpha: float = 0.7) -> np.ndarray:
    """A tip the r17 robot reaches, by the constant-curvature formula of the paper (robot frame, mm)."""
    d = R * (1 - math.cos(l2 / R))
    return np.array([math.sin(alpha) * d, -math.cos(alpha) * d, l1 + R * math.sin(l2 / R)])


def registration() -> np.ndarray:
    m = np.eye(4)
    m[:3, :3] = rotation(10, -20, 30)
    m[:3, 3] = [12.0, -40.0, 7.5]
    return m


def pose_at(reg: np.ndarray, p_robot: np.ndarray) -> np.ndarray:
    m = reg.copy()
    m[:3, 3] = reg[:3, :3] @ p_robot + reg[:3, 3]
    return m


class Navigation:
    """A BRP navigation: every answer must be the next message, as the reference suite reads them."""

    def __init__(self, port: int):
        self.c = Connection.connect("127.0.0.1", port, 5.0)

    def next(self, timeout: float = 5.0):
        m = self.c.recv(timeout)
        assert m is not None, "timeout"
        return m

    def string(self, name: str, text: str) -> None:
        m = self.next()
        assert isinstance(m, StringMessage) and m.device_name == name and m.string == text, m
        assert m.encoding == 3  # BRP peers accept US-ASCII strings only

    def status(self, name: str, code: int, error_name: str | None = None) -> StatusMessage:
        m = self.next()
        assert isinstance(m, StatusMessage) and m.device_name == name and m.code == code, m
        if error_name is not None:
            assert m.error_name == error_name, m
        return m

    def transform(self, name: str, matrix: np.ndarray | None = None) -> TransformMessage:
        m = self.next()
        assert isinstance(m, TransformMessage) and m.device_name == name, m
        if matrix is not None:  # a TRANSFORM carries the upper 3 x 4 (float32)
            assert np.allclose(m.matrix[:3], matrix[:3], atol=1e-4), (m.matrix, matrix)
        return m

    def command(self, qid: str, phase: str) -> None:
        self.c.send(StringMessage(device_name=f"CMD_{qid}", string=phase))
        self.string(f"ACK_{qid}", phase)
        self.status("CURRENT_STATUS", 1, phase)

    def send_transform(self, name: str, matrix: np.ndarray) -> None:
        self.c.send(TransformMessage(device_name=name, matrix=matrix))

    def up_to_calibration(self) -> None:
        self.command("0001", "START_UP")
        self.status("START_UP", 1)
        self.command("0002", "PLANNING")
        self.command("0003", "CALIBRATION")

    def up_to_targeting(self, reg: np.ndarray) -> None:
        self.up_to_calibration()
        self.send_transform("CLB_0004", reg)
        self.transform("ACK_0004", reg)
        self.status("CALIBRATION", 1)
        self.command("0005", "TARGETING")
        self.status("TARGETING", 1)

    def target(self, pose: np.ndarray) -> None:
        self.send_transform("TGT_0006", pose)
        self.transform("ACK_0006", pose)
        self.status("TARGET", 1)
        self.transform("TARGET")

    def position(self) -> np.ndarray:
        self.c.send(QueryMessage(prefix="GET", data_type="TRANS", device_name="CURRENT_POSITION"))
        return self.transform("CURRENT_POSITION").matrix


def _positions_then(nav: Navigation, timeout: float = 10.0):
    """CURRENT_POSITION transforms while the robot moves: how many, and the first other message."""
    updates = 0
    while True:
        m = nav.next(timeout)
        if not (isinstance(m, TransformMessage) and m.device_name == "CURRENT_POSITION"):
            return updates, m
        updates += 1


def _move(nav: Navigation) -> tuple[int, TransformMessage]:
    """MOVE_TO_TARGET: positions on the way, then STATUS MOVE_TO_TARGET OK and the position."""
    nav.command("0007", "MOVE_TO_TARGET")
    updates, m = _positions_then(nav)
    assert isinstance(m, StatusMessage) and m.device_name == "MOVE_TO_TARGET" and m.code == 1, m
    return updates, nav.transform("CURRENT_POSITION")


def _targeted(controller, *args: str) -> tuple[Navigation, np.ndarray]:
    """A controller process with ``args``, taken through the phases to an accepted target."""
    nav, reg = Navigation(controller(*args).port), registration()
    target = pose_at(reg, reachable_tip())
    nav.up_to_targeting(reg)
    nav.target(target)
    return nav, target


def test_1_normal_operation(controller):
    nav, target = _targeted(controller, "--time-scale", "0.05")
    updates, arrived = _move(nav)
    assert updates >= 3  # 20 mm at 2.5 mm/s x 0.05 = 0.4 s, streamed every 50 ms
    assert np.allclose(arrived.matrix[:3, 3], target[:3, 3], atol=1e-4)  # IK then FK: where it was sent
    nav.command("0008", "MANUAL")
    nav.status("MANUAL", 1)
    assert np.allclose(nav.position()[:3, 3], target[:3, 3], atol=1e-4)
    nav.c.send(QueryMessage(prefix="GET", data_type="STATUS", device_name="CURRENT_STATUS"))
    nav.status("MANUAL", 1)
    nav.command("0009", "STOP")
    nav.status("STOP", 1)
    nav.command("0010", "EMERGENCY")
    nav.status("EMERGENCY", 1)


def test_2_start_up_error(controller):
    nav = Navigation(controller("--startup-error").port)
    nav.command("0001", "START_UP")
    nav.status("START_UP", 13)  # STATUS_NOT_READY


def test_3_calibration_error(controller):
    nav = Navigation(controller().port)
    nav.up_to_calibration()
    ones = np.ones((4, 4))  # not a rigid transform
    nav.send_transform("CLB_0004", ones)
    nav.transform("ACK_0004", ones)
    nav.status("CALIBRATION", 10)  # STATUS_CONFIG_ERROR
    nav.command("0005", "TARGETING")
    nav.status("TARGETING", 13)  # still not calibrated


def test_4_targeting_without_calibration(controller):
    nav = Navigation(controller().port)
    nav.up_to_calibration()
    nav.command("0005", "TARGETING")
    nav.status("TARGETING", 13)


def test_5_out_of_range(controller):
    nav = Navigation(controller().port)
    nav.up_to_targeting(np.eye(4))
    far = np.eye(4)
    far[2, 3] = 5000.0
    nav.send_transform("TGT_0006", far)
    nav.transform("ACK_0006", far)
    nav.status("TARGET", 10)
    nav.command("0007", "MOVE_TO_TARGET")  # the refused target is not moved to
    nav.status("MOVE_TO_TARGET", 13)


@pytest.mark.parametrize("halt", ["STOP", "EMERGENCY"])
def test_6_7_stop_and_emergency_while_moving(controller, halt):
    nav, target = _targeted(controller, "--time-scale", "0.2")  # the move takes 1.6 s
    nav.command("0007", "MOVE_TO_TARGET")
    for _ in range(6):
        nav.transform("CURRENT_POSITION")
    nav.c.send(StringMessage(device_name="CMD_0008", string=halt))
    seen = []
    while True:  # positions already on their way may come first; then ACK, CURRENT_STATUS, STATUS
        m = nav.next(2.0)
        if isinstance(m, TransformMessage) and m.device_name == "CURRENT_POSITION" and not seen:
            continue
        seen.append((m.type_name, m.device_name, getattr(m, "code", None), getattr(m, "error_name", None)))
        if len(seen) == 3:
            break
    assert seen == [("STRING", "ACK_0008", None, None), ("STATUS", "CURRENT_STATUS", 1, halt), ("STATUS", halt, 1, "")]
    first = nav.position()
    time.sleep(0.4)
    second = nav.position()
    assert np.allclose(first, second)  # halted
    assert np.linalg.norm(first[:3, 3] - target[:3, 3]) > 1.0  # short of the target
    nav.command("0009", "MOVE_TO_TARGET")
    nav.status("MOVE_TO_TARGET", 13)  # nothing to move to (and latched after EMERGENCY)


def test_8_move_to_target_without_target(controller):
    nav = Navigation(controller().port)
    nav.up_to_targeting(np.eye(4))
    nav.command("0007", "MOVE_TO_TARGET")
    nav.status("MOVE_TO_TARGET", 13)


def test_9_accidental_move_command_in_manual_mode(controller):
    nav, target = _targeted(controller, "--time-scale", "0.05")
    _move(nav)
    nav.command("0008", "MANUAL")
    nav.status("MANUAL", 1)
    nav.command("0009", "MOVE_TO_TARGET")
    nav.status("MOVE_TO_TARGET", 13)
    time.sleep(0.3)
    assert np.allclose(nav.position()[:3, 3], target[:3, 3], atol=1e-4)  # the robot did not move


def test_10_hardware_error_during_operation(controller):
    nav, target = _targeted(controller, "--time-scale", "0.2", "--hardware-error-after", "0.3")
    nav.command("0007", "MOVE_TO_TARGET")
    _, m = _positions_then(nav)
    assert isinstance(m, StatusMessage) and m.device_name == "MOVE_TO_TARGET" and m.code == 18  # HARDWARE_FAILURE
    first = nav.position()
    time.sleep(0.3)
    assert np.allclose(first, nav.position())  # halted where it failed
    assert np.linalg.norm(first[:3, 3] - target[:3, 3]) > 1.0


def test_a_tube_rotation_on_the_axis_is_taken_from_the_pose(controller):
    """With the inner tube drawn in, the tip position cannot say the rotation: the pose's rotation does."""
    nav = Navigation(controller("--time-scale", "0").port)
    reg = registration()
    nav.up_to_targeting(reg)
    turn = 1.2
    target = pose_at(reg, np.array([0.0, 0.0, 15.0]))
    c, s = math.cos(turn), math.sin(turn)
    target[:3, :3] = reg[:3, :3] @ np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    nav.target(target)
    _, arrived = _move(nav)
    assert np.allclose(arrived.matrix, target, atol=1e-4)


# ------------------------------------------------------------ navigation side ---
BRP_MESSAGES = {("STRING", "CMD_"), ("TRANSFORM", "CLB_"), ("TRANSFORM", "TGT_"), ("GET_STATUS", "CURRENT_STATUS"),
                ("GET_TRANS", "CURRENT_POSITION")}


def _is_brp(m: dict) -> bool:
    return any(m["type"] == t and m["device"].startswith(d) for t, d in BRP_MESSAGES)


def test_execute_drives_a_plain_brp_robot_with_brp_messages_only(plan_file, brp_robot, tmp_path):
    robot = brp_robot()
    n = waypoint_count(plan_file)
    journal = tmp_path / "j.jsonl"
    report = PlanExecution(plan_file, port=robot.port, journal=journal).run()  # protocol auto
    assert report.outcome == "done" and report.reached == n and report.protocol == "brp", report
    got = robot.received()
    # the one non-BRP message: the question whether it speaks the extension, which it ignored
    assert [(m["type"], m["device"]) for m in got if not _is_brp(m)] == [("GET_STRING", "CAPABILITIES")]
    assert {m["encoding"] for m in got if m["type"] == "STRING"} == {3}  # US-ASCII, as BRP robots require
    phases = [m["string"] for m in got if m["type"] == "STRING"]
    assert phases == ["START_UP", "PLANNING", "CALIBRATION"] + ["TARGETING", "MOVE_TO_TARGET"] * n
    tgts = [int(m["device"][4:]) for m in got if m["device"].startswith("TGT_")]
    assert tgts == list(range(n))  # one TGT_ per TARGETING, in order, each once
    assert [json.loads(x)["index"] for x in journal.read_text().splitlines() if '"reached"' in x] == list(range(n))


def test_a_brp_robot_that_thinks_silently_over_a_target_is_not_taken_for_a_lost_link(plan_file, brp_robot):
    robot = brp_robot("--think-first", "2.5")  # longer than the streaming link's 1.5 s of silence
    report = PlanExecution(plan_file, port=robot.port).run()
    assert report.outcome == "done" and report.reconnects == 0 and report.protocol == "brp"


def test_a_brp_robot_that_answers_the_capabilities_query_with_an_error_is_driven_in_plain_brp(plan_file, brp_robot):
    robot = brp_robot("--answer-unknown")  # STATUS CAPABILITIES 12 (unknown instruction) to GET_STRING
    report = PlanExecution(plan_file, port=robot.port).run()
    assert report.outcome == "done" and report.protocol == "brp", report


def test_forced_stream_against_a_brp_robot_is_refused_before_any_move(plan_file, brp_robot):
    robot = brp_robot()
    report = PlanExecution(plan_file, port=robot.port, protocol="stream").run()
    assert report.outcome == "failed" and "does not announce the streaming extension" in report.message
    assert not [m for m in robot.received() if m["device"].startswith("TGT_")]


@pytest.mark.parametrize("fault, reached, words", [
    (("--startup-error",), 0, "START_UP"),
    (("--out-of-range-at", "4"), 4, "OUT_OF_RANGE"),
    (("--hardware-error-at", "3"), 3, "HARDWARE_FAILURE"),
])
def test_execute_stops_cleanly_when_a_brp_robot_reports_an_error(plan_file, brp_robot, fault, reached, words):
    robot = brp_robot(*fault)
    report = PlanExecution(plan_file, port=robot.port).run()
    assert report.outcome == "failed" and words in report.message and report.reached == reached, report
    assert [m["string"] for m in robot.received() if m["type"] == "STRING"][-1] == "STOP"  # halted on the way out


def test_stop_during_a_brp_execution_sends_stop(plan_file, controller):
    ctl = controller("--time-scale", "0.02")
    ex = PlanExecution(plan_file, port=ctl.port, protocol="brp").start()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and len(ctl.events("reached")) < 3:
        time.sleep(0.02)
    ex.stop()
    report = ex.wait(20)
    assert report.outcome == "stopped" and report.protocol == "brp"
    assert ctl.events("halt")[-1]["phase"] == "STOP"


def test_brp_execution_survives_dropped_connections_each_waypoint_once(plan_file, controller):
    ctl = controller("--time-scale", "0", "--drop-every", "400")
    n = waypoint_count(plan_file)
    report = PlanExecution(plan_file, port=ctl.port, protocol="brp").run()
    assert report.outcome == "done" and report.reconnects >= 2 and report.reached == n
    # the robot's moves: one per waypoint (BRP targets carry no index: count them and check the last)
    reached = ctl.events("reached")
    assert len(reached) == n
    from vcpp.plan.document import load_plan

    doc = load_plan(plan_file)
    assert np.allclose(reached[-1]["q"][:2], doc.q[-1][:2], atol=1e-4)


def test_the_controller_announces_the_extension_and_auto_uses_it(plan_file, controller):
    ctl = controller("--time-scale", "0")
    report = PlanExecution(plan_file, port=ctl.port).run()
    assert report.outcome == "done" and report.protocol == "stream"
    assert all(e["index"] >= 0 for e in ctl.events("reached"))  # joint targets with their waypoint index


def test_a_stopped_brp_execution_resumes_from_its_journal_each_waypoint_once(plan_file, controller, tmp_path):
    state = str(tmp_path / "robot.json")
    slow = controller("--time-scale", "0.02", "--state", state)
    journal = tmp_path / "j.jsonl"
    ex = PlanExecution(plan_file, port=slow.port, journal=journal, protocol="brp").start()
    deadline = time.monotonic() + 30

    def recorded() -> int:  # what the navigation itself has seen reached (its journal), not the robot's log
        return journal.read_text().count('"reached"') if journal.exists() else 0
    while time.monotonic() < deadline and recorded() < 5:
        time.sleep(0.02)
    ex.stop()
    first = ex.wait(20)
    assert first.outcome == "stopped" and first.reached >= 5
    slow.close()
    # the same robot (its joints kept in the state file) at full speed: the resumed run finds it where
    # it halted, on the way to the next waypoint, and goes on from there
    fast = controller("--time-scale", "0", "--state", state)
    report = PlanExecution(plan_file, port=fast.port, journal=journal, resume=True, protocol="brp").run()
    n = waypoint_count(plan_file)
    assert report.outcome == "done" and report.reached == n
    assert len(slow.events("reached")) + len(fast.events("reached")) == n  # no move repeated, none skipped
    reached = [json.loads(x)["index"] for x in journal.read_text().splitlines() if '"reached"' in x]
    assert reached == list(range(n))


def test_a_new_workphase_halts_a_move_in_progress(controller):
    nav, target = _targeted(controller, "--time-scale", "0.2")
    nav.command("0007", "MOVE_TO_TARGET")
    for _ in range(3):
        nav.transform("CURRENT_POSITION")
    nav.c.send(StringMessage(device_name="CMD_0008", string="TARGETING"))
    while not isinstance(m := nav.next(), StringMessage):
        pass
    assert m.device_name == "ACK_0008"
    nav.status("CURRENT_STATUS", 1, "TARGETING")
    nav.status("TARGETING", 1)
    first = nav.position()
    time.sleep(0.3)
    assert np.allclose(first, nav.position()) and np.linalg.norm(first[:3, 3] - target[:3, 3]) > 1.0


def test_a_brp_robot_that_reports_its_position_only_while_moving(plan_file, brp_robot, tmp_path):
    robot = brp_robot("--no-position-answer")  # as older reference robots: GET_TRANS goes unanswered
    journal = tmp_path / "j.jsonl"
    ex = PlanExecution(plan_file, port=robot.port, journal=journal).start()
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and (not journal.exists() or journal.read_text().count('"reached"') < 3):
        time.sleep(0.02)
    ex.stop()
    first = ex.wait(20)
    # a first run needs no position: nothing has been reached that the robot could have left
    assert first.outcome == "stopped" and first.reached >= 3, first
    # resuming does: the robot must say where it is before it is moved again
    report = PlanExecution(plan_file, port=robot.port, journal=journal, resume=True).run()
    assert report.outcome == "failed" and "does not say where it is" in report.message
    assert report.reached == first.reached
