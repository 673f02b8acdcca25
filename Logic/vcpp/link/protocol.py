"""The robot protocol over OpenIGTLink (BRP conventions, joint-space targets): names and a socket wrapper.

Written down with a sequence diagram in ``docs/robot-protocol.md``. In short:

* phases: ``STRING(CMD_<n>, PHASE)`` -> ``STRING(ACK_<n>, PHASE)`` at once,
  ``STATUS(PHASE, OK | error)`` when done;
* plan identity: ``STRING(PLAN_ID, <sha256 of the plan>)`` in PLANNING; the
  controller keeps the last reached waypoint per plan id across connections;
* registration: ``TRANSFORM(CLB_<n>, robot->RAS)`` echoed as ``TRANSFORM(ACK_<n>)``;
* waypoint ``i``: ``TRANSFORM(TGT_<i>, tip pose in RAS)`` echoed as
  ``TRANSFORM(ACK_<i>)``, then ``NDARRAY(JNT_<i>, float64 [beta1 mm, beta2 mm, alpha rad])``
  answered by ``STATUS(TARGET, OK, subcode i, "ACCEPTED")`` or an error;
  ``STATUS(MOVE_TO_TARGET, OK, subcode i, "REACHED")`` when the robot is there;
* feedback: ``TRANSFORM(CURRENT_POSITION)`` and ``SENSOR(CURRENT_JOINTS)`` streamed;
* keep-alive and progress: ``GET_STATUS`` -> ``STATUS(KEEPALIVE, OK, subcode = last
  reached index or -1, error name = phase)``; ``GET_SENSOR(CURRENT_JOINTS)`` -> the joints.
"""

from __future__ import annotations

import select
import socket
import time

import numpy as np

from .. import defaults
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
STATUS_OK = 1
STATUS_CONFIG_ERROR = 10
STATUS_NOT_READY = 19
STATUS_UNKNOWN_ERROR = 2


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


def target_messages(index: int, q: np.ndarray, tip_ras: np.ndarray, robot_to_ras: np.ndarray) -> list[Message]:
    """The two messages of waypoint ``index``: the tip pose and the joint values."""
    pose = np.array(robot_to_ras, float, copy=True)
    pose[:3, 3] = tip_ras
    return [TransformMessage(device_name=f"TGT_{index}", matrix=pose),
            NDArrayMessage(device_name=f"JNT_{index}", array=np.asarray(q, dtype=np.float64))]


def keepalive_query() -> QueryMessage:
    return QueryMessage(prefix="GET", data_type="STATUS", device_name="")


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
