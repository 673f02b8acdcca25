"""The intraoperative loop, simulated: plan -> execute -> aspirate -> (brain shift) -> new CT ->
compare -> re-plan, round after round.

Each round executes its plan on the simulated controller, a separate process reached over a
real OpenIGTLink socket (``vcpp controller``), with a journal; the aspiration model removes a
ball of the aspiration radius along the executed tip path from the *truth* (the hematoma as it
really is, on the first plan's lattice); the brain-shift model (:func:`brain_shift`, a model to
exercise the loop, not a prediction for a patient) closes part of the cavity; a new CT is written
on another thick oblique grid, optionally by a scanner in another frame with its registration,
with the residual and the cavity as segments; the comparison with the pre-operative
segmentation gives Table I; the re-plan starts from the robot's configuration the journal
records, with the margin kept from brain (residual + the scan's cavity). The loop stops when
the residual is at most ``stop_ml``, a round removes less than ``min_removed_ml``, there is
nothing left to plan, or after ``rounds`` rounds.
"""

from __future__ import annotations

import os
import re
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Optional

import numpy as np

from .. import defaults
from ..atomic import write_json, write_text, write_with
from ..errors import VCPPError
from ..plan.document import PlanRequest

FORMAT = "vcpp-procedure"
VERSION = 1


@dataclass
class Round:
    """One round of the loop (volumes in ml; ``duration_min`` the execution model's estimate)."""

    round: int
    planner: str
    waypoints: int
    executed: int
    removed_ml: float
    residual_ml: float
    measured_residual_ml: float
    reachable_residual_ml: float
    duration_min: float
    wall_s: float
    note: str = ""
    trajectory: int = 1  # which trajectory of the procedure (re-angled through the burr hole when one is done)

    def row(self) -> dict:
        return self.__dict__.copy()


@dataclass
class Procedure:
    rounds: list[Round]
    stop_reason: str
    hematoma_ml: float
    params: dict = field(default_factory=dict)


class ControllerProcess:
    """``vcpp controller`` as a child process on a free loopback port (stopped on exit)."""

    def __init__(self, tube: str, time_scale: float = 0.0, log: Optional[str] = None):
        cmd = [sys.executable, "-m", "vcpp", "controller", "--host", "127.0.0.1", "--port", "0", "--time-scale",
               str(time_scale)]
        from ..robot.kinematics import TUBES

        cmd += ["--tube", tube] if tube in TUBES else ["--radius", tube.lstrip("r")]
        if log:
            cmd += ["--log", log]
        self.proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        line = self.proc.stdout.readline()
        m = re.search(r"listening on [\d.]+:(\d+)", line)
        if not m:
            err = self.proc.stderr.read() if self.proc.poll() is not None else ""
            self.close()
            raise VCPPError(f"the simulated controller did not start ({line.strip() or err.strip()})")
        self.port = int(m.group(1))

    def close(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(5)
            except subprocess.TimeoutExpired:
                self.proc.kill()

    def __enter__(self) -> "ControllerProcess":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def scanner_frame(seed: int) -> np.ndarray:
    """A rigid scanner-to-world transform of a few mm and degrees: the new CT's own frame."""
    rng = np.random.default_rng(seed)
    a = np.deg2rad(rng.uniform(-4, 4, 3))
    cx, sx, cy, sy, cz, sz = np.cos(a[0]), np.sin(a[0]), np.cos(a[1]), np.sin(a[1]), np.cos(a[2]), np.sin(a[2])
    r = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]]) @ np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]]) @ \
        np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    t = np.eye(4)
    t[:3, :3] = r
    t[:3, 3] = rng.uniform(-6, 6, 3)
    return t


