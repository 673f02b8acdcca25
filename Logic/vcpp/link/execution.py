"""Executing a plan on the robot: exactly once, in order, stoppable, surviving dropped connections.

:class:`PlanExecution` validates the plan before the first byte goes out, asks the
controller whether it speaks the streaming extension, goes through the BRP phases,
sends the registration, and then either streams joint targets with at most
``window`` in flight (the extension) or runs one TARGETING + ``TGT_`` +
MOVE_TO_TARGET cycle per waypoint (plain BRP, ``protocol="brp"`` or when the
controller does not announce the extension). A waypoint counts as done only when
the robot reports it reached. A keep-alive notices a silent (half-open) connection within
``silence_s``; then it reconnects with back-off, asks the controller for the
last waypoint it reached of this plan, and resumes from the next one: none
skipped, none sent twice after being reached. A journal (JSON lines, fsync'd)
makes that hold across a crash of our own process (``resume=True``).

It runs in a thread: the Slicer module and the CLI start it and read
:class:`Progress` events from ``events`` (a queue) or a callback; ``stop()``
sends STOP at once. Every way it ends leaves the robot halted and a report.
"""

from __future__ import annotations

import json
import os
import queue
import threading
import time
from dataclasses import dataclass, field
from typing import Callable

import numpy as np

from .. import defaults
from ..errors import VCPPError
from .igtl import SensorMessage, StatusMessage, StringMessage, TransformMessage
from ..plan.document import PlanDocument, load_plan
from ..plan.journal import Journal
from .sessions import BRPSession, StreamSession, _FinishedBefore
from .protocol import (PHASES_WITH_STATUS, STATUS_OK, STREAM_CAPABILITY, SUCTION_CAPABILITY, Connection, ConnectionLost,
                       capabilities_query, command, current_status_query, position_query)

PROTOCOLS = ("auto", "stream", "brp")


class _StopRequested(Exception):
    """stop() was called while waiting for the robot (internal: run() halts the robot)."""


@dataclass
class Progress:
    """One feedback event: ``kind`` is ``phase``, ``reached``, ``joints``, ``reconnecting``, ``done``, ``stopped`` or ``failed``."""

    kind: str
    reached: int = 0  # waypoints done so far
    total: int = 0
    index: int = -1  # plan waypoint index for 'reached'
    coverage: float = 0.0  # share of the hematoma swept up to the last waypoint reached (visited, for older plans)
    eta_s: float = float("nan")
    q: list[float] | None = None
    message: str = ""


@dataclass
class ExecutionReport:
    """How an execution ended: ``outcome`` done | stopped | failed; the waypoints executed."""

    outcome: str
    reached: int
    total: int
    last_index: int
    reconnects: int
    message: str = ""
    latencies_s: list[float] = field(default_factory=list)
    protocol: str = ""  # what the link spoke last: "stream" (the extension) or "brp"
    before: int = 0  # waypoints reached before this run (the journal's, or the controller's word)
    already_finished: bool = False  # the plan had finished before this run: nothing was sent


