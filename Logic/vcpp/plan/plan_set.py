"""The plan-set document (``plan_set.json``): several trajectories, each an ordinary ``plan.json``.

A set lists its trajectories in the order they run: for each the entry and target (RAS mm), the tube,
the burr hole it goes through (1 = the first), the path of its plan (relative to the set file), what it
adds to the removal of the whole clot (ml) and its risk (the straight path through tissue, mm; the
least distance of the robot from each structure to avoid, mm). Then the whole clot's figures with all
of them (``outcome``: total, removed, residual, the two MISTIE III flags, the pieces) and ``by_count``:
what the first 1, 2, ... trajectories leave. Reading a set checks that every plan is there and that the
plans agree on the input and the robot, before anything is executed.
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Optional

from ..atomic import write_json
from ..errors import PlanFileError
from .document import PlanDocument, PlanRequest, load_plan

SET_FORMAT = "vcpp-plan-set"
SET_VERSION = 1


@dataclass
class SetTrajectory:
    """One trajectory of a set (see the module docstring); ``plan`` relative to the set file."""

    entry_ras: list[float]
    target_ras: list[float]
    tube: str
    plan: str
    burr_hole: int
    added_removed_ml: float
    risk: dict = field(default_factory=dict)


@dataclass
class PlanSet:
    """A set of trajectories with the whole clot's figures (see the module docstring)."""

    trajectories: list[SetTrajectory]
    request: Optional[PlanRequest]
    outcome: dict
    by_count: list[dict]
    holes: int = 1
    seconds: float = 0.0
    path: Optional[Path] = None

    def plan_paths(self) -> list[Path]:
        base = self.path.parent if self.path is not None else Path(".")
        return [base / t.plan for t in self.trajectories]

    def to_dict(self) -> dict:
        return {"format": SET_FORMAT, "version": SET_VERSION,
                "inputs": self.request.to_dict() if self.request is not None else None,
                "burr_holes": self.holes, "seconds": self.seconds,
                "trajectories": [asdict(t) for t in self.trajectories],
                **{k: v for k, v in self.outcome.items()}, "by_count": self.by_count}


def write_plan_set(path: str | os.PathLike, pset: PlanSet) -> Path:
    """Write ``plan_set.json`` atomically."""
    write_json(path, pset.to_dict())
    pset.path = Path(path)
    return Path(path)


def is_plan_set(path: str | os.PathLike) -> bool:
    """Whether ``path`` is a plan-set document (by its format field; False for anything unreadable)."""
    try:
        with open(path, encoding="utf-8") as f:
            head = f.read(4096)
    except OSError:
        return False
    return f'"{SET_FORMAT}"' in head


def load_plan_set(path: str | os.PathLike) -> tuple[PlanSet, list[PlanDocument]]:
    """Read and check a set: its format, every plan present and readable, all of one input and one
    robot. Returns the set and its plans in order (:class:`PlanFileError` with what to do otherwise)."""
    p = Path(path)
    try:
        doc: Any = json.loads(p.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise PlanFileError(f"plan set {p} does not exist: give the plan_set.json that vcpp trajectory wrote") from None
    except (OSError, ValueError) as exc:
        raise PlanFileError(f"plan set {p} cannot be read ({exc})") from None
    if not isinstance(doc, dict) or doc.get("format") != SET_FORMAT:
        raise PlanFileError(f"{p} is not a VCPP plan set (format must be '{SET_FORMAT}')")
    if doc.get("version") != SET_VERSION:
        raise PlanFileError(f"{p} has plan-set version {doc.get('version')}; this VCPP reads version {SET_VERSION}")
    try:
        trajs = [SetTrajectory(**t) for t in doc["trajectories"]]
    except (KeyError, TypeError) as exc:
        raise PlanFileError(f"{p}: a trajectory entry is incomplete ({exc}): the set was damaged or edited") from None
    if not trajs:
        raise PlanFileError(f"{p} lists no trajectories: nothing to execute")
    outcome = {k: doc.get(k) for k in ("total_ml", "removed_ml", "removed_fraction", "residual_ml",
                                       "meets_residual_15ml", "meets_reduction_70pct", "pieces", "left_out_ml",
                                       "left_out_pieces")}
    pset = PlanSet(trajs, None, outcome, list(doc.get("by_count") or []), int(doc.get("burr_holes") or 1),
                   float(doc.get("seconds") or 0.0), p)
    plans = []
    for t, plan_path in zip(trajs, pset.plan_paths()):
        if not plan_path.exists():
            raise PlanFileError(f"{p}: the plan of a trajectory, {plan_path}, is missing: restore it or plan the set "
                                "again; nothing was executed")
        plans.append(load_plan(plan_path))
    first = plans[0]
    for t, d in zip(trajs, plans):
        a, b = first.inputs("checking the set"), d.inputs("checking the set")
        if (a.input, a.segment, a.label) != (b.input, b.segment, b.label):
            raise PlanFileError(f"{p}: the plans are of different inputs ({a.input} and {b.input}): a set plans one "
                                "clot; nothing was executed")
        if d.robot != first.robot:
            raise PlanFileError(f"{p}: the plans are for different robots ({first.robot.name} and {d.robot.name}): a set "
                                "runs on one robot; nothing was executed")
    return pset, plans
