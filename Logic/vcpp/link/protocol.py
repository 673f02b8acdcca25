"""The robot protocol over OpenIGTLink: BRP as ProstateBRP robots and navigations speak it, plus a
negotiated streaming extension for joint-space plans. Names, message builders and a socket wrapper.

Written down with sequence diagrams in ``docs/robot-protocol.md``. In short, plain BRP:

* phases: ``STRING(CMD_<id>, PHASE)`` -> ``STRING(ACK_<id>, PHASE)``, then
  ``STATUS(CURRENT_STATUS, OK, error name = PHASE)``, then ``STATUS(PHASE, OK | error)``
  where the phase reports (START_UP, TARGETING, MANUAL, STOP, EMERGENCY; CALIBRATION after
  the ``CLB_``; MOVE_TO_TARGET on arrival);
* registration in CALIBRATION: ``TRANSFORM(CLB_<id>, robot->RAS)`` echoed as ``TRANSFORM(ACK_<id>)``;
* one target per TARGETING: ``TRANSFORM(TGT_<id>, tip pose in RAS)`` echoed as
  ``TRANSFORM(ACK_<id>)``, then ``STATUS(TARGET, OK | 10)`` and ``TRANSFORM(TARGET)``;
* ``GET_STATUS(CURRENT_STATUS)`` -> ``STATUS(<phase>)``; ``GET_TRANSFORM(CURRENT_POSITION)`` ->
  ``TRANSFORM(CURRENT_POSITION)``, which is also streamed while moving.

The streaming extension, used when the controller answers ``GET_STRING(CAPABILITIES)`` with
``STRING(CAPABILITIES, "vcpp-stream/1")``: ``PLAN_ID`` and ``ROBOT`` strings, joint targets
``TGT_<i>`` + ``NDARRAY(JNT_<i>)`` streamed in MOVE_TO_TARGET with a window, ``STATUS(MOVE_TO_TARGET,
OK, subcode i, "REACHED")``, ``GET_STATUS(KEEPALIVE)`` -> last reached waypoint, ``SENSOR(CURRENT_JOINTS)``.
"""

from __future__ import annotations

import select
import socket
import time

import numpy as np

from .. import defaults
from ..robot.entry import transform_points
from .igtl import (
    Message,
    MessageReader,
    NDArrayMessage,
    ProtocolError,
    QueryMessage,
    SensorMessage,
    StatusMessage,
    StringMessage,
    TransformMessage,
    encode,
)

PHASES = ("START_UP", "PLANNING", "CALIBRATION", "TARGETING", "MOVE_TO_TARGET", "MANUAL", "STOP", "EMERGENCY")
# OpenIGTLink status codes (igtlStatusMessage.h)
STATUS_OK = 1
STATUS_CONFIG_ERROR = 10
STATUS_NOT_READY = 13
STATUS_HARDWARE_FAILURE = 18
#: What a controller that speaks the streaming extension answers to ``GET_STRING(CAPABILITIES)``.
STREAM_CAPABILITY = "vcpp-stream/1"
#: A streaming controller that switches the suction per move announces this beside the extension.
SUCTION_CAPABILITY = "suction/1"
#: Phases that answer their command with a STATUS of their own name once entered (BRP); PLANNING
#: answers with nothing more than the ACK and CURRENT_STATUS, CALIBRATION after its ``CLB_``, and
#: MOVE_TO_TARGET when the target is reached (or at once when it cannot move).
PHASES_WITH_STATUS = ("START_UP", "TARGETING", "MANUAL", "STOP", "EMERGENCY")


class ConnectionLost(Exception):
    """The peer closed the connection or stopped answering (internal; the link reconnects)."""