def run_procedure(request: PlanRequest, out_dir: str | os.PathLike, rounds: int = 4,
                  stop_ml: float = defaults.RESIDUAL_TARGET_ML, shift: float = 0.0,
                  min_removed_ml: float = 0.5, moved_scanner: bool = False, seed: int = 0,
                  progress: Optional[Callable[[str], None]] = None, trajectories: int = 1,
                  cone_deg: float = 30.0) -> Procedure:
    """Run the simulated loop (see the module docstring) and write its files into ``out_dir``. With
    ``trajectories`` > 1, a trajectory that reaches no more of the residual is followed by the one
    re-angled through the same burr hole (within ``cone_deg``) that reaches the most of it, chosen on
    the new CT, up to that many trajectories in all."""
    from ..link.execution import PlanExecution
    from ..outputs.files import write_outputs
    from ..plan.document import load_plan
    from ..plan.journal import read_journal
    from ..planning.pipeline import plan_prepared, prepare, warm_up
    from .aspiration import aspirate, brain_shift, tip_path_ras, write_scan
    from .comparison import compare, write_comparison
    from .replan import current_q_from_journal, replan

    if rounds < 1:
        raise VCPPError(f"«rounds» must be at least 1, got {rounds}")
    if trajectories < 1:
        raise VCPPError(f"«trajectories» must be at least 1, got {trajectories}")
    if not (np.isfinite(stop_ml) and stop_ml >= 0):
        raise VCPPError(f"«stop_ml» must be a non-negative volume in ml, got {stop_ml}")
    say = progress or (lambda s: None)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    warm_up()
    prep = prepare(request)
    pre = prep.loaded
    truth = pre.clot.with_mask(pre.clot.mask.copy())  # the whole clot as it really is, on the plan's lattice
    cavity = np.zeros(truth.shape, bool)
    tube = request.robot.name or defaults.TUBE
    result = plan_prepared(request, prep)
    history: list[Round] = []
    stop = f"{rounds} rounds done"
    used = 1  # trajectories taken so far
    with ControllerProcess(tube, 0.0, str(out / "controller.log")) as ctl:
        for k in range(1, rounds + 1):
            rdir = out / f"round{k}"
            files = write_outputs(result, rdir, picture=False)
            doc = load_plan(files["plan"])
            first_doc = doc if k == 1 else first_doc  # the plan on the pre-op scan: its lattice holds the clot
            say(f"round {k}: executing {len(doc)} waypoints on the simulated controller (port {ctl.port})")
            t0 = time.perf_counter()
            journal = rdir / "journal.jsonl"
            report = PlanExecution(files["plan"], port=ctl.port, journal=journal).run()
            wall = time.perf_counter() - t0
            last = read_journal(journal, doc.plan_id).last_reached
            if report.outcome != "done":
                stop = f"round {k}: the execution ended '{report.outcome}' ({report.message})"
            before = truth.volume_ml
            if last >= 0:
                cleared = aspirate(truth, tip_path_ras(doc, last), request.aspiration_radius_mm)
                cavity |= truth.mask & ~cleared.mask
                truth = cleared
            res_mask, cav_mask = brain_shift(truth, [truth.mask, cavity], cavity, shift)
            truth, cavity = truth.with_mask(res_mask), cav_mask & ~res_mask
            removed = before - truth.volume_ml
            t_frame = scanner_frame(seed + k) if moved_scanner else None
            post = rdir / "post_op.seg.nrrd"
            write_scan(post, truth, "Hematoma", extra=[("Cavity", cavity)], scanner_to_world=t_frame)
            if t_frame is not None:
                write_text(rdir / "post_to_pre.txt", "\n".join(" ".join(f"{v:.9f}" for v in row) for row in t_frame) + "\n")
            # the first plan is on the pre-op grid (planned coverage in the report); re-plans are on the residual's
            cmp = compare(pre, post, doc if k == 1 else None, post_to_pre_ras=t_frame, post_segment="Hematoma",
                          journal=journal if k == 1 else None)
            write_comparison(cmp, rdir)
            measured = cmp.report()["residual_ml"]
            q_now = current_q_from_journal(journal, doc)
            rr = replan(doc, post, q_now, segment="Hematoma", post_to_pre_ras=t_frame, cavity_segment="Cavity",
                        survey_tubes=False)
            reach_ml = 0.0 if rr.result is None else float(rr.result.metrics["removed_ml"])
            history.append(Round(k, result.plan.params.planner, len(doc), last + 1, removed, truth.volume_ml, measured,
                                 reach_ml, float(doc.metrics.get("est_time_min", 0.0)), wall, rr.message, used))
            say(f"round {k}: removed {removed:.2f} ml, residual {truth.volume_ml:.2f} ml; {rr.message}")
            if report.outcome != "done":
                break
            if truth.volume_ml <= stop_ml:
                stop = f"the residual ({truth.volume_ml:.2f} ml) is at most {stop_ml:g} ml"
                break
            exhausted = None
            if rr.status != "planned":
                exhausted = rr.message
            elif len(rr.result.plan) == 0 or rr.result.metrics["visits"] == 0:
                exhausted = "the trajectory reaches no more of the residual inside the margin (what it can reach is done)"
            elif removed < min_removed_ml and k > 1:
                exhausted = f"round {k} removed only {removed:.2f} ml (less than {min_removed_ml:g} ml)"
            if exhausted is None:
                result = rr.result
                continue
            # on the first plan's lattice (a re-plan's own input is a post-op scan: no original there)
            nxt = _next_trajectory(request, first_doc, post, t_frame, cone_deg) if used < trajectories else None
            if nxt is None:
                stop = exhausted if used >= trajectories else f"{exhausted}; no other trajectory through the burr hole adds enough"
                break
            result, used = nxt, used + 1
            say(f"round {k}: {exhausted}; the next round re-angles through the burr hole (trajectory {used})")
    proc = Procedure(history, stop, pre.clot.volume_ml,
                     {"rounds": rounds, "stop_ml": stop_ml, "shift": shift, "min_removed_ml": min_removed_ml,
                      "moved_scanner": moved_scanner, "seed": seed, "request": request.to_dict()})
    write_procedure(proc, out)
    return proc


