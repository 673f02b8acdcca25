"""The option groups commands share, and the one builder of a :class:`PlanRequest` from them.

Every command that plans (or scores trajectories) takes the same groups, so an option means the same
everywhere and is honoured or refused everywhere: the hematoma input (:func:`add_input`), the robot
and its trajectory (:func:`add_robot`), the suction (:func:`add_suction`), the planner's parameters
(:func:`add_planner`) and the output folder (:func:`add_output`). :func:`request_from_args` reads
them all; it is the only place a command-line request is made.
"""

from __future__ import annotations

import argparse
from typing import Optional

import numpy as np

from .. import defaults
from ..errors import VCPPError
from ..planning.registry import check_planner_name, planner_names, planner_summary

EXIT_CODES = """exit codes:
  0    done
  1    some runs of a batch failed (see their rows)
  2    bad input or an impossible request: the message says what to change; nothing was written
  3    execute: the robot refused or the link failed (the robot is halted; see the message)
  130  interrupted (Ctrl-C): nothing half-written; an executing robot was sent STOP (or EMERGENCY with --emergency)
"""


class HelpFormatter(argparse.RawDescriptionHelpFormatter):
    """Adds "(default: X)" to every option that has a default worth saying."""

    def _get_help_string(self, action):
        text = action.help or ""
        d = action.default
        if "%(default)" in text or d is None or d is False or d == [] or d is argparse.SUPPRESS or not action.option_strings:
            return text
        shown = " ".join(map(str, d)) if isinstance(d, (list, tuple)) else d
        return f"{text} (default: {shown})"