class Connection:
    """A TCP socket that sends and receives OpenIGTLink messages.

    Messages go out with header version 1 unless the user asks for 2 (``version``)
    or the peer speaks 2 (``follow_peer``: from its first version-2 message on).
    """

    def __init__(self, sock: socket.socket, version: int = 1, follow_peer: bool = True,
                 outbox_limit: int | None = None):
        self.sock = sock
        self.version = version
        self.follow_peer = follow_peer
        # with ``outbox_limit`` (the controller's side) sending never blocks: bytes the peer has not
        # taken wait here, flushed when the socket is writable; a peer that lets more than the limit
        # pile up does not read its answers and is dropped (ConnectionLost)
        self.outbox_limit = outbox_limit
        self.outbox = bytearray()
        self.reader = MessageReader()
        self._pending: list[Message] = []
        self.errors: list[ProtocolError] = []
        self.last_received = time.monotonic()
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)

    @classmethod
    def connect(cls, host: str, port: int, timeout: float = defaults.CONNECT_TIMEOUT_S, version: int = 1) -> "Connection":
        sock = socket.create_connection((host, port), timeout=timeout)
        sock.settimeout(None)
        return cls(sock, version)

    def send(self, msg: Message) -> None:
        self.send_raw(encode(msg, max(self.version, msg.header_version)))

    def send_raw(self, data: bytes) -> None:
        if self.outbox_limit is not None:
            self.outbox += data
            self.flush()
            if len(self.outbox) > self.outbox_limit:
                raise ConnectionLost(f"the peer does not read its answers ({len(self.outbox)} bytes waiting)")
            return
        try:
            self.sock.sendall(data)
        except OSError as exc:
            raise ConnectionLost(f"send failed: {exc}") from None

    def flush(self) -> None:
        """Send what the socket takes now, without blocking (outbox mode)."""
        while self.outbox:
            try:
                n = self.sock.send(self.outbox, socket.MSG_DONTWAIT)
            except (BlockingIOError, InterruptedError):
                return
            except OSError as exc:
                raise ConnectionLost(f"send failed: {exc}") from None
            del self.outbox[:n]

    def recv(self, timeout: float) -> Message | None:
        """The next message, or None if none arrived within ``timeout`` s.

        Recoverable protocol errors are recorded in ``errors`` and skipped; an
        unrecoverable one or a closed socket raises :class:`ConnectionLost`.
        """
        deadline = time.monotonic() + timeout
        while not self._pending:
            left = max(0.0, deadline - time.monotonic())
            try:
                ready, _, _ = select.select([self.sock], [], [], left)
            except (OSError, ValueError) as exc:
                raise ConnectionLost(str(exc)) from None
            if not ready:
                return None
            try:
                data = self.sock.recv(65536)
            except OSError as exc:
                raise ConnectionLost(f"receive failed: {exc}") from None
            if not data:
                raise ConnectionLost("the peer closed the connection")
            self.last_received = time.monotonic()
            msgs, errs = self.reader.feed_all(data)
            if self.follow_peer and any(m.header_version >= 2 for m in msgs):
                self.version = 2
            self._pending.extend(msgs)
            for e in errs:
                self.errors.append(e)
                if not e.recoverable:
                    raise ConnectionLost(str(e))
        return self._pending.pop(0)

    def close(self) -> None:
        try:
            self.sock.close()
        except OSError:
            pass


# ------------------------------------------------------ message builders ---
def command(n: int, phase: str) -> StringMessage:
    return StringMessage(device_name=f"CMD_{n}", string=phase)


def ack(n: int | str, phase: str) -> StringMessage:
    return StringMessage(device_name=f"ACK_{n}", string=phase)


def status(device: str, code: int = STATUS_OK, subcode: int = 0, error_name: str = "", text: str = "") -> StatusMessage:
    return StatusMessage(device_name=device, code=code, subcode=subcode, error_name=error_name[:20], status_string=text)


def tip_pose(tip_ras: np.ndarray, alpha: float, robot_to_ras: np.ndarray) -> np.ndarray:
    """The 4x4 pose of a target in RAS: translation the tip, rotation the robot frame turned by the
    inner tube's rotation ``alpha`` (rad) about the insertion axis. On the axis (inner tube drawn in)
    the position cannot say the rotation; this pose does."""
    c, s = np.cos(alpha), np.sin(alpha)
    pose = np.array(robot_to_ras, float, copy=True)
    pose[:3, :3] = pose[:3, :3] @ np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    pose[:3, 3] = tip_ras
    return pose


def pose_rotation(pose: np.ndarray, robot_to_ras: np.ndarray) -> float | None:
    """The rotation (rad) about the insertion axis that ``pose`` carries (see :func:`tip_pose`), or None
    when its rotation is not one about the robot's insertion axis."""
    m = np.asarray(robot_to_ras, float)[:3, :3].T @ np.asarray(pose, float)[:3, :3]
    if not np.all(np.isfinite(m)) or abs(m[2, 2] - 1.0) > 1e-3:
        return None
    return float(np.arctan2(m[1, 0], m[0, 0]))


#: OpenIGTLink sends transforms as float32: a pose over the wire is off by up to ~1e-5 mm. Positions
#: this close to the insertion axis are on it, and joint limits hold within this (mm).
WIRE_TOLERANCE_MM = 1e-3