def _next_trajectory(request: PlanRequest, doc, post, post_to_pre, cone_deg: float):
    """The plan of the trajectory re-angled through the burr hole that reaches the most of the residual
    the new CT shows (its cavity is not brain: the margin is not kept from it), or None."""
    from dataclasses import replace as _replace

    from ..errors import NothingLeftError
    from ..planning.pipeline import plan_prepared, prepare
    from ..trajectory_set import choose_trajectories
    from ..volume.io import LoadedVolume
    from .replan import residual_on_plan_lattice

    residual, original = residual_on_plan_lattice(doc, post, "Hematoma", None, post_to_pre)
    if original is None:
        return None
    grid = residual.grid
    cavity = original.mask & ~grid.mask
    not_brain = grid.with_mask(grid.mask | cavity)
    req = _replace(request, component="all")
    try:
        chosen, ctx = choose_trajectories(req, not_brain, 1, 1, cone_deg, gone=cavity)
    except VCPPError:
        return None
    c = chosen[0]
    req = _replace(req, entry_ras=tuple(map(float, c.entry_ras)), target_ras=tuple(map(float, c.target_ras)))
    here = LoadedVolume(grid, residual.source_volume_ml, dict(residual.source), [], None)
    try:
        prep = prepare(req, hematoma=here, body_grid=not_brain, not_brain=not_brain, obstacles=ctx["obstacles"])
    except NothingLeftError:
        return None
    res = plan_prepared(req, prep)
    return res if len(res.plan) else None


def rounds_csv(proc: Procedure) -> str:
    cols = list(Round.__dataclass_fields__)
    lines = [",".join(cols)]
    for r in proc.rounds:
        lines.append(",".join(f"{v:.4f}" if isinstance(v, float) else f'"{v}"' if isinstance(v, str) else str(v)
                              for v in (getattr(r, c) for c in cols)))
    return "\n".join(lines) + "\n"


def plot_procedure(path: str | os.PathLike, proc: Procedure, stop_ml: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = [0] + [r.round for r in proc.rounds]
    fig, ax = plt.subplots(figsize=(6.4, 4.2), dpi=100, layout="constrained")
    ax.plot(x, [proc.hematoma_ml] + [r.residual_ml for r in proc.rounds], "o-", color="#b03a2e",
            label="residual (simulated truth)")
    ax.plot(x[1:], [r.measured_residual_ml for r in proc.rounds], "s--", color="#e6a23c",
            label="residual measured on the new CT")
    ax.bar(x[1:], [r.removed_ml for r in proc.rounds], color="#1f4e79", alpha=0.35, label="removed in the round")
    ax.axhline(stop_ml, color="k", ls=":", lw=0.8, label=f"stop at {stop_ml:g} ml")
    ax.set_xlabel("round (0: before surgery)")
    ax.set_ylabel("volume (ml)")
    ax.set_xticks(x)
    ax.legend(fontsize=8)
    shift = proc.params.get("shift", 0.0)
    ax.set_title(f"Residual hematoma round by round (brain-shift model {shift:g})", fontsize=10)
    write_with(path, lambda tmp: fig.savefig(tmp, format="png"), suffix=".png")
    plt.close(fig)


def write_procedure(proc: Procedure, out: Path) -> None:
    write_text(out / "rounds.csv", rounds_csv(proc))
    write_json(out / "procedure.json", {"format": FORMAT, "version": VERSION, "parameters": proc.params,
                                        "hematoma_ml": proc.hematoma_ml, "stop_reason": proc.stop_reason,
                                        "rounds": [r.row() for r in proc.rounds]})
    plot_procedure(out / "residual.png", proc, proc.params.get("stop_ml", defaults.RESIDUAL_TARGET_ML))
