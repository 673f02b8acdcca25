"""Commands that talk to the robot: execute, clear-emergency, and the simulated controller."""

from __future__ import annotations

import sys
import time

import numpy as np

from .. import defaults
from ..errors import VCPPError


def cmd_execute(args) -> int:
    import signal

    from ..link.execution import PlanExecution
    from ..plan.plan_set import is_plan_set
    from ..progress import ProgressReporter

    bar = ProgressReporter(enabled=not args.quiet, quiet_s=0.0)

    def show(ev):
        if ev.kind == "reached":
            bar.update(ev.reached, ev.total, f"waypoints  swept {100 * ev.coverage:5.1f} %  left "
                       + ("--:--" if not np.isfinite(ev.eta_s) else f"{int(ev.eta_s // 60):02d}:{int(ev.eta_s % 60):02d}"))
        elif ev.kind in ("reconnecting", "phase") and not args.quiet:
            bar.close()
            print(f"{ev.kind}: {ev.message}", file=sys.stderr, flush=True)

    current: list[PlanExecution] = []
    interrupted = []

    def make(plan, journal, resume):
        ex = PlanExecution(plan, args.host, args.port, journal=journal, resume=resume, window=args.window,
                           connect_timeout=args.timeout, callback=show, header_version=2 if args.igtl_v2 else 1,
                           protocol=args.protocol)
        current[:] = [ex]  # (what the link does with the plan's suction flags is said once it is negotiated)
        if interrupted:  # Ctrl-C came between two plans of a set: this one does not start
            ex.stop(emergency=args.emergency)
        return ex

    def on_sigint(signum, frame):
        # Ctrl-C: STOP (or EMERGENCY) goes out from the execution thread, which then waits for the
        # robot's STATUS and writes the journal; this process waits for that before it exits
        if not interrupted:
            print(f"\nvcpp: interrupted: sending {'EMERGENCY' if args.emergency else 'STOP'} to the robot...",
                  file=sys.stderr, flush=True)
        interrupted.append(signum)
        for ex in current:
            ex.stop(emergency=args.emergency)
        if not current:
            raise KeyboardInterrupt

    if is_plan_set(args.plan):
        return _execute_set(args, make, on_sigint, bar, interrupted)
    ex = make(args.plan, args.journal, args.resume)
    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        ex.start()
        while ex.wait(0.2) is None:
            pass
    finally:
        signal.signal(signal.SIGINT, previous)
    bar.close()
    return _report(ex.report, interrupted)


def _report(r, interrupted, prefix: str = "") -> int:
    if r.already_finished:
        print(f"{prefix}already finished: {r.message}")
        return 0
    link = {"stream": "streaming extension", "brp": "plain BRP"}.get(r.protocol, "no session")
    before = f" ({r.before} of them before this run)" if r.before else ""
    print(f"{prefix}{r.outcome}: {r.reached} of {r.total} waypoints executed{before} (last index {r.last_index}), "
          f"{r.reconnects} reconnection(s), {link}{': ' + r.message if r.message else ''}")
    if interrupted or r.outcome == "stopped":
        return 130
    return 0 if r.outcome == "done" else 3


def _execute_set(args, make, on_sigint, bar, interrupted) -> int:
    import signal

    from ..link.set_execution import run_plan_set

    if args.journal:
        raise VCPPError("a plan set keeps one journal per plan beside plan_set.json: leave out --journal "
                        "(resume with --resume)")

    def confirm(k, n, text):
        if args.yes:
            print(f"{text}: going on (--yes)", flush=True)
            return True
        bar.close()
        print(f"{text}; then press Enter to go on (Ctrl-C stops)", flush=True)
        try:
            return sys.stdin.readline() != ""
        except KeyboardInterrupt:
            return False

    previous = signal.signal(signal.SIGINT, on_sigint)
    try:
        out = run_plan_set(args.plan, args.host, args.port, resume=args.resume, confirm=confirm, make=make)
    finally:
        signal.signal(signal.SIGINT, previous)
    bar.close()
    code = 0
    for k, r in enumerate(out.reports, start=1):
        code = max(code, _report(r, interrupted, prefix=f"trajectory {k}: "))
    if out.outcome == "done":
        print(f"the set is done: {len(out.reports)} trajectories executed")
    elif out.message and not out.reports or out.outcome == "stopped":
        print(out.message)
        code = max(code, 130)
    return code


def cmd_clear_emergency(args) -> int:
    from ..link.protocol import STATUS_OK, Connection, command
    from ..link.igtl import StatusMessage

    try:
        conn = Connection.connect(args.host, args.port, args.timeout)
    except OSError as exc:
        raise VCPPError(f"cannot reach the robot controller at {args.host}:{args.port} ({exc})") from None
    try:
        conn.send(command(1, "START_UP"))
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            m = conn.recv(0.2)
            if isinstance(m, StatusMessage) and m.device_name == "START_UP":
                if m.code != STATUS_OK:
                    raise VCPPError(f"the controller did not clear the emergency stop: {m.error_name} {m.status_string}")
                print(f"the emergency stop of the robot at {args.host}:{args.port} is cleared; it is in START_UP. "
                      "Resume with vcpp execute --resume.")
                return 0
        raise VCPPError(f"no answer from the controller at {args.host}:{args.port} within {args.timeout:g} s")
    finally:
        conn.close()


