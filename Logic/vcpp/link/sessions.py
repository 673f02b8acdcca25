"""The two sessions a plan execution speaks over one connection: plain BRP (one TARGETING, target
and MOVE_TO_TARGET per waypoint, as ProstateBRP robots expect) and the vcpp streaming extension
(joint targets in a window, REACHED reports, resume from the controller's word).

Each is a mix-in of :class:`vcpp.link.execution.PlanExecution`, which owns the plan, the journal,
the connection loop and the halting; a session only says what to send and what to wait for.
"""

from __future__ import annotations

import time

import numpy as np

from ..errors import VCPPError
from .igtl import SensorMessage, StatusMessage, TransformMessage
from .protocol import (STATUS_OK, Connection, ConnectionLost, joints_of_pose, joints_query, keepalive_query,
                       pose_rotation, position_query, suction_message, target_messages, tip_pose)


class _FinishedBefore(Exception):
    """The controller reports the whole plan reached before this run began."""


class BRPSession:
    """Plain BRP, waypoint by waypoint (see the module docstring)."""

    #: Silence (s) after which a plain-BRP link counts as lost.
    BRP_SILENCE_S = 5.0
    #: A BRP robot's TARGET and arrival CURRENT_POSITION must be this close to the plan's tip (mm).
    POSE_TOLERANCE_MM = 1.0

    def _check_pose(self, pose: np.ndarray, i: int, what: str) -> None:
        """``pose`` (a BRP robot's TARGET or arrival) must be waypoint ``i``: the tip within 1 mm and, with
        the tip on the axis where the position cannot tell it, the tube's rotation within 0.01 rad."""
        off = float(np.linalg.norm(np.asarray(pose, float)[:3, 3] - self.tips[i]))
        if off > self.POSE_TOLERANCE_MM:
            raise VCPPError(f"{what} for waypoint {i} is {off:.2f} mm from the planned tip (at most "
                            f"{self.POSE_TOLERANCE_MM:g} mm): stopping")
        if float(self.robot.tip_offset(self.q[i])) < 1e-6:
            turn = pose_rotation(pose, self.robot_to_ras)
            if turn is None or abs(float(self.robot.angle_difference(self.q[i][2], turn))) > self.POSITION_TOLERANCE[2]:
                raise VCPPError(f"{what} for waypoint {i} does not carry the planned tube rotation "
                                f"{self.q[i][2]:.3f} rad (the tip is on the axis, where only the rotation says it): stopping")

    def _session_brp(self, conn: Connection, t_start: float, reached_at_start: int) -> None:
        """Plain BRP: where the robot is, then one TARGETING + TGT_ + MOVE_TO_TARGET cycle per waypoint."""
        # some BRP robots report the position only while moving: a first run needs none, a resume does
        conn.send(position_query())
        pos = self._await(conn, lambda m: isinstance(m, TransformMessage) and m.device_name == "CURRENT_POSITION", 1.5,
                          "GET_TRANS CURRENT_POSITION", or_none=True)
        pose = None if pos is None else np.asarray(pos.matrix, float)
        if pose is None and self.last >= 0:
            raise VCPPError("the robot does not say where it is (no answer to GET_TRANS CURRENT_POSITION): resuming "
                            "needs that; nothing was sent")
        if pose is not None:
            self.current_pose = pose
            q_now = joints_of_pose(self.robot, pose, self.robot_to_ras,
                                   float(self.q[self.last][2]) if self.last >= 0 else 0.0)
            if q_now is None:
                raise VCPPError("the robot reports a position its tubes cannot reach: nothing was sent")
            nxt = self.last + 1
            if self.last >= 0 and nxt < len(self.q) and \
                    np.all(self._joint_offset(q_now, self.q[nxt]) <= self.POSITION_TOLERANCE):
                # the move to the next waypoint finished while the link was down: the robot's position says so
                self._record_reached(nxt, source="robot position")
            self.current_q = q_now
            self._check_where_the_robot_is()
        while self.last + 1 < len(self.q):
            i = self.last + 1
            self._phase(conn, "TARGETING", announce=i == 0)
            pose = tip_pose(self.tips[i], float(self.q[i][2]), self.robot_to_ras)
            conn.send(TransformMessage(device_name=f"TGT_{i}", matrix=pose))
            self._sent_at[i] = time.monotonic()
            self._await(conn, lambda m: isinstance(m, TransformMessage) and m.device_name == f"ACK_{i}", 10.0,
                        f"TGT_{i} (ACK)")
            self._await(conn, lambda m: isinstance(m, StatusMessage) and m.device_name == "TARGET", 10.0,
                        f"waypoint {i}")
            tgt = self._await(conn, lambda m: isinstance(m, TransformMessage) and m.device_name == "TARGET", 10.0,
                              f"waypoint {i} (TARGET)")
            self._check_pose(tgt.matrix, i, "the robot's TARGET")
            self._phase(conn, "MOVE_TO_TARGET", wait_status=False, announce=i == 0)
            move_s = float(self.robot.move_time(self.q[i - 1] if i else self.q[0], self.q[i]))
            self._await(conn, lambda m: isinstance(m, StatusMessage) and m.device_name == "MOVE_TO_TARGET",
                        30.0 + 5.0 * move_s, f"MOVE_TO_TARGET {i}")
            arrived = self._await(conn, lambda m: isinstance(m, TransformMessage) and m.device_name == "CURRENT_POSITION",
                                  5.0, f"the position after MOVE_TO_TARGET {i}")
            self._check_pose(arrived.matrix, i, "where the robot arrived")
            self._reached_now(i, t_start, reached_at_start)


