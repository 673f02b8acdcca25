"""A plain BRP robot for tests: no streaming extension, written from the ProstateBRP protocol as its
reference robot simulator behaves. ``vcpp execute`` must drive it with BRP messages only.

    python Testing/brp_robot.py --log FILE [--startup-error] [--out-of-range-at K] [--hardware-error-at K]
                                [--think-first S] [--answer-unknown] [--no-position-answer]

It prints ``brp robot listening on 127.0.0.1:PORT`` and logs every message it receives (JSON lines).
It answers as the reference robot does: ``ACK_<id>``, ``CURRENT_STATUS``, the phase's STATUS; the
target of TARGETING echoed as ``ACK_<id>``, ``STATUS TARGET``, ``TRANSFORM TARGET``; MOVE_TO_TARGET
streams a few ``CURRENT_POSITION`` on the way, then ``STATUS MOVE_TO_TARGET`` and the position; it
ignores what it does not know (such as ``GET_STRING CAPABILITIES``).
"""

from __future__ import annotations

import argparse
import json
import socket
import sys
import time

import numpy as np

from vcpp.link.igtl import QueryMessage, StatusMessage, StringMessage, TransformMessage
from vcpp.link.protocol import Connection, ConnectionLost


class BRPRobot:
    def __init__(self, log: str, startup_error: bool, out_of_range_at: int, hardware_error_at: int,
                 think_first: float = 0.0, answer_unknown: bool = False, answer_position: bool = True):
        self.log = open(log, "a", encoding="utf-8")
        self.startup_error = startup_error
        self.out_of_range_at = out_of_range_at  # refuse the K-th target (0-based) as out of range
        self.hardware_error_at = hardware_error_at  # fail while moving to the K-th target
        self.think_first = think_first  # silent for this long over the first target, as robots that plan do
        self.answer_unknown = answer_unknown  # answer queries it does not know with STATUS 12 (unknown instruction)
        self.answer_position = answer_position  # answer GET_TRANS CURRENT_POSITION (older reference robots do not)
        self.phase = "UNDEFINED"
        self.pose = np.eye(4)
        self.target: np.ndarray | None = None
        self.calibrated = False
        self.targets = 0
        self.moves = 0

    def serve(self, server: socket.socket) -> None:
        while True:
            sock, _ = server.accept()
            conn = Connection(sock)
            try:
                while True:
                    m = conn.recv(1.0)
                    if m is not None:
                        self.handle(conn, m)
            except ConnectionLost:
                conn.close()

    def status(self, conn: Connection, name: str, code: int, error: str = "") -> None:
        conn.send(StatusMessage(device_name=name, code=code, subcode=0, error_name=error, status_string=""))

    def handle(self, conn: Connection, m) -> None:
        self.log.write(json.dumps({"type": m.type_name, "device": m.device_name,
                                   "string": getattr(m, "string", None), "encoding": getattr(m, "encoding", None)})
                       + "\n")
        self.log.flush()
        if isinstance(m, StringMessage) and m.device_name.startswith("CMD_"):
            qid = m.device_name[4:]
            conn.send(StringMessage(device_name=f"ACK_{qid}", string=m.string))
            self.status(conn, "CURRENT_STATUS", 1, m.string)
            self.enter(conn, m.string)
        elif isinstance(m, TransformMessage) and m.device_name.startswith("CLB_"):
            conn.send(TransformMessage(device_name="ACK_" + m.device_name[4:], matrix=m.matrix))
            self.calibrated = self.phase == "CALIBRATION"
            self.pose = np.asarray(m.matrix, float).copy()  # home: the tip at the robot frame's origin
            self.status(conn, "CALIBRATION", 1 if self.calibrated else 13)
        elif isinstance(m, TransformMessage) and m.device_name.startswith("TGT_") and self.phase == "TARGETING":
            conn.send(TransformMessage(device_name="ACK_" + m.device_name[4:], matrix=m.matrix))
            k, self.targets = self.targets, self.targets + 1
            if k == 0 and self.think_first:
                time.sleep(self.think_first)
            if k == self.out_of_range_at:
                self.status(conn, "TARGET", 10, "OUT_OF_RANGE")
                return
            self.target = np.asarray(m.matrix, float).copy()
            self.status(conn, "TARGET", 1)
            conn.send(TransformMessage(device_name="TARGET", matrix=self.target))
        elif isinstance(m, QueryMessage) and m.type_name == "GET_STATUS" and m.device_name == "CURRENT_STATUS":
            self.status(conn, self.phase, 1)
        elif isinstance(m, QueryMessage) and m.type_name == "GET_TRANS" and m.device_name == "CURRENT_POSITION":
            if self.answer_position:
                conn.send(TransformMessage(device_name="CURRENT_POSITION", matrix=self.pose))
        elif isinstance(m, QueryMessage) and self.answer_unknown:
            self.status(conn, m.device_name or m.type_name, 12, "UNKNOWN_INSTRUCTION")

    def enter(self, conn: Connection, phase: str) -> None:
        self.phase = phase
        target, self.target = self.target, None
        if phase == "START_UP":
            self.status(conn, phase, 13 if self.startup_error else 1)
        elif phase == "TARGETING":
            self.status(conn, phase, 1 if self.calibrated else 13)
        elif phase == "MOVE_TO_TARGET":
            if target is None:
                self.status(conn, phase, 13)
                return
            k, self.moves = self.moves, self.moves + 1
            start = self.pose.copy()
            for f in (0.25, 0.5, 0.75):
                on_the_way = start.copy()
                on_the_way[:3, 3] = (1 - f) * start[:3, 3] + f * target[:3, 3]
                conn.send(TransformMessage(device_name="CURRENT_POSITION", matrix=on_the_way))
                if k == self.hardware_error_at:
                    self.pose = on_the_way
                    self.status(conn, phase, 18, "HARDWARE_FAILURE")
                    return
            self.pose = target
            self.status(conn, phase, 1)
            conn.send(TransformMessage(device_name="CURRENT_POSITION", matrix=self.pose))
        elif phase in ("MANUAL", "STOP", "EMERGENCY"):
            self.status(conn, phase, 1)


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--log", required=True)
    ap.add_argument("--startup-error", action="store_true")
    ap.add_argument("--out-of-range-at", type=int, default=-1)
    ap.add_argument("--hardware-error-at", type=int, default=-1)
    ap.add_argument("--think-first", type=float, default=0.0)
    ap.add_argument("--answer-unknown", action="store_true")
    ap.add_argument("--no-position-answer", action="store_true")
    args = ap.parse_args()
    server = socket.socket()
    server.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    server.bind(("127.0.0.1", 0))
    server.listen(1)
    print(f"brp robot listening on 127.0.0.1:{server.getsockname()[1]}", flush=True)
    try:
        BRPRobot(args.log, args.startup_error, args.out_of_range_at, args.hardware_error_at,
                 args.think_first, args.answer_unknown, not args.no_position_answer).serve(server)
    except KeyboardInterrupt:
        sys.exit(0)


if __name__ == "__main__":
    main()