def cmd_controller(args) -> int:
    from ..sim.controller import Faults, run_controller
    from ..robot.kinematics import resolve_robot

    robot = resolve_robot(None if args.radius else args.tube, args.radius)
    faults = Faults(args.drop_every, args.stall_after, args.stall_seconds, args.corrupt_sent, args.refuse,
                    args.startup_error, args.hardware_error_after)
    run_controller(args.host, args.port, robot, args.time_scale, args.log, faults, args.state)
    return 0



def register(command) -> None:
    """Add this group's commands; ``command(name, help)`` makes a sub-parser."""
    p = command("execute", "send a plan (or a plan set, one trajectory after the other) to the robot controller "
                "over OpenIGTLink and monitor it")
    p.add_argument("plan", help="plan.json, or plan_set.json of vcpp trajectory --trajectories K")
    p.add_argument("--host", default=defaults.HOST, help="the controller's address")
    p.add_argument("--port", type=int, default=defaults.PORT, help="the controller's OpenIGTLink port")
    p.add_argument("--timeout", type=float, default=defaults.CONNECT_TIMEOUT_S, help="connect timeout in s")
    p.add_argument("--window", type=int, default=defaults.WINDOW, help="waypoints in flight at most")
    p.add_argument("--journal", help="journal file (JSON lines) recording every reached waypoint")
    p.add_argument("--resume", action="store_true", help="continue the execution recorded in --journal")
    p.add_argument("--emergency", action="store_true", help="Ctrl-C sends EMERGENCY (latched) instead of STOP")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument("--igtl-v2", action="store_true", help="send OpenIGTLink header version 2")
    p.add_argument("--yes", action="store_true", help="a plan set: go on to the next trajectory without waiting for "
                   "the operator (batch runs; the robot must be re-docked or re-angled by then)")
    p.add_argument("--protocol", choices=("auto", "stream", "brp"), default="auto",
                   help="auto: the streaming extension when the controller announces it, plain BRP otherwise; "
                   "stream: require the extension; brp: plain BRP (one TARGETING + TGT_ + MOVE_TO_TARGET per waypoint)")
    p.set_defaults(func=cmd_execute)

    p = command("clear-emergency", "clear a latched emergency stop (an operator's decision: check the patient and "
                "the robot first); the robot goes to START_UP")
    p.add_argument("--host", default=defaults.HOST, help="the controller's address")
    p.add_argument("--port", type=int, default=defaults.PORT, help="the controller's OpenIGTLink port")
    p.add_argument("--timeout", type=float, default=defaults.CONNECT_TIMEOUT_S, help="seconds to wait for the answer")
    p.set_defaults(func=cmd_clear_emergency)

    p = command("controller", "run the simulated actuator controller: an OpenIGTLink server speaking BRP and the "
                "vcpp streaming extension")
    p.add_argument("--host", default=defaults.HOST, help="address to bind")
    p.add_argument("--port", type=int, default=defaults.PORT, help="port to listen on")
    p.add_argument("--tube", default=defaults.TUBE, help="the robot's tube: paper-physical, r17, r19, r21, r23")
    p.add_argument("--radius", type=float, help="a simulation tube of this radius in mm instead of --tube")
    p.add_argument("--time-scale", type=float, default=1.0, help="x real motion time; 0 = arrive at once")
    p.add_argument("--log", help="JSON-lines log of every message received and waypoint reached")
    p.add_argument("--state", help="file where the controller keeps the joints and each plan's last reached waypoint, "
                   "saved before each REACHED: a restarted controller goes on from it, as a robot with encoders")
    p.add_argument("--drop-every", type=int, default=0, help="fault: close the connection after every N messages (0: never)")
    p.add_argument("--stall-after", type=int, default=0, help="fault: stop answering after N messages ... (0: never)")
    p.add_argument("--stall-seconds", type=float, default=3.0, help="... for this many seconds")
    p.add_argument("--corrupt-sent", type=int, default=0, help="fault: corrupt the Nth message sent (0: none)")
    p.add_argument("--refuse", type=int, default=-1, help="fault: refuse the target with this waypoint index (-1: none)")
    p.add_argument("--startup-error", action="store_true", help="fault: START_UP answers NOT_READY (hardware not present)")
    p.add_argument("--hardware-error-after", type=float, default=0.0,
                   help="fault: the actuators fail this many seconds into the first move (0: never)")
    p.set_defaults(func=cmd_controller)
