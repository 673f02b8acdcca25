"""A simulated actuator controller: an OpenIGTLink server standing in for the robot.

It speaks plain BRP to any navigation (phases with ACK, CURRENT_STATUS and STATUS, registration in
CALIBRATION, one tip target per TARGETING solved by inverse kinematics, MOVE_TO_TARGET streaming
``CURRENT_POSITION``), and the streaming extension of :mod:`vcpp.link.protocol` to a navigation that
asks for it (joint-space targets checked against the joint limits, progress kept per plan id across
connections, the suction switched per move). Actuators move at limited velocity (``time_scale`` x the
real durations; 0 = at once). One navigation at a time; garbage closes that connection and the server
keeps serving. Losing the navigation stops the motion (no robot moves without its operator).

Fault injection for tests: drop the connection after every N received messages, stall for S seconds
after N messages, corrupt a byte of the Nth sent message, refuse the target with a given waypoint
index, fail START_UP (hardware not present), lose the actuators S seconds into a move.
"""

from __future__ import annotations

import json
import select
import socket
import threading
import time
from dataclasses import dataclass

import numpy as np

from ..link.igtl import NDArrayMessage, QueryMessage, StringMessage, TransformMessage, encode
from .. import defaults
from ..errors import VCPPError
from ..robot.kinematics import Robot, robot_by_name
from ..link.protocol import (PHASES, STATUS_CONFIG_ERROR, STATUS_HARDWARE_FAILURE, STATUS_NOT_READY, STATUS_OK,
                       STREAM_CAPABILITY, SUCTION_CAPABILITY, Connection, ConnectionLost, ack, index_of, joints_message, joints_of_pose,
                       query_id, robot_frame_tip, status)
from .actuators import Actuators
from .faults import Faults

STREAM_PERIOD = 0.05  # s between CURRENT_POSITION / CURRENT_JOINTS while moving
#: The navigation pings every 0.4 s: this long without a message from it while moving halts the robot.
WATCHDOG_S = 1.0
#: Bytes of answers a client may leave unread before it is dropped (sending never blocks).
OUTBOX_LIMIT = 1_000_000


@dataclass
class Session:
    """What one navigation connection has said about itself."""

    pings: bool = False  # asked for the capabilities: a vcpp navigation, which pings; the watchdog is armed
    stream: bool = False  # sent a PLAN_ID: joint targets are streamed in MOVE_TO_TARGET


