"""The execution journal: an append-only JSON-lines record of which waypoints the robot reached.

One writer (:class:`Journal`, used by the robot link) and one reader (:func:`read_journal`,
used by the link to resume, by re-planning for the robot's configuration and by the
comparison for the duration). Every record is fsync'd; a torn last line (a crash mid-write)
is ignored, and the journal is checked to belong to the plan it is read with.

Records: ``{"event": "start", "format": "vcpp-journal", "version": 1, "plan_id": ..., "t": ...}``,
``{"event": "reached", "index": i, "q": [...], "t": ...}``, and an end record
(``done`` / ``stopped`` / ``failed``). Times ``t`` are seconds since the epoch.
"""

from __future__ import annotations

import json
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional

from ..errors import JournalError

JOURNAL_FORMAT = "vcpp-journal"
JOURNAL_VERSION = 1


@dataclass
class JournalRecord:
    """What a journal says: the plan it belongs to, the reached waypoints and when."""

    path: Path
    plan_id: Optional[str] = None
    started_t: Optional[float] = None
    reached: list[int] = field(default_factory=list)
    reached_t: list[float] = field(default_factory=list)
    outcome: Optional[str] = None

    @property
    def last_reached(self) -> int:
        """The last reached waypoint index (-1: none)."""
        return max(self.reached) if self.reached else -1

    @property
    def duration_min(self) -> Optional[float]:
        """Minutes from the start to the last reached waypoint (None when either is missing)."""
        if self.started_t is None or not self.reached_t:
            return None
        return (max(self.reached_t) - self.started_t) / 60.0


def read_journal(path: str | os.PathLike, plan_id: Optional[str] = None) -> JournalRecord:
    """Read a journal; with ``plan_id``, refuse one that another plan started (:class:`JournalError`)."""
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8", errors="replace")
    except FileNotFoundError:
        raise JournalError(f"journal {p} does not exist: give the journal that `vcpp execute --journal` wrote") from None
    except OSError as exc:
        raise JournalError(f"journal {p} cannot be read ({exc})") from None
    rec = JournalRecord(p)
    for line in text.splitlines():
        try:
            ev = json.loads(line)
        except ValueError:
            continue  # a torn line after a crash
        if not isinstance(ev, dict):
            continue
        kind = ev.get("event")
        if kind == "start":
            if plan_id is not None and ev.get("plan_id") not in (None, plan_id):
                raise JournalError(f"journal {p} belongs to another plan: give a new «journal» or the right plan")
            if rec.plan_id is None:
                rec.plan_id, rec.started_t = ev.get("plan_id"), ev.get("t")
        elif kind == "reached":
            try:
                rec.reached.append(int(ev["index"]))
                if ev.get("t") is not None:
                    rec.reached_t.append(float(ev["t"]))
            except (KeyError, TypeError, ValueError):
                continue
        elif kind == "finished_before":  # the controller's word that the whole plan was reached earlier
            try:
                last = int(ev["last_index"])
            except (KeyError, TypeError, ValueError):
                continue
            rec.reached = list(range(last + 1))
            rec.outcome = "done"
        elif kind in ("done", "stopped", "failed"):
            rec.outcome = kind
    return rec


class Journal:
    """Appends fsync'd records to a journal file (the robot link's side)."""

    def __init__(self, path: str | os.PathLike):
        self.path = Path(path)

    def read(self, plan_id: Optional[str] = None) -> JournalRecord:
        return read_journal(self.path, plan_id) if self.path.exists() else JournalRecord(self.path)

    def last_reached(self, plan_id: str) -> int:
        """The last reached waypoint of plan ``plan_id`` recorded here (-1: none)."""
        return self.read(plan_id).last_reached

    def write_start(self, plan_id: str, plan_path: str, waypoints: int, t: float) -> None:
        self.write(event="start", format=JOURNAL_FORMAT, version=JOURNAL_VERSION, plan=plan_path, plan_id=plan_id,
                   waypoints=waypoints, t=t)

    def write(self, **event) -> None:
        line = json.dumps(event) + "\n"
        with self.path.open("a+", encoding="utf-8") as f:
            # a torn last line (crash mid-write) must not swallow this record: start on a new line
            f.seek(0, os.SEEK_END)
            if f.tell() > 0:
                f.seek(f.tell() - 1)
                if f.read(1) != "\n":
                    line = "\n" + line
            f.write(line)
            f.flush()
            os.fsync(f.fileno())
