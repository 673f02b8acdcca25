"""Faults the simulated controller can inject, as a flaky robot or network would show them."""

from __future__ import annotations

from dataclasses import dataclass


@dataclass
class Faults:
    """What goes wrong, and when (0 / -1 / False: never)."""

    drop_every: int = 0  # close the connection after every N messages received on it
    stall_after: int = 0  # stop reading and answering after N messages (once) ...
    stall_seconds: float = 0.0  # ... for this long
    corrupt_sent: int = 0  # flip a byte in the body of the Nth message sent (1-based, once)
    refuse_index: int = -1  # refuse the target with this waypoint index
    startup_error: bool = False  # START_UP answers NOT_READY: the robot's hardware is not there
    hardware_error_after: float = 0.0  # the actuators fail this many seconds into the first move (once)
