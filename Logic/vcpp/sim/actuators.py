"""The simulated robot's actuators: moves at the velocity limits (scaled in time), the waypoint queue,
and the joints and progress it keeps on disk across a restart, as a robot with encoders does.

A mix-in of :class:`.controller.SimulatedController`, which owns the connections and the protocol.
"""

from __future__ import annotations

import json
import os
import time

import numpy as np

from ..errors import VCPPError
from ..link.igtl import TransformMessage
from ..link.protocol import STATUS_OK, Connection, joints_message, status, tip_pose
from ..robot.entry import transform_points


class Actuators:
    """Motion and state of the simulated robot (see the module docstring)."""

    def tip_of(self, q: np.ndarray) -> np.ndarray:
        """The tip of joints ``q`` in RAS, through the registration (mm)."""
        return transform_points(self.registration, self.robot.fk(q))

    def pose_of(self, q: np.ndarray) -> np.ndarray:
        """The tip pose in RAS of joints ``q`` (see :func:`vcpp.link.protocol.tip_pose`)."""
        return tip_pose(self.tip_of(q), float(q[2]), self.registration)

    def stream(self, conn: Connection) -> None:
        self.send(conn, TransformMessage(device_name="CURRENT_POSITION", matrix=self.pose_of(self.q)))
        if self.session.stream:  # a plain BRP navigation reads only transforms while the robot moves
            self.send(conn, joints_message(self.q))

    def _hardware_fault_due(self) -> bool:
        f = self.faults.hardware_error_after
        return bool(f) and not self._hardware_failed and time.monotonic() - self.motion[3] >= f  # type: ignore[index]

    def halt(self) -> None:
        if self.motion is not None:
            self.q = self._position_now()
            self._save_state()
        self.motion = None
        self.queue.clear()
        self.suction = False  # a halted robot does not aspirate

    def _save_state(self) -> None:
        if not self.state_path:
            return
        from ..atomic import atomic_path

        text = json.dumps({"format": "vcpp-controller-state", "version": 1, "q": self.q.tolist(),
                           "progress": self.progress})
        with atomic_path(self.state_path) as tmp:
            with open(tmp, "w", encoding="utf-8") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())

    def _load_state(self) -> None:
        try:
            st = json.loads(open(self.state_path, encoding="utf-8").read())
        except FileNotFoundError:
            return
        except (OSError, ValueError) as exc:
            raise VCPPError(f"the controller state {self.state_path} cannot be read ({exc}): move it away to start "
                            "afresh") from None
        if st.get("format") != "vcpp-controller-state" or st.get("version") != 1:
            raise VCPPError(f"{self.state_path} is not a controller state of this version")
        self.q = np.asarray(st["q"], float)
        self.progress = {str(k): int(v) for k, v in st.get("progress", {}).items()}
        # what a restart resumes from: a kill after the save and before the "reached" line loses that line
        self.log(event="state_loaded", progress=self.progress, q=self.q.tolist())

    def _motion_left(self) -> float:
        _, _, _, t0, dur = self.motion  # type: ignore[misc]
        return max(0.0, t0 + dur - time.monotonic())

    def _position_now(self) -> np.ndarray:
        i, qa, qb, t0, dur = self.motion  # type: ignore[misc]
        f = 1.0 if dur <= 0 else min(1.0, (time.monotonic() - t0) / dur)
        return self.robot.interpolate(qa, qb, np.array([f]))[0]

    def advance(self, conn: Connection) -> None:
        """Move on: finish the current motion if its time is up and start the next queued one. A target
        queued before the motion ended starts when it ended (the robot moves on without a pause, whenever
        this loop gets to look), one that came later when it came."""
        finished_at = None
        while True:
            if self.motion is not None:
                i, qa, qb, t0, dur = self.motion
                if time.monotonic() - t0 < dur:
                    self.q = self._position_now()
                    return
                self.q = qb.copy()
                self.motion = None
                finished_at = t0 + dur
                if i < 0:  # the BRP target: arrival, then where the robot is
                    self._save_state()
                    self.log(event="reached", index=i, q=self.q.tolist())
                    self.send(conn, status("MOVE_TO_TARGET", STATUS_OK, 0, "", "target reached"))
                    self.send(conn, TransformMessage(device_name="CURRENT_POSITION", matrix=self.pose_of(self.q)))
                    continue
                self.progress[self.plan_id] = i
                self._save_state()
                # motion_s: the move's duration at the actuator limits (real time, before the time scale)
                self.log(event="reached", index=i, q=self.q.tolist(), motion_s=float(self.robot.move_time(qa, qb)),
                         suction=self.suction)
                if not self.queue:  # at rest: where it stopped, before the word that it arrived
                    self.stream(conn)
                self.send(conn, status("MOVE_TO_TARGET", STATUS_OK, i, "REACHED"))
            if not self.queue:
                return
            i, q, came = self.queue.pop(0)
            if i in self.suction_at:  # the plan switches the suction from this move on
                self.suction = self.suction_at.pop(i)
            dur = self.time_scale * float(self.robot.move_time(self.q, q))
            start = time.monotonic() if finished_at is None else max(finished_at, came)
            self.motion = (i, self.q.copy(), q, start, dur)