class SimulatedController(Actuators):
    """The robot's controller process (see the module docstring)."""

    def __init__(self, host: str = defaults.HOST, port: int = defaults.PORT, robot: Robot | None = None,
                 time_scale: float = 1.0, log_path: str | None = None, faults: Faults | None = None,
                 state_path: str | None = None):
        self.robot = robot or robot_by_name(defaults.TUBE)
        self.time_scale = float(time_scale)
        self.faults = faults or Faults()
        self.server = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        try:
            self.server.bind((host, port))
        except OSError as exc:
            self.server.close()
            raise VCPPError(f"cannot listen on {host}:{port} ({exc.strerror or exc}): another program (a controller "
                            "already running?) uses that port; stop it or give another «port»") from None
        self.log_file = open(log_path, "a", encoding="utf-8") if log_path else None
        self.server.listen(4)
        self.port = self.server.getsockname()[1]
        self._stop = threading.Event()
        # robot state
        self.q = self.robot.config(0.0, 0.0, 0.0)  # home: both tubes retracted to the front plate
        self.phase = "START_UP"
        self.emergency = False
        self.registration = np.eye(4)
        self.calibrated = False
        self.ready = False  # the current phase accepted its command (targets need a ready phase)
        self.brp_target: np.ndarray | None = None  # joints of the BRP target set in TARGETING
        self.session = Session()
        self._hardware_failed = False
        self.plan_id = ""
        self.progress: dict[str, int] = {}
        self.queue: list[tuple[int, np.ndarray, float]] = []  # (index, joints, when it came)
        self.motion: tuple[int, np.ndarray, np.ndarray, float, float] | None = None
        self.sent = 0
        self._corrupted = False
        self._stalled = False
        self.sequence_broken = False
        self.tgt: dict[int, np.ndarray] = {}  # tip translation (RAS) of each TGT_<i> received
        self.suction, self.suction_at = False, {}  # the pump (off until switched on, and on halt); SUC_<i> received
        # what a robot keeps over a restart of its controller: the joints (its encoders) and the last
        # waypoint reached of each plan, saved (fsync'd) before each REACHED is reported
        self.state_path = state_path
        if state_path:
            self._load_state()
        self.robot_checked: bool | None = None  # None: the navigation has not said which robot it plans for

    # ------------------------------------------------------------ logging --
    def log(self, **event) -> None:
        if self.log_file:
            self.log_file.write(json.dumps(event) + "\n")
            self.log_file.flush()

    # ------------------------------------------------------------- server --
    def serve_forever(self) -> None:
        """Serve clients one after another until :meth:`shutdown`."""
        conn: Connection | None = None
        received = 0
        stalled_until = 0.0
        last_stream = 0.0
        try:
            while not self._stop.is_set():
                socks = [self.server] + ([conn.sock] if conn and time.monotonic() >= stalled_until else [])
                writers = [conn.sock] if conn is not None and conn.outbox else []
                timeout = min(STREAM_PERIOD, self._motion_left()) if self.motion else 0.2
                ready, writable, _ = select.select(socks, writers, [], min(timeout, WATCHDOG_S / 4))
                if conn is not None and writable:
                    try:
                        conn.flush()
                    except ConnectionLost as exc:
                        self._drop(conn, str(exc))
                        conn = None
                        continue
                if self.server in ready:
                    sock, _ = self.server.accept()
                    if conn is not None and _peer_closed(conn.sock):  # it left just now: not a second navigation
                        self._drop(conn, "the peer closed the connection")
                        conn = None
                    if conn is not None and time.monotonic() - conn.last_received <= WATCHDOG_S:
                        # one navigation at a time: the robot's operator is not displaced by another client
                        self._refuse_connection(sock)
                        continue
                    if conn is not None:
                        self._drop(conn, f"silent for over {WATCHDOG_S:g} s, replaced by a new connection")
                    conn = Connection(sock, outbox_limit=OUTBOX_LIMIT)
                    self.session = Session()
                    received = 0
                    stalled_until = 0.0
                    self.log(event="connected")
                    continue
                if conn is not None and self.motion is not None and self._hardware_fault_due():
                    self.halt()
                    self._hardware_failed = True
                    self.log(event="halt", phase=self.phase, reason="hardware failure", q=self.q.tolist())
                    try:
                        self.send(conn, status("MOVE_TO_TARGET", STATUS_HARDWARE_FAILURE, 0, "HARDWARE_FAILURE",
                                               "the actuators stopped answering: robot halted; START_UP after repair"))
                    except ConnectionLost as exc:
                        self._drop(conn, str(exc))
                        conn = None
                    continue
                if conn is not None and self.session.pings and (self.motion is not None or self.queue) and \
                        time.monotonic() - conn.last_received > WATCHDOG_S and time.monotonic() >= stalled_until:
                    # the navigation's keep-alive stopped: halt where we are and say why
                    self.halt()
                    self.phase = "STOP"
                    self.log(event="halt", phase="STOP", reason="watchdog", q=self.q.tolist())
                    try:
                        self.send(conn, status("STOP", STATUS_NOT_READY, 0, "WATCHDOG",
                                               f"no message from the navigation for {WATCHDOG_S:g} s: robot halted"))
                    except ConnectionLost as exc:
                        self._drop(conn, str(exc))
                        conn = None
                    continue
                if conn is not None and conn.sock in ready:
                    try:
                        msg = conn.recv(0.0)
                        while msg is not None:
                            received += 1
                            self.handle(conn, msg)
                            f = self.faults
                            if f.drop_every and received % f.drop_every == 0:
                                raise ConnectionLost(f"fault injection: drop after {received} messages")
                            if f.stall_after and received == f.stall_after and not self._stalled:
                                self._stalled = True  # once: the next connection is served normally
                                stalled_until = time.monotonic() + f.stall_seconds
                                self.log(event="stall", seconds=f.stall_seconds)
                                break
                            msg = conn.recv(0.0)
                    except ConnectionLost as exc:
                        self._drop(conn, str(exc))
                        conn = None
                        continue
                if conn is not None and time.monotonic() >= stalled_until:
                    try:
                        self.advance(conn)
                        now = time.monotonic()
                        if self.motion and now - last_stream >= STREAM_PERIOD:
                            self.stream(conn)
                            last_stream = now
                    except ConnectionLost as exc:
                        self._drop(conn, str(exc))
                        conn = None
        finally:
            if conn is not None:
                conn.close()
            self.server.close()
            if self.log_file:
                self.log_file.close()

    def shutdown(self) -> None:
        self._stop.set()

    def _refuse_connection(self, sock: socket.socket) -> None:
        """Tell a second client why it is not served, and close it."""
        try:
            sock.settimeout(0.5)
            other = Connection(sock)
            other.send(status("BUSY", STATUS_NOT_READY, 0, "BUSY",
                              "another navigation is connected to this robot: one at a time"))
        except (ConnectionLost, OSError):
            pass
        finally:
            try:
                sock.close()
            except OSError:
                pass
        self.log(event="refused_connection", reason="another navigation is connected")

    def _drop(self, conn: Connection, why: str) -> None:
        # losing the operator stops the robot where it is
        self.halt()
        conn.close()
        self.log(event="disconnected", reason=why)

    # ------------------------------------------------------------ sending --
    def send(self, conn: Connection, msg) -> None:
        self.sent += 1
        data = encode(msg, conn.version)
        if self.faults.corrupt_sent and self.sent == self.faults.corrupt_sent and not self._corrupted:
            data = bytearray(data)
            data[-1] ^= 0xFF  # the body changes, the CRC does not match
            data = bytes(data)
            self._corrupted = True
        conn.send_raw(data)

    # ------------------------------------------------------------ handling --
    def handle(self, conn: Connection, msg) -> None:
        self.log(event="received", type=msg.type_name, device=msg.device_name)
        if isinstance(msg, StringMessage):
            n = query_id(msg.device_name, "CMD")
            if n is not None:
                self.command(conn, n, msg.string.strip())
            elif msg.device_name == "PLAN_ID":
                self.plan_id = msg.string
                self.session.stream = True
                self.progress.setdefault(self.plan_id, -1)
            elif msg.device_name == "ROBOT":
                self.check_robot(conn, msg.string)
            elif index_of(msg.device_name, "SUC") is not None:  # suction/1: the pump from that move on
                self.suction_at[index_of(msg.device_name, "SUC")] = msg.string.strip().lower() == "on"
            return
        if isinstance(msg, TransformMessage):
            n = query_id(msg.device_name, "CLB")
            if n is not None:
                self.send(conn, TransformMessage(device_name=f"ACK_{n}", matrix=msg.matrix))
                self.calibrate(conn, np.asarray(msg.matrix, float))
                return
            tid = query_id(msg.device_name, "TGT")
            if tid is not None:
                self.send(conn, TransformMessage(device_name=f"ACK_{tid}", matrix=msg.matrix))  # the ID as sent
                if self.phase == "TARGETING":
                    self.brp_targeting(conn, np.asarray(msg.matrix, float))
                else:
                    i = index_of(msg.device_name, "TGT")
                    if i is not None:
                        self.tgt[i] = np.asarray(msg.matrix, float)[:3, 3].copy()
            return
        if isinstance(msg, NDArrayMessage):
            i = index_of(msg.device_name, "JNT")
            if i is not None:
                arr = np.asarray(msg.array)
                if np.iscomplexobj(arr) or arr.dtype.kind not in "fiu":
                    self.refuse(conn, i, "BAD_TARGET", f"joint values must be real numbers, got {arr.dtype}")
                else:
                    self.target(conn, i, arr.astype(float).ravel())
            return
        if isinstance(msg, QueryMessage) and msg.prefix == "GET":
            phase = "EMERGENCY" if self.emergency else self.phase  # a latched emergency stop outranks the phase
            if msg.data_type == "STATUS" and msg.device_name == "CURRENT_STATUS":
                self.send(conn, status(phase, STATUS_OK, 0, "", "current phase"))
            elif msg.data_type == "STATUS":
                self.send(conn, status("KEEPALIVE", STATUS_OK, self.progress.get(self.plan_id, -1), phase, "alive"))
            elif msg.data_type in ("TRANS", "TRANSFORM"):
                self.send(conn, TransformMessage(device_name="CURRENT_POSITION", matrix=self.pose_of(self.q)))
            elif msg.data_type == "SENSOR":
                self.send(conn, joints_message(self.q))
            elif msg.data_type == "STRING" and msg.device_name == "CAPABILITIES":
                self.session.pings = True
                self.send(conn, StringMessage(device_name="CAPABILITIES", string=f"{STREAM_CAPABILITY} {SUCTION_CAPABILITY}"))
            return
        # anything else (other types, unknown messages) is ignored, as OpenIGTLink wants

    def command(self, conn: Connection, n: str, phase: str) -> None:
        """A workphase command: ACK, CURRENT_STATUS naming the phase entered, then the phase's own STATUS
        where BRP has one (PLANNING none, CALIBRATION after its CLB, MOVE_TO_TARGET on arrival)."""
        self.send(conn, ack(n, phase))
        if phase not in PHASES:
            self.send(conn, status(phase[:20] or "UNKNOWN", STATUS_CONFIG_ERROR, 0, "UNKNOWN_PHASE", f"no phase {phase!r}"))
            return
        self.send(conn, status("CURRENT_STATUS", STATUS_OK, 0, phase, f"entered {phase}"))
        target, self.brp_target = self.brp_target, None  # a BRP target is for the MOVE_TO_TARGET right after it
        self.phase, self.ready = phase, False
        if phase in ("STOP", "EMERGENCY"):
            self.halt()
            self.emergency = self.emergency or phase == "EMERGENCY"
            self.log(event="halt", phase=phase, q=self.q.tolist())
            self.ready = True
            self.send(conn, status(phase, STATUS_OK, 0, "", "robot halted"))
            return
        if phase != "MOVE_TO_TARGET" and (self.motion is not None or self.queue):
            self.halt()  # another workphase: the robot does not go on moving toward an old target
            self.log(event="halt", phase=phase, reason="new workphase", q=self.q.tolist())
        if self.emergency and phase != "START_UP":
            self.send(conn, status(phase, STATUS_NOT_READY, 0, "EMERGENCY", "emergency stop latched: START_UP first"))
            return
        self.sequence_broken = False
        if phase == "START_UP":
            if self.faults.startup_error:
                self.send(conn, status(phase, STATUS_NOT_READY, 0, "NOT_READY", "robot hardware not present"))
                return
            self.emergency = self._hardware_failed = False
            self.ready = True
            self.send(conn, status(phase, STATUS_OK, 0, "", "robot ready"))
        elif phase == "MANUAL":  # the operator moves the robot by hand (halted above): nothing moves it from here
            self.ready = True
            self.send(conn, status(phase, STATUS_OK, 0, "", "manual mode: targets are not taken"))
        elif phase in ("PLANNING", "CALIBRATION"):
            self.ready = True  # no STATUS of their own (CALIBRATION answers its CLB)
        elif phase == "TARGETING":
            if not self.calibrated:
                self.send(conn, status(phase, STATUS_NOT_READY, 0, "NOT_CALIBRATED", "no valid CLB_ registration yet"))
                return
            self.ready = True
            self.send(conn, status(phase, STATUS_OK, 0, "", "send a TGT_"))
        elif phase == "MOVE_TO_TARGET":
            if self._hardware_failed:
                self.send(conn, status(phase, STATUS_NOT_READY, 0, "HARDWARE_FAILURE", "the actuators failed: START_UP"))
            elif target is not None:
                self.ready = True
                self.queue.append((-1, target, time.monotonic()))  # BRP's target: STATUS MOVE_TO_TARGET once reached
                self.advance(conn)
            elif self.session.stream and self.calibrated:
                self.ready = True
                self.send(conn, status(phase, STATUS_OK, 0, "STREAMING", "ready for joint targets"))
            else:
                self.send(conn, status(phase, STATUS_NOT_READY, 0, "NO_TARGET",
                                       "no target accepted in the TARGETING phase just before"))

    #: A registration is a rigid transform: rotation columns orthonormal within this, last row 0 0 0 1.
    RIGID_TOLERANCE = 1e-4

    def calibrate(self, conn: Connection, m: np.ndarray) -> None:
        """A CLB_ registration (robot frame -> RAS), in the CALIBRATION phase only, refused unless rigid."""
        if self.phase != "CALIBRATION" or self.emergency:
            self.send(conn, status("CALIBRATION", STATUS_NOT_READY, 0, "NOT_IN_CALIBRATION",
                                   f"CLB_ is taken in the CALIBRATION phase; the robot is in {self.phase}"))
            return
        r = m[:3, :3]
        rigid = bool(np.all(np.isfinite(m))) and np.allclose(m[3], [0, 0, 0, 1], atol=self.RIGID_TOLERANCE) and \
            np.allclose(r.T @ r, np.eye(3), atol=self.RIGID_TOLERANCE) and np.linalg.det(r) > 0
        if not rigid:
            self.calibrated = False
            self.send(conn, status("CALIBRATION", STATUS_CONFIG_ERROR, 0, "INVALID_MATRIX",
                                   "the registration is not a rigid transform (orthonormal rotation, last row 0 0 0 1)"))
            return
        self.registration = m.copy()
        self.calibrated = True
        self.send(conn, status("CALIBRATION", STATUS_OK, 0, "", "registration set"))

    def brp_targeting(self, conn: Connection, pose: np.ndarray) -> None:
        """A BRP target in TARGETING: STATUS TARGET OK and TRANSFORM TARGET (the pose the robot will reach),
        or code 10 when out of range."""
        if not self.ready or self.emergency:
            self.send(conn, status("TARGET", STATUS_NOT_READY, 0, "NOT_READY", "TARGETING was not accepted"))
            return
        if self.robot_checked is False:
            self.send(conn, status("TARGET", STATUS_CONFIG_ERROR, 0, "ROBOT_MISMATCH", "the plan is for another robot"))
            return
        q = joints_of_pose(self.robot, pose, self.registration, float(self.q[2]))
        if q is None:
            why = "the target is outside the workspace of tube " + (self.robot.name or f"r {self.robot.r:g}")
            if pose.shape == (4, 4) and np.all(np.isfinite(pose)):
                p = robot_frame_tip(pose, self.registration)
                why += f" (tip {p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f} mm in the robot frame)"
            self.log(event="refused", index=-1, reason=why)
            self.send(conn, status("TARGET", STATUS_CONFIG_ERROR, 0, "OUT_OF_RANGE", why))
            return
        self.brp_target = q
        self.log(event="target", q=q.tolist())
        self.send(conn, status("TARGET", STATUS_OK, 0, "", "target accepted"))
        self.send(conn, TransformMessage(device_name="TARGET", matrix=self.pose_of(q)))

    #: A target pose (TGT) must be the forward kinematics of its joint values (JNT) within this (mm).
    TARGET_TOLERANCE_MM = 1.0
    #: Joint rotations beyond this (rad) are refused whatever the rotation range: no plan needs them.
    MAX_ALPHA = 4 * np.pi

    def check_robot(self, conn: Connection, text: str) -> None:
        """The navigation says which robot its plan is for: refuse a plan for other tubes, naming both."""
        try:
            theirs = Robot.from_dict(json.loads(text))
        except (ValueError, TypeError, VCPPError) as exc:
            self.robot_checked = False
            self.send(conn, status("ROBOT", STATUS_CONFIG_ERROR, 0, "BAD_ROBOT", f"unreadable robot: {exc}"[:200]))
            return
        mine = self.robot
        same = all(abs(getattr(mine, k) - getattr(theirs, k)) <= 1e-6 for k in ("r", "Ls1", "Ls2", "Lc")) and \
            mine.alpha_range == theirs.alpha_range
        self.robot_checked = same
        if same:
            self.send(conn, status("ROBOT", STATUS_OK, 0, "", f"robot {mine.name or mine.r}"))
        else:
            self.log(event="robot_mismatch", controller=mine.to_dict(), plan=theirs.to_dict())
            self.send(conn, status("ROBOT", STATUS_CONFIG_ERROR, 0, "ROBOT_MISMATCH",
                                   f"the robot has tube {mine.name or 'custom'} (r {mine.r:g}, Lc {mine.Lc:.1f} mm); "
                                   f"the plan is for tube {theirs.name or 'custom'} (r {theirs.r:g}, Lc {theirs.Lc:.1f} mm)"))

    def refuse(self, conn: Connection, i: int, code_name: str, text: str, code: int = STATUS_CONFIG_ERROR) -> None:
        """Refuse target ``i``; later targets were planned from it, so they are refused too until the
        navigation enters MOVE_TO_TARGET again (the current move is finished, nothing queued after)."""
        self.queue.clear()
        self.sequence_broken = True
        self.log(event="refused", index=i, reason=text)
        self.send(conn, status("TARGET", code, i, code_name, text))

    def _expected_index(self) -> int:
        if self.queue:
            return self.queue[-1][0] + 1
        if self.motion is not None:
            return self.motion[0] + 1
        return self.progress.get(self.plan_id, -1) + 1

    def target(self, conn: Connection, i: int, q: np.ndarray) -> None:
        if self.sequence_broken:
            self.send(conn, status("TARGET", STATUS_NOT_READY, i, "SEQUENCE_BROKEN",
                                   "an earlier target was refused: send MOVE_TO_TARGET again"))
            return
        if not self.plan_id:
            self.refuse(conn, i, "NO_PLAN", "joint targets need the PLAN_ID of their plan first")
            return
        if self.emergency or self.phase != "MOVE_TO_TARGET" or not self.ready:
            self.send(conn, status("TARGET", STATUS_NOT_READY, i, "NOT_READY", f"phase is {self.phase}"))
            return
        if self.robot_checked is False:
            self.refuse(conn, i, "ROBOT_MISMATCH", "the plan is for another robot")
            return
        if q.shape != (3,) or not np.all(np.isfinite(q)):
            self.refuse(conn, i, "BAD_TARGET", "need 3 finite joint values")
            return
        if abs(q[2]) > self.MAX_ALPHA:
            self.refuse(conn, i, "BAD_TARGET", f"rotation {q[2]:.3g} rad is beyond +-4 pi")
            return
        expected = self._expected_index()
        if i != expected:
            self.refuse(conn, i, "BAD_INDEX", f"target {i} out of order: the next is {expected}")
            return
        if i in self.tgt:
            off = float(np.linalg.norm(self.tip_of(q) - self.tgt.pop(i)))
            if off > self.TARGET_TOLERANCE_MM:
                self.refuse(conn, i, "TARGET_MISMATCH", f"TGT_{i} is {off:.1f} mm from the tip its joints reach "
                            f"(at most {self.TARGET_TOLERANCE_MM:g} mm)")
                return
        reason = None
        if not self.robot.within_limits(q):
            reason = ("JOINT_LIMITS", "target outside the joint limits")
        elif i == self.faults.refuse_index:
            reason = ("REFUSED", "target refused")
        if reason is not None:
            self.refuse(conn, i, *reason)
            return
        self.queue.append((i, q, time.monotonic()))
        self.send(conn, status("TARGET", STATUS_OK, i, "ACCEPTED"))
        self.advance(conn)


def _peer_closed(sock: socket.socket) -> bool:
    """Whether the peer has closed ``sock`` (an end of file waits to be read), without consuming data."""
    try:
        return sock.recv(1, socket.MSG_PEEK | socket.MSG_DONTWAIT) == b""
    except (BlockingIOError, InterruptedError):
        return False
    except OSError:
        return True


def run_controller(host: str, port: int, robot: Robot, time_scale: float, log: str | None, faults: Faults,
                   state: str | None = None) -> None:
    ctl = SimulatedController(host, port, robot, time_scale, log, faults, state)
    print(f"vcpp controller listening on {host}:{ctl.port} (tube {robot.name or robot.r}, time scale {time_scale:g})",
          flush=True)
    try:
        ctl.serve_forever()
    except KeyboardInterrupt:
        pass


__all__ = ["SimulatedController", "Faults", "run_controller"]