class StreamSession:
    """The vcpp streaming extension (see the module docstring)."""

    def _session_stream(self, conn: Connection, t_start: float, reached_at_start: int) -> None:
        """The streaming extension: joint targets with a window, REACHED reports, resume from the controller."""
        self._phase(conn, "TARGETING")
        self._phase(conn, "MOVE_TO_TARGET", wait_status=True)
        # where are we? the controller's progress for this plan, and the joints
        conn.send(keepalive_query())
        ka = self._await(conn, lambda m: isinstance(m, StatusMessage) and m.device_name == "KEEPALIVE", 5.0, "KEEPALIVE")
        controller_last = int(ka.subcode)
        if controller_last >= len(self.q):
            raise VCPPError(f"the controller reports waypoint {controller_last} reached, but the plan has {len(self.q)}")
        if controller_last == len(self.q) - 1 and self.last < 0 and not self.reconnects:
            raise _FinishedBefore  # the controller ran the whole plan before this run: nothing to send or record
        # reached while our link was down: the controller's word, recorded so a crash does not repeat them
        self._record_reached(controller_last, source="controller")
        conn.send(joints_query())
        js = self._await(conn, lambda m: isinstance(m, SensorMessage) and m.device_name == "CURRENT_JOINTS", 5.0, "joints")
        self.current_q = np.asarray(js.values, float)
        self._check_where_the_robot_is()
        next_send = first_send = self.last + 1
        in_flight: list[int] = []
        last_ping = time.monotonic()
        while self.last + 1 < len(self.q):
            if self._stop.is_set():
                return
            while len(in_flight) < self.window and next_send < len(self.q):
                if self.suction_carried and (next_send == first_send or
                                             self.doc.suction[next_send] != self.doc.suction[next_send - 1]):
                    # the first of this connection says the state, later ones where the plan switches it
                    conn.send(suction_message(next_send, bool(self.doc.suction[next_send])))
                for m in target_messages(next_send, self.q[next_send], self.tips[next_send], self.robot_to_ras):
                    conn.send(m)
                self._sent_at[next_send] = time.monotonic()
                in_flight.append(next_send)
                next_send += 1
            now = time.monotonic()
            if now - last_ping > self.keepalive_s:
                conn.send(keepalive_query())
                last_ping = now
            m = conn.recv(0.05)
            if m is None:
                if time.monotonic() - conn.last_received > self.silence_s:
                    raise ConnectionLost(f"the controller has been silent for {self.silence_s} s")
                continue
            if isinstance(m, StatusMessage) and m.device_name == "MOVE_TO_TARGET" and m.error_name == "REACHED":
                i = int(m.subcode)
                if i <= self.last:
                    continue  # already counted
                if i not in in_flight:
                    raise VCPPError(f"the controller reported waypoint {i} reached, which was not sent: stopping")
                # the controller works in order: reaching i means every earlier one in flight was reached
                # (a report lost to a corrupted message is recovered here)
                self._reached_now(i, t_start, reached_at_start)
                while in_flight and in_flight[0] <= i:
                    in_flight.pop(0)
            elif isinstance(m, StatusMessage) and m.device_name == "TARGET" and m.code != STATUS_OK:
                raise VCPPError(f"the controller refused waypoint {m.subcode}: {m.error_name} {m.status_string}")
            else:
                self._feedback(m)