class PlanExecution(BRPSession, StreamSession):
    """Runs one plan on the controller at ``host:port`` (see the module docstring)."""

    def __init__(self, plan: str | os.PathLike | PlanDocument, host: str = defaults.HOST, port: int = defaults.PORT,
                 journal: str | os.PathLike | None = None, resume: bool = False, window: int = defaults.WINDOW,
                 connect_timeout: float = defaults.CONNECT_TIMEOUT_S, silence_s: float = 1.5, keepalive_s: float = 0.4,
                 reconnect_for_s: float = 30.0, callback: Callable[[Progress], None] | None = None,
                 header_version: int = 1, protocol: str = "auto"):
        # a plan.json, or a plan document in memory (the Slicer module's, from the scene)
        self.doc: PlanDocument = plan if isinstance(plan, PlanDocument) else load_plan(plan)
        self.doc.check_limits()  # before the first byte is sent
        self.robot = self.doc.robot
        self.plan_path = (str(self.doc.source) or f"plan {self.doc.plan_id} (in memory)") \
            if isinstance(plan, PlanDocument) else str(plan)
        self.pid = self.doc.plan_id
        self.q = self.doc.q
        self.tips = self.doc.tip_ras
        self.kinds = self.doc.kind
        self.robot_to_ras = self.doc.robot_to_ras
        self.voxels = int(self.doc.metrics.get("voxels") or 0)
        self.host, self.port = host, int(port)
        self.window = max(1, int(window))
        self.connect_timeout = connect_timeout
        self.silence_s = silence_s
        self.keepalive_s = keepalive_s
        self.reconnect_for_s = reconnect_for_s
        self.callback = callback
        if header_version not in (1, 2):
            raise VCPPError(f"OpenIGTLink header version must be 1 or 2, got {header_version}")
        self.header_version = header_version
        if protocol not in PROTOCOLS:
            raise VCPPError(f"protocol must be one of {', '.join(PROTOCOLS)}, got {protocol!r}")
        self.protocol = protocol
        self.mode = ""  # negotiated per connection: "stream" or "brp"
        self.events: "queue.Queue[Progress]" = queue.Queue()
        self.journal = Journal(journal) if journal else None
        self.last = -1
        if self.journal and resume:
            self.last = self.journal.last_reached(self.pid)
        elif self.journal and self.journal.path.exists() and self.journal.path.stat().st_size:
            raise VCPPError(f"journal {self.journal.path} exists: resume it («resume») to continue, or choose a new file")
        self._stop = threading.Event()
        self._done = threading.Event()  # set when run() has ended (waiting on it survives Ctrl-C, join does not)
        self._emergency = False
        self._thread: threading.Thread | None = None
        self._cmd = 0
        self.report: ExecutionReport | None = None
        self.reconnects = 0
        self._sent_at: dict[int, float] = {}
        self.latencies: list[float] = []
        self.current_q: np.ndarray | None = None
        self.current_pose: np.ndarray | None = None
        self.suction_carried = False  # the link switches the suction per move (set when the link is negotiated)
        self._busy = ""  # the last BUSY the controller answered (kept for the final message)

    # --------------------------------------------------------------- API --
    def start(self) -> "PlanExecution":
        """Run in a background thread (the GUI never blocks)."""
        self._thread = threading.Thread(target=self.run, name="vcpp-execute", daemon=True)
        self._thread.start()
        return self

    def stop(self, emergency: bool = False) -> None:
        """Ask for STOP (or EMERGENCY) as soon as possible; the run then ends 'stopped'."""
        self._emergency = self._emergency or emergency
        self._stop.set()

    def wait(self, timeout: float | None = None) -> ExecutionReport | None:
        """The report once the run has ended, or None after ``timeout`` s. Waits on an event, not on
        ``Thread.join``: on Python 3.11 and 3.12 a join interrupted by Ctrl-C may afterwards return at
        once while the thread still runs, and the caller would exit before STOP reached the robot."""
        if self._thread is None and self.report is None:
            return None
        self._done.wait(timeout)
        return self.report

    # ------------------------------------------------------------ running --
    def _emit(self, ev: Progress) -> None:
        self.events.put(ev)
        if self.callback:
            self.callback(ev)

    def _progress(self, kind: str, **kw) -> Progress:
        total = len(self.q)
        done = self.last + 1
        if self.doc.swept is not None:  # what the plan's tip path has swept up to there
            cov = float(self.doc.swept[self.last]) if self.last >= 0 else 0.0
        else:  # a plan without it: the voxels stopped at
            visits = sum(1 for k in self.kinds[:done] if k != "via")
            cov = visits / self.voxels if self.voxels else 0.0
        return Progress(kind, reached=done, total=total, coverage=cov, **kw)

    def suction_note(self, carried: bool = False) -> str:
        """What the operator must know of the plan's suction flags: ``carried`` when the link switches
        them (a streaming controller announcing suction/1), else plain BRP has no field for them and
        moves planned with suction off run as they are, the suction switched at the console."""
        s = self.doc.suction
        if s is None or len(s) < 2 or s[1:].all():
            return ""
        off = np.nonzero(~s[1:])[0] + 1
        planned = (f"{len(off)} of {len(s) - 1} moves are planned with suction off (moves whose tip leaves the margin: "
                   f"between rim stops, relocations, sheathed vias; the first into waypoint {off[0]})")
        if carried:
            return f"{planned}: the link switches the suction for them (the controller announced {SUCTION_CAPABILITY})"
        return (f"{planned}: this robot link does not carry the suction flag, so they run as they are; switch the "
                "suction off at the console for them (waypoints.csv lists them)")

    def run(self) -> ExecutionReport:
        """Execute synchronously (``start()`` runs this in a thread)."""
        if self.last + 1 >= len(self.q) and len(self.q):  # the journal shows it finished: nothing to send
            return self._finished_before(f"the journal {self.journal.path} records all {len(self.q)} waypoints "
                                         "reached: this plan had already finished; nothing was sent")
        if self.journal and self.last < 0:
            self.journal.write_start(self.pid, self.plan_path, len(self.q), time.time())
        t_start = time.monotonic()
        reached_at_start = self.last + 1
        conn: Connection | None = None
        outcome, message = "failed", ""
        lost_since: float | None = None
        backoff = 0.1
        try:
            while self.last + 1 < len(self.q):
                if self._stop.is_set():
                    outcome = "stopped"
                    break
                try:
                    conn = Connection.connect(self.host, self.port, self.connect_timeout, self.header_version)
                except OSError as exc:
                    lost_since = lost_since or time.monotonic()
                    # before the first session, give up after the connect timeout; later, keep trying longer
                    budget = self.reconnect_for_s if self.reconnects or self.last >= 0 else self.connect_timeout
                    if time.monotonic() - lost_since > budget:
                        raise VCPPError(f"cannot reach the robot controller at {self.host}:{self.port} ({exc}): "
                                        "is it running, and are host and port right?") from None
                    self._emit(self._progress("reconnecting", message=f"retrying in {backoff:.1f} s: {exc}"))
                    time.sleep(backoff)
                    backoff = min(backoff * 2, 2.0)
                    continue
                before = self.last
                try:
                    self._session(conn, t_start, reached_at_start)
                    lost_since, backoff = None, 0.1
                except _StopRequested:
                    outcome = "stopped"
                    break
                except _FinishedBefore:
                    conn.close()
                    conn = None
                    if self.journal:
                        self.journal.write(event="finished_before", last_index=len(self.q) - 1, source="controller",
                                           t=time.time())
                    return self._finished_before(f"the controller reports all {len(self.q)} waypoints of this plan "
                                                 "reached before this run: it had already finished; nothing was sent")
                except ConnectionLost as exc:
                    conn.close()
                    conn = None
                    self.reconnects += 1
                    if self.last > before:  # the link had come back and carried waypoints: a new loss
                        lost_since, backoff = None, 0.1
                    lost_since = lost_since or time.monotonic()
                    if time.monotonic() - lost_since > self.reconnect_for_s:
                        why = f"{exc}" + (f"; before that: {self._busy}" if self._busy and self._busy not in str(exc) else "")
                        raise VCPPError(f"the connection to the robot was lost and did not come back ({why})") from None
                    self._emit(self._progress("reconnecting", message=str(exc)))
                    time.sleep(backoff)
                    backoff = min(backoff * 2, 2.0)
            else:
                outcome = "done"
        except VCPPError as exc:
            outcome, message = "failed", str(exc)
        finally:
            if outcome != "done":
                self._halt(conn)
            if conn is not None:
                conn.close()
        if self.journal:
            self.journal.write(event=outcome, last_index=self.last, message=message, t=time.time())
        self.report = ExecutionReport(outcome, self.last + 1, len(self.q), self.last, self.reconnects, message,
                                      self.latencies, self.mode, before=reached_at_start)
        self._done.set()
        self._emit(self._progress(outcome, message=message or f"{self.last + 1} of {len(self.q)} waypoints executed"))
        return self.report

    def _finished_before(self, message: str) -> ExecutionReport:
        self.report = ExecutionReport("done", len(self.q), len(self.q), len(self.q) - 1, 0, message, [], self.mode,
                                      before=len(self.q), already_finished=True)
        self._done.set()
        self._emit(self._progress("done", message=message))
        return self.report

    def _halt(self, conn: Connection | None) -> None:
        """Best effort STOP/EMERGENCY on the open connection, or on a fresh one."""
        phase = "EMERGENCY" if self._emergency else "STOP"
        for attempt in range(2):
            try:
                c = conn if (conn is not None and attempt == 0) else Connection.connect(self.host, self.port, 2.0)
                self._cmd += 1
                c.send(command(self._cmd, phase))
                deadline = time.monotonic() + 2.0
                while time.monotonic() < deadline:
                    m = c.recv(0.2)
                    if isinstance(m, StatusMessage) and m.device_name == "MOVE_TO_TARGET" and m.error_name == "REACHED":
                        self._record_reached(int(m.subcode))  # reached before the STOP took effect
                    if isinstance(m, StatusMessage) and m.device_name == phase:
                        return
            except (ConnectionLost, OSError):
                continue

    #: How far (mm of each tube, rad of rotation) the robot may be from the segment of the plan it was on.
    POSITION_TOLERANCE = (0.5, 0.5, 0.01)

    def _check_where_the_robot_is(self) -> None:
        """Before any move after a (re)connection: the robot must be at the last reached waypoint, or on
        the plan's segment from it to the next (a move interrupted by the lost link). Anything else
        (a controller restarted at home, a robot moved by hand) is refused: no move that no motion
        check has seen is sent."""
        if self.last < 0 or self.current_q is None:
            return
        q = np.asarray(self.current_q, float)
        a = self.q[self.last]
        b = self.q[min(self.last + 1, len(self.q) - 1)]
        d = b - a
        d[2] = self.robot.angle_difference(a[2], b[2])
        t = float(np.clip(((q - a) @ d) / (d @ d), 0.0, 1.0)) if d @ d > 0 else 0.0
        off = self._joint_offset(q, a + t * d)
        tol = np.array(self.POSITION_TOLERANCE)
        if np.any(off > tol):
            raise VCPPError(
                f"the robot is not where the plan left it: joints {np.round(q, 2).tolist()} are "
                f"{off[0]:.1f} mm, {off[1]:.1f} mm, {off[2]:.3f} rad from the plan after waypoint {self.last} "
                f"(tolerance {tol[0]:g} mm, {tol[2]:g} rad); nothing was sent. Bring the robot back to waypoint "
                f"{self.last} along a checked path, or re-plan from where it is (vcpp replan --q=...)")

    def _joint_offset(self, q: np.ndarray, ref: np.ndarray) -> np.ndarray:
        """|q - ref| per joint (mm, mm, rad), the rotation the short way round."""
        off = np.abs(np.asarray(q, float) - ref)
        off[2] = abs(self.robot.angle_difference(ref[2], q[2]))
        return off

    def _record_reached(self, i: int, source: str | None = None) -> None:
        """Waypoints up to ``i`` are reached (the controller works in order): journal each one not yet
        recorded (``source`` says who reported it when it was not seen live) and move ``last`` on."""
        if not (self.last < i < len(self.q)):
            return
        for j in range(self.last + 1, i + 1):
            if self.journal:
                extra = {"source": source} if source else {}
                self.journal.write(event="reached", index=j, q=self.q[j].tolist(), t=time.time(), **extra)
        self.last = i

    def _phase(self, conn: Connection, phase: str, timeout: float = 10.0, wait_status: bool | None = None,
               announce: bool = True) -> None:
        """Command a workphase: its ACK, and its STATUS where BRP sends one (``wait_status`` overrides);
        ``announce`` reports it as a progress event (not the per-waypoint phases of plain BRP)."""
        self._cmd += 1
        n = self._cmd
        conn.send(command(n, phase))
        self._await(conn, lambda m: isinstance(m, StringMessage) and m.device_name == f"ACK_{n}", timeout, f"{phase} (ACK)")
        if phase in PHASES_WITH_STATUS if wait_status is None else wait_status:
            self._await(conn, lambda m: isinstance(m, StatusMessage) and m.device_name == phase, timeout, phase)
        if announce:
            self._emit(self._progress("phase", message=phase))

    def _await(self, conn: Connection, pred, timeout: float, what: str, or_none: bool = False):
        """The first message ``pred`` accepts (a STATUS of it must be OK), or with ``or_none`` None when
        none came within ``timeout`` s. Meanwhile: feedback is kept, a STOP or EMERGENCY the robot
        reports ends the run, stop() is honoured, and in plain BRP the robot is asked where it is every
        ``keepalive_s`` (a BRP robot answers that; it is silent otherwise)."""
        start = time.monotonic()
        deadline = start + timeout
        last_ping = start
        while time.monotonic() < deadline:
            if self._stop.is_set():
                raise _StopRequested()
            if self.mode == "brp" and time.monotonic() - last_ping > self.keepalive_s:
                conn.send(position_query())
                last_ping = time.monotonic()
            m = conn.recv(0.05)
            if m is None:
                # a BRP robot need not answer GET_TRANS and may think a while over a target (the
                # reference robot takes 1 s, silent): give it BRP_SILENCE_S
                silence = self.silence_s if self.mode != "brp" else max(self.silence_s, self.BRP_SILENCE_S)
                if time.monotonic() - max(start, conn.last_received) > silence:
                    raise ConnectionLost(f"no answer to {what} within {silence:g} s")
                continue
            if pred(m):
                if isinstance(m, StatusMessage) and m.code != STATUS_OK:
                    raise VCPPError(f"the controller refused {what}: {m.error_name} (code {m.code}) {m.status_string}")
                return m
            self._feedback(m)
        if or_none:
            return None
        raise ConnectionLost(f"no answer to {what} within {timeout} s")

    def _feedback(self, m) -> None:
        """What the robot says unasked: joints and pose kept; a halt it reports ends the run."""
        if isinstance(m, SensorMessage) and m.device_name == "CURRENT_JOINTS":
            self.current_q = np.asarray(m.values, float)
        elif isinstance(m, TransformMessage) and m.device_name == "CURRENT_POSITION":
            self.current_pose = np.asarray(m.matrix, float)
        elif isinstance(m, StatusMessage) and m.device_name == "BUSY":
            # another navigation holds the robot (or our own half-open link, until the controller drops it)
            self._busy = f"the controller serves another navigation: {m.status_string}"
            raise ConnectionLost(self._busy)
        elif isinstance(m, StatusMessage) and m.device_name in ("STOP", "EMERGENCY"):
            raise VCPPError(f"the controller stopped ({m.device_name}{', ' + m.error_name if m.error_name else ''}): "
                            f"{m.status_string}")
        elif isinstance(m, StatusMessage) and m.device_name == "MOVE_TO_TARGET" and m.code != STATUS_OK:
            raise VCPPError(f"the robot failed while moving: {m.error_name} (code {m.code}) {m.status_string}")

    def _session(self, conn: Connection, t_start: float, reached_at_start: int) -> None:
        """One connection's worth of execution; raises ConnectionLost when the link drops.

        First the robot's phase (GET_STATUS CURRENT_STATUS, which every BRP robot answers) and, unless
        plain BRP is asked for, whether it speaks the streaming extension (GET_STRING CAPABILITIES,
        which a BRP robot ignores: its CURRENT_STATUS answer comes without a CAPABILITIES before it)."""
        self.mode = ""
        if self.protocol != "brp":
            conn.send(capabilities_query())
        conn.send(current_status_query())
        caps: list[str] = []

        def phase_answer(m) -> bool:
            if m.device_name == "CAPABILITIES":  # the extension's announcement, or a robot that does not know it
                if isinstance(m, StringMessage):
                    caps.extend(m.string.split())
                return False
            return isinstance(m, StatusMessage) and m.device_name not in ("CURRENT_STATUS", "KEEPALIVE", "BUSY")

        st = self._await(conn, phase_answer, 5.0, "GET_STATUS CURRENT_STATUS")
        # a latched emergency stop is cleared by an operator (vcpp clear-emergency), never by resuming
        if st.device_name == "EMERGENCY":
            raise VCPPError("the robot's emergency stop is latched: check the patient and the robot, then clear it "
                            f"explicitly with 'vcpp clear-emergency --host {self.host} --port {self.port}'; nothing was sent")
        self.suction_carried = STREAM_CAPABILITY in caps and SUCTION_CAPABILITY in caps and self.doc.suction is not None
        if STREAM_CAPABILITY in caps:
            self.mode = "stream"
        elif self.protocol == "stream":
            raise VCPPError(f"the controller at {self.host}:{self.port} does not announce the streaming extension "
                            f"({STREAM_CAPABILITY}); choose the protocol brp (or auto) for a plain BRP robot («protocol»)")
        else:
            self.mode = "brp"
        self._emit(self._progress("phase", message=f"protocol: {'streaming extension' if self.mode == 'stream' else 'plain BRP'}"))
        note = self.suction_note(self.suction_carried)
        if note:
            self._emit(self._progress("phase", message=f"suction: {note}"))
        self._phase(conn, "START_UP")
        self._phase(conn, "PLANNING")
        if self.mode == "stream":
            conn.send(StringMessage(device_name="PLAN_ID", string=self.pid))
            # the robot must be the one the plan is for: the controller compares the tubes and says so
            conn.send(StringMessage(device_name="ROBOT", string=json.dumps(self.robot.to_dict())))
            self._await(conn, lambda m: isinstance(m, StatusMessage) and m.device_name == "ROBOT", 5.0, "ROBOT")
        self._phase(conn, "CALIBRATION")
        self._cmd += 1
        n = self._cmd
        conn.send(TransformMessage(device_name=f"CLB_{n}", matrix=self.robot_to_ras))
        self._await(conn, lambda m: isinstance(m, TransformMessage) and m.device_name == f"ACK_{n}", 10.0, "CLB (ACK)")
        self._await(conn, lambda m: isinstance(m, StatusMessage) and m.device_name == "CALIBRATION", 10.0, "CALIBRATION")
        if self.mode == "brp":
            self._session_brp(conn, t_start, reached_at_start)
        else:
            self._session_stream(conn, t_start, reached_at_start)

    def _reached_now(self, i: int, t_start: float, reached_at_start: int) -> None:
        """Waypoint ``i`` reached, seen live: latency, journal, progress."""
        for j in range(self.last + 1, i + 1):
            if j in self._sent_at:
                self.latencies.append(time.monotonic() - self._sent_at.pop(j))
        self._record_reached(i)
        done_now = self.last + 1 - reached_at_start
        elapsed = time.monotonic() - t_start
        eta = elapsed / done_now * (len(self.q) - self.last - 1) if done_now else float("nan")
        self._emit(self._progress("reached", index=i, eta_s=eta, q=self.q[i].tolist()))
