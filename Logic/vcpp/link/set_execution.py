"""Executing a plan set: its plans one after the other, each an ordinary execution with its own journal.

Between two plans the robot is retracted (the last waypoint of every plan is on the entry axis or, for
a stopped plan, wherever the STOP left it) and re-docked or re-angled to the next trajectory: the run
waits for the operator's word that the robot is registered for it (``confirm``), or goes straight on in
batch runs. Each plan's journal (``<set folder>/journal_<k>.jsonl``) makes a run stopped anywhere
resume with each waypoint of the set executed exactly once: finished plans report so and send nothing.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

from ..errors import VCPPError
from ..plan.plan_set import load_plan_set
from .execution import ExecutionReport, PlanExecution


@dataclass
class SetReport:
    """How a set's execution ended: ``outcome`` of the last plan run, the reports in order."""

    outcome: str
    reports: list[ExecutionReport] = field(default_factory=list)
    message: str = ""


def journal_of(set_path: str | os.PathLike, k: int) -> Path:
    """The journal of the set's ``k``-th plan (1-based)."""
    return Path(set_path).parent / f"journal_{k}.jsonl"


def current_member(set_path: str | os.PathLike) -> tuple[int, list, Optional[Path]]:
    """Which plan of the set the robot is on: the last one whose journal records a reached waypoint
    (1-based), the set's plans (read and checked), and that journal (None, and plan 1, before anything
    ran)."""
    from ..plan.journal import read_journal

    pset, plans = load_plan_set(set_path)
    current, journal = 1, None
    for k, doc in enumerate(plans, start=1):
        path = journal_of(set_path, k)
        if path.exists() and read_journal(path, doc.plan_id).reached:
            current, journal = k, path
    return current, plans, journal


def run_plan_set(set_path: str | os.PathLike, host: str, port: int, resume: bool = False,
                 confirm: Optional[Callable[[int, int, str], bool]] = None,
                 make: Optional[Callable[..., PlanExecution]] = None, **execution_kw) -> SetReport:
    """Run every plan of the set in order (see the module docstring). ``confirm(k, n, text)`` is asked
    before plan ``k`` of ``n`` when ``k > 1`` (and the plan has not finished already); False stops the
    run. ``make(plan_path, journal, resume)`` builds each execution (the command line passes one that
    wires its progress and Ctrl-C); the others take ``execution_kw``."""
    pset, plans = load_plan_set(set_path)  # every plan there and of one input and robot, before any move
    n = len(plans)
    out = SetReport("done")
    for k, (t, path) in enumerate(zip(pset.trajectories, pset.plan_paths()), start=1):
        journal = journal_of(set_path, k)
        if journal.exists() and journal.stat().st_size and not resume:
            raise VCPPError(f"journal {journal} exists: resume the set (it continues where it stopped) or plan it "
                            "into a new folder")
        finished = resume and journal.exists() and _finished(journal, plans[k - 1].plan_id, len(plans[k - 1]))
        if k > 1 and not finished and confirm is not None:
            text = (f"trajectory {k} of {n}: retract the robot, re-{'dock it at burr hole' if t.burr_hole > 1 else 'angle it through burr hole'} "
                    f"{t.burr_hole} toward target R {t.target_ras[0]:.1f}, A {t.target_ras[1]:.1f}, S {t.target_ras[2]:.1f} "
                    "and register it")
            if not confirm(k, n, text):
                out.outcome, out.message = "stopped", f"stopped before trajectory {k}: the operator did not go on"
                return out
        ex = make(path, journal, resume) if make else PlanExecution(path, host, port, journal=journal,
                                                                      resume=resume, **execution_kw)
        report = ex.run() if not make else _run(ex)
        out.reports.append(report)
        if report.outcome != "done":
            out.outcome, out.message = report.outcome, f"trajectory {k} of {n}: {report.message}"
            return out
    return out


def _run(ex: PlanExecution) -> ExecutionReport:
    ex.start()
    while ex.wait(0.2) is None:
        pass
    return ex.report


def _finished(journal: Path, plan_id: str, waypoints: int) -> bool:
    from ..plan.journal import read_journal

    return read_journal(journal, plan_id).last_reached >= waypoints - 1