def robot_frame_tip(pose: np.ndarray, robot_to_ras: np.ndarray) -> np.ndarray:
    """The tip of a RAS pose in the robot frame (mm)."""
    return transform_points(np.linalg.inv(robot_to_ras), np.asarray(pose, float)[:3, 3])


def joints_of_pose(robot, pose: np.ndarray, robot_to_ras: np.ndarray, alpha_now: float) -> np.ndarray | None:
    """The joints that put the tip at ``pose`` (RAS, see :func:`tip_pose`), or None outside the workspace.

    Inverse kinematics of the tip position; the rotation comes from the position off the axis and from
    the pose's rotation on it (``alpha_now`` when the pose has none). A free rotation turns the short
    way from ``alpha_now``. Lengths within :data:`WIRE_TOLERANCE_MM` of a limit are put on it."""
    pose = np.asarray(pose, float)
    if pose.shape != (4, 4) or not np.all(np.isfinite(pose)):
        return None
    p = robot_frame_tip(pose, robot_to_ras)
    if np.hypot(p[0], p[1]) < WIRE_TOLERANCE_MM:
        p[:2] = 0.0
    turn = pose_rotation(pose, robot_to_ras)
    q, _ = robot.ik(p, alpha_ref=alpha_now if turn is None else turn)
    if not np.all(np.isfinite(q)):
        return None
    l1, l2 = (float(v) for v in robot.lengths(q))
    tol = WIRE_TOLERANCE_MM
    if not (-tol <= l1 <= robot.Ls2 + tol and -tol <= l2 <= robot.Lc + tol):
        return None
    q = robot.config(min(max(l1, 0.0), robot.Ls2), min(max(l2, 0.0), robot.Lc), float(q[2]))
    if robot.free_rotation:
        q[2] = alpha_now + float(robot.angle_difference(alpha_now, q[2]))
    elif not bool(robot.within_limits(q)):
        return None
    return q


def target_messages(index: int, q: np.ndarray, tip_ras: np.ndarray, robot_to_ras: np.ndarray) -> list[Message]:
    """The two messages of waypoint ``index`` in the streaming extension: the tip pose and the joint values."""
    return [TransformMessage(device_name=f"TGT_{index}", matrix=tip_pose(tip_ras, float(q[2]), robot_to_ras)),
            NDArrayMessage(device_name=f"JNT_{index}", array=np.asarray(q, dtype=np.float64))]


def suction_message(index: int, on: bool) -> StringMessage:
    """The streaming extension's suction switch: from the move into waypoint ``index`` on, suction
    ``on`` or off (sent before that waypoint's targets, only where the plan's flag changes)."""
    return StringMessage(device_name=f"SUC_{index}", string="on" if on else "off")


def keepalive_query() -> QueryMessage:
    """The streaming extension's keep-alive, answered by STATUS(KEEPALIVE) with the last reached waypoint."""
    return QueryMessage(prefix="GET", data_type="STATUS", device_name="KEEPALIVE")


def current_status_query() -> QueryMessage:
    """BRP: answered by STATUS named after the phase the robot is in."""
    return QueryMessage(prefix="GET", data_type="STATUS", device_name="CURRENT_STATUS")


def position_query() -> QueryMessage:
    """BRP: answered by TRANSFORM(CURRENT_POSITION); also the keep-alive of a BRP navigation. The type is
    ``GET_TRANS`` as the OpenIGTLink library names it (the type field has 12 bytes)."""
    return QueryMessage(prefix="GET", data_type="TRANS", device_name="CURRENT_POSITION")


def capabilities_query() -> QueryMessage:
    """Asks whether the controller speaks the streaming extension; a plain BRP robot ignores it."""
    return QueryMessage(prefix="GET", data_type="STRING", device_name="CAPABILITIES")


def joints_query() -> QueryMessage:
    return QueryMessage(prefix="GET", data_type="SENSOR", device_name="CURRENT_JOINTS")


def joints_message(q: np.ndarray) -> SensorMessage:
    return SensorMessage(device_name="CURRENT_JOINTS", values=np.asarray(q, float), unit=0)


def query_id(device: str, prefix: str) -> str | None:
    """``0001`` from ``CMD_0001`` (any non-empty ID, letters too: BRP peers echo it exactly as sent)."""
    if not device.startswith(prefix + "_") or len(device) == len(prefix) + 1:
        return None
    return device[len(prefix) + 1:]


def index_of(device: str, prefix: str) -> int | None:
    """``7`` from ``TGT_7`` when ``prefix`` is ``TGT``; None otherwise."""
    if not device.startswith(prefix + "_"):
        return None
    try:
        return int(device[len(prefix) + 1:])
    except ValueError:
        return None
