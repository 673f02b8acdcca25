"""The robot link: a plan executed against the simulated controller process on real loopback sockets."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from conftest import Controller, free_port, waypoint_count
from vcpp import VCPPError
from vcpp.link.igtl import StringMessage
from vcpp.link.execution import PlanExecution
from vcpp.link.protocol import Connection


def assert_each_once_in_order(ctl: Controller, n: int) -> None:
    idx = [e["index"] for e in ctl.events("reached")]
    assert idx == list(range(n))


def test_whole_plan_executed_once_in_order(plan_file, controller, tmp_path):
    ctl = controller("--time-scale", "0")
    ex = PlanExecution(plan_file, port=ctl.port, journal=tmp_path / "j.jsonl")
    report = ex.run()
    n = waypoint_count(plan_file)
    assert report.outcome == "done" and report.reached == n
    assert_each_once_in_order(ctl, n)
    # the joints the controller ended at are the plan's last configuration
    last_q = json.loads(Path(plan_file).read_text())["waypoints"][-1]["q"]
    assert np.allclose(ctl.events("reached")[-1]["q"], last_q)
    journal = [json.loads(x) for x in (tmp_path / "j.jsonl").read_text().splitlines()]
    assert [j["index"] for j in journal if j["event"] == "reached"] == list(range(n))
    assert journal[-1]["event"] == "done"
    # progress events reached the queue, ending with 'done'
    events = []
    while not ex.events.empty():
        events.append(ex.events.get_nowait())
    assert events[-1].kind == "done" and sum(e.kind == "reached" for e in events) == n


def test_dropped_connections_resume_without_skipping_or_repeating(plan_file, controller):
    ctl = controller("--time-scale", "0", "--drop-every", "200")
    report = PlanExecution(plan_file, port=ctl.port).run()
    n = waypoint_count(plan_file)
    assert report.outcome == "done" and report.reconnects >= 3
    assert_each_once_in_order(ctl, n)
    assert len(ctl.events("disconnected")) >= 3


def test_killed_client_resumes_from_its_journal(plan_file, controller, tmp_path):
    ctl = controller("--time-scale", "0.0005")
    journal = tmp_path / "crash.jsonl"
    cmd = [sys.executable, "-m", "vcpp", "execute", str(plan_file), "--port", str(ctl.port), "--journal", str(journal),
           "--quiet"]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if journal.exists() and journal.read_text().count('"reached"') > 100:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)  # a crash: no STOP, no goodbye
    proc.wait()
    n = waypoint_count(plan_file)
    partial = len(ctl.events("reached"))
    assert 0 < partial < n
    r = subprocess.run(cmd + ["--resume"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert f"done: {n} of {n}" in r.stdout
    assert_each_once_in_order(ctl, n)


def test_stall_is_noticed_and_survived(plan_file, controller):
    ctl = controller("--time-scale", "0", "--stall-after", "40", "--stall-seconds", "2.5")
    t0 = time.monotonic()
    ex = PlanExecution(plan_file, port=ctl.port, silence_s=1.0)  # the stall outlasts the silence it tolerates
    report = ex.run()
    assert report.outcome == "done" and report.reconnects >= 1
    assert_each_once_in_order(ctl, waypoint_count(plan_file))
    assert time.monotonic() - t0 < 30


def test_corrupted_feedback_is_skipped(plan_file, controller):
    ctl = controller("--time-scale", "0", "--corrupt-sent", "60")
    ex = PlanExecution(plan_file, port=ctl.port)
    report = ex.run()
    assert report.outcome == "done"
    assert_each_once_in_order(ctl, waypoint_count(plan_file))


def test_refused_target_fails_cleanly_with_the_robot_stopped(plan_file, controller):
    ctl = controller("--time-scale", "0", "--refuse", "25")
    report = PlanExecution(plan_file, port=ctl.port).run()
    assert report.outcome == "failed" and "waypoint 25" in report.message
    reached = [e["index"] for e in ctl.events("reached")]
    assert reached == list(range(len(reached))) and 25 not in reached
    assert ctl.events("halt")  # STOP was sent


def test_stop_halts_the_robot(plan_file, controller):
    ctl = controller("--time-scale", "0.02")
    ex = PlanExecution(plan_file, port=ctl.port).start()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and ex.last < 5:
        time.sleep(0.02)
    ex.stop()
    report = ex.wait(10)
    assert report.outcome == "stopped" and 5 <= report.reached < waypoint_count(plan_file)
    assert ctl.events("halt")[-1]["phase"] == "STOP"
    time.sleep(0.3)
    assert len(ctl.events("reached")) <= report.reached + 1  # nothing moves after the stop


def test_invalid_plan_sends_nothing(plan_file, controller, tmp_path):
    doc = json.loads(Path(plan_file).read_text())
    doc["waypoints"][3]["q"][1] = 50.0  # beta2 > 0: the outer tube beyond its limit
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(doc))
    ctl = controller("--time-scale", "0")
    with pytest.raises(VCPPError, match="waypoint 3 .* outside the joint limits"):
        PlanExecution(bad, port=ctl.port)
    time.sleep(0.2)
    assert not ctl.events("received")


def test_garbage_closes_that_connection_and_the_server_keeps_serving(plan_file, controller):
    ctl = controller("--time-scale", "0")
    s = socket.create_connection(("127.0.0.1", ctl.port))
    s.sendall(os.urandom(200))
    s.settimeout(5)
    assert s.recv(10) == b""  # the controller hung up
    s.close()
    conn = Connection.connect("127.0.0.1", ctl.port)
    conn.send(StringMessage(device_name="CMD_1", string="START_UP"))
    got = [conn.recv(2.0) for _ in range(3)]
    assert [m.device_name for m in got] == ["ACK_1", "CURRENT_STATUS", "START_UP"] and got[2].code == 1
    conn.close()


def test_emergency_latches_until_start_up(controller):
    ctl = controller("--time-scale", "0")
    conn = Connection.connect("127.0.0.1", ctl.port)

    def phase(n, name):
        conn.send(StringMessage(device_name=f"CMD_{n}", string=name))
        ackm, current, st = conn.recv(2.0), conn.recv(2.0), conn.recv(2.0)
        assert ackm.device_name == f"ACK_{n}" and current.device_name == "CURRENT_STATUS"
        assert st.device_name == name
        return st

    assert phase(1, "EMERGENCY").code == 1
    assert phase(2, "MANUAL").code == 13  # igtl STATUS_NOT_READY: latched
    assert phase(3, "START_UP").code == 1
    assert phase(4, "MANUAL").code == 1
    conn.close()


def test_header_version_2_when_asked_and_the_controller_answers_in_kind(plan_file, controller):
    ctl = controller("--time-scale", "0")
    ex = PlanExecution(plan_file, port=ctl.port, header_version=2)
    assert ex.run().outcome == "done"
    conn = Connection.connect("127.0.0.1", ctl.port, version=2)
    conn.send(StringMessage(device_name="CMD_1", string="START_UP", metadata={"client": "test"}))
    ackm = conn.recv(2.0)
    assert ackm.device_name == "ACK_1" and ackm.header_version == 2
    conn.close()


def test_no_controller_fails_fast_with_a_clear_message(plan_file):
    port = free_port()  # nothing listens there
    t0 = time.monotonic()
    report = PlanExecution(plan_file, port=port, connect_timeout=0.3).run()
    assert report.outcome == "failed" and "cannot reach the robot controller" in report.message
    assert report.reached == 0 and time.monotonic() - t0 < 10


def test_a_finished_plan_resumed_says_so_and_records_nothing_new(plan_file, controller, tmp_path):
    ctl = controller("--time-scale", "0")
    journal = tmp_path / "j.jsonl"
    base = [sys.executable, "-m", "vcpp", "execute", str(plan_file), "--port", str(ctl.port), "--quiet"]
    r = subprocess.run(base + ["--journal", str(journal)], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    n = waypoint_count(plan_file)
    before = journal.read_bytes()
    moves = len(ctl.events("reached"))
    assert moves == n
    # resumed from its own journal: finished, nothing sent, the journal as it was
    r = subprocess.run(base + ["--journal", str(journal), "--resume"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.startswith("already finished") and "nothing was sent" in r.stdout
    assert journal.read_bytes() == before and len(ctl.events("reached")) == moves
    # a new journal against the controller that finished the plan: its word is recorded once, no 'reached'
    fresh = tmp_path / "fresh.jsonl"
    r = subprocess.run(base + ["--journal", str(fresh)], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and "already finished" in r.stdout and "controller reports" in r.stdout
    events = [json.loads(x)["event"] for x in fresh.read_text().splitlines()]
    assert events == ["start", "finished_before"] and len(ctl.events("reached")) == moves
    from vcpp.plan.journal import read_journal

    assert read_journal(fresh).last_reached == n - 1  # a re-plan from this journal starts at the end


def test_a_plan_document_in_memory_runs_as_its_file_does(plan_file, controller, tmp_path):
    """The Slicer module executes the plan document of the scene, with no temporary file."""
    from vcpp.plan.document import PlanDocument, load_plan

    doc = load_plan(plan_file)
    memory = PlanDocument(list(doc.kind), doc.q.copy(), doc.tip_ras.copy(), doc.voxel.copy(), request=doc.request,
                          robot=doc.robot, robot_to_ras=doc.robot_to_ras, grid_ijk_to_ras=doc.grid_ijk_to_ras,
                          grid_shape=doc.grid_shape, metrics=dict(doc.metrics))
    ctl = controller("--time-scale", "0")
    report = PlanExecution(memory, port=ctl.port, journal=tmp_path / "j.jsonl").run()
    assert report.outcome == "done" and report.reached == len(doc)
    assert_each_once_in_order(ctl, len(doc))
    start = json.loads((tmp_path / "j.jsonl").read_text().splitlines()[0])
    assert start["plan_id"] == doc.plan_id and "in memory" in start["plan"]


def test_the_streaming_link_switches_the_suction_as_the_plan_says_across_a_dropped_connection(plan_file, controller):
    """suction/1: the controller runs each move with the suction the plan's flag gives the waypoint it
    moves into (off into sheathed vias), its log says so per waypoint; a new connection says the state
    again before its first target (here the link drops every 150 messages)."""
    from vcpp.plan.document import load_plan

    doc = load_plan(plan_file)
    assert doc.suction is not None and (~doc.suction[1:]).any() and doc.suction[1:].any()
    ctl = controller("--time-scale", "0", "--drop-every", "150")
    phases = []
    rep = PlanExecution(plan_file, port=ctl.port, callback=lambda ev: phases.append(ev.message)
                        if ev.kind == "phase" else None).run()
    assert rep.outcome == "done" and rep.reconnects >= 2
    reached = {e["index"]: e["suction"] for e in ctl.events("reached")}
    assert sorted(reached) == list(range(len(doc)))
    assert [reached[i] for i in range(1, len(doc))] == doc.suction[1:].tolist()
    assert any("the link switches the suction" in m for m in phases)


def test_a_plain_brp_robot_is_told_nothing_of_suction_and_the_operator_is(plan_file, controller):
    from vcpp.plan.document import load_plan

    doc = load_plan(plan_file)
    ctl = controller("--time-scale", "0")
    phases = []
    rep = PlanExecution(plan_file, port=ctl.port, protocol="brp",
                        callback=lambda ev: phases.append(ev.message) if ev.kind == "phase" else None).run()
    assert rep.outcome == "done"
    off = int((~doc.suction[1:]).sum())
    assert any(f"{off} of {len(doc) - 1} moves are planned with suction off" in m and "console" in m for m in phases)
    assert not any(e["device"].startswith("SUC_") for e in ctl.events("received") if "device" in e)