def triple(text: str) -> tuple[float, float, float]:
    """``R,A,S`` (mm) as three finite floats."""
    try:
        vals = tuple(float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected R,A,S in mm (three numbers), got {text!r}") from None
    if len(vals) != 3 or not all(np.isfinite(vals)):
        raise argparse.ArgumentTypeError(f"expected R,A,S in mm (three finite numbers), got {text!r}")
    return vals  # type: ignore[return-value]


def triple_or_auto(text: str):
    return "auto" if text == "auto" else triple(text)


def add_input(p: argparse.ArgumentParser) -> None:
    """The hematoma: file, segment or label, piece, voxel size, margin."""
    p.add_argument("input", help="hematoma: .seg.nrrd, .nrrd/.nhdr labelmap, .nii/.nii.gz, or .stl/.ply/.obj/.vtk/.vtp")
    p.add_argument("--segment", help="segment name or ID (Slicer .seg.nrrd)")
    p.add_argument("--label", type=int, help="label value (labelmaps)")
    p.add_argument("--component", default="largest", help="disconnected pieces: largest, all, or a piece number "
                   "(the piece planned; outcome figures always count every piece)")
    p.add_argument("--voxel-size", type=float, default=defaults.VOXEL_SIZE_MM, help="isotropic voxel size in mm (the paper's 1)")
    p.add_argument("--margin", type=float, default=defaults.MARGIN_MM, help="safety margin from the wall in mm (the paper's 5)")
    p.add_argument("--margin-method", choices=["distance", "centroid"], default=defaults.MARGIN_METHOD,
                   help="distance-transform erosion, or the paper's centroid shrink, Eq. (1)")


def add_robot(p: argparse.ArgumentParser, target_auto: bool = False) -> None:
    """The robot, its trajectory, and what it must stay in or away from."""
    p.add_argument("--entry", type=triple, help="entry point on the skull, R,A,S mm")
    if target_auto:
        p.add_argument("--target", type=triple_or_auto, default="auto",
                       help="target point R,A,S mm, or 'auto': the point deepest inside the hematoma")
    else:
        p.add_argument("--target", type=triple, help="a target point along the trajectory, R,A,S mm")
    p.add_argument("--trajectory", help="a Slicer markups line (.mrk.json): entry, target (instead of --entry/--target)")
    p.add_argument("--radius", type=float, help="curved tube radius in mm (Lc = r*pi, Ls1 = Ls2 = 160)")
    p.add_argument("--tube", help=f"a named tube: paper-physical, r17, r19, r21, r23 (default: {defaults.TUBE})")
    p.add_argument("--standoff", type=float, default=0.0, help="front plate to entry point distance in mm")
    p.add_argument("--body", choices=["hematoma", "shrunk"], default="hematoma",
                   help="volume the tube body must stay in (tips are always in the shrunk one)")
    p.add_argument("--avoid", action="append", default=[], help="segment of the same file to avoid (repeatable)")
    p.add_argument("--avoid-file", action="append", default=[], help="a labelmap file of a structure to avoid (repeatable)")
    p.add_argument("--clearance", type=float, default=defaults.CLEARANCE_MM, help="clearance from avoided structures in mm")


def add_suction(p: argparse.ArgumentParser) -> None:
    p.add_argument("--aspiration-radius", type=float, default=defaults.ASPIRATION_RADIUS_MM,
                   help="radius (mm) the suction clears around the tip path")


def add_planner(p: argparse.ArgumentParser) -> None:
    """The planner's parameters (the paper's defaults)."""
    p.add_argument("--weights", type=float, nargs=3, default=list(defaults.WEIGHTS), metavar=("W1", "W2", "W3"),
                   help="cost weights of beta1, beta2, alpha, Eq. (10)")
    p.add_argument("--shells", type=int, default=defaults.SHELLS, help="number of spherical shells N of VCPP")
    p.add_argument("--jump", type=float, default=defaults.JUMP_MM,
                   help="tip jump (mm) above which a move goes through sheathed vias")
    p.add_argument("--seed", type=int, default=defaults.SEED, help="seed of the random tie-breaking")
    p.add_argument("--start", type=triple, help="start tip point R,A,S mm (default: the voxel nearest the centroid)")
    p.add_argument("--final", type=triple, help="final tip point R,A,S mm (optional)")


def add_output(p: argparse.ArgumentParser, what: str = "plan") -> None:
    p.add_argument("--out", required=True, help="output folder (created if needed)")
    p.add_argument("--force", action="store_true", help=f"replace an earlier {what}'s output folder at --out")


def add_plan_request(p: argparse.ArgumentParser, target_auto: bool = False) -> None:
    """Every group a planning command takes (input, robot, suction, planner)."""
    add_input(p)
    add_robot(p, target_auto)
    add_suction(p)
    add_planner(p)


def robot_of(args):
    from ..robot.kinematics import resolve_robot

    return resolve_robot(args.tube, args.radius)


def trajectory_of(args, required: bool = True) -> Optional[tuple[tuple, tuple]]:
    """(entry, target) RAS mm from ``--trajectory`` or ``--entry``/``--target``."""
    from ..volume.markups import read_trajectory

    if args.trajectory:
        if args.entry or (args.target and args.target != "auto"):
            raise VCPPError("give either --trajectory or --entry/--target, not both")
        e, t = read_trajectory(args.trajectory)
        return tuple(e), tuple(t)
    if args.entry is None or args.target is None or args.target == "auto":
        if required:
            raise VCPPError("the trajectory is missing: give --entry R,A,S and --target R,A,S, or --trajectory FILE.mrk.json")
        return None
    return args.entry, args.target


def request_from_args(args, planner: str = defaults.PLANNER, entry=None, target=None, robot=None):
    """The :class:`PlanRequest` of a command's shared option groups: the only place the command line
    makes one. ``entry``/``target`` (RAS mm) and ``robot`` override the trajectory and tube options
    where the command chose them itself (the trajectory search); a command without the planner group
    plans with the paper's parameters."""
    from ..plan.document import PlannerParams, PlanRequest

    if entry is None or target is None:
        entry, target = trajectory_of(args)
    check_planner_name(planner)
    if hasattr(args, "weights"):
        params = PlannerParams(planner=planner, weights=tuple(args.weights), shells=args.shells, jump_mm=args.jump,
                               seed=args.seed, start_ras=args.start, final_ras=args.final)
    else:
        params = PlannerParams(planner=planner)
    return PlanRequest(
        input=args.input, entry_ras=tuple(entry), target_ras=tuple(target), robot=robot or robot_of(args),
        segment=args.segment, label=args.label, component=args.component, voxel_size=args.voxel_size,
        margin_mm=args.margin, margin_method=args.margin_method, body=args.body, standoff=args.standoff,
        avoid=list(args.avoid), avoid_files=list(args.avoid_file), clearance_mm=args.clearance,
        aspiration_radius_mm=args.aspiration_radius, params=params,
    )


def planners_arg(text: str) -> list[str]:
    """``both`` (vcpp and layered), ``all``, or a comma-separated list of registered planners."""
    if text == "both":
        return ["vcpp", "layered"]
    if text == "all":
        return list(planner_names())
    names = [n.strip() for n in text.split(",") if n.strip()]
    if not names:
        raise VCPPError(f"name at least one planner: {', '.join(planner_names())}")
    return [check_planner_name(n) for n in names]


def planner_help() -> str:
    return "; ".join(f"{n}: {planner_summary(n)}" for n in planner_names())
