"""Every command that plans builds its request from the same option groups: each shared option is
honoured by every one of them (the request it makes carries it) or refused with one line."""

from __future__ import annotations

import pytest
from pathlib import Path

from conftest import PHANTOMS

CASE = str(PHANTOMS / "case7.seg.nrrd")
TRAJ = ["--trajectory", str(PHANTOMS / "case7.trajectory.mrk.json")]


def commands(tmp):
    """Each planning command with what it needs besides the shared options."""
    return {
        "info": ["info", CASE, *TRAJ],
        "plan": ["plan", CASE, *TRAJ, "--out", str(tmp / "plan")],
        "compare-planners": ["compare-planners", CASE, *TRAJ, "--out", str(tmp / "cp")],
        "tubes": ["tubes", CASE, *TRAJ, "--radii", "17"],
        "margins": ["margins", CASE, *TRAJ, "--out", str(tmp / "margins")],
        "trajectory": ["trajectory", CASE, *TRAJ, "--candidates", "2", "--plans", "0", "--out", str(tmp / "traj")],
        "procedure": ["procedure", CASE, *TRAJ, "--rounds", "1", "--out", str(tmp / "proc")],
    }


#: option -> (value args, how the request shows it)
SHARED = {
    "--segment": (["Hematoma"], lambda r: r.segment == "Hematoma"),
    "--component": (["all"], lambda r: r.component == "all"),
    "--voxel-size": (["1.5"], lambda r: r.voxel_size == 1.5),
    "--margin": (["3"], lambda r: r.margin_mm == 3.0),
    "--margin-method": (["centroid"], lambda r: r.margin_method == "centroid"),
    "--tube": (["r21"], lambda r: r.robot.name == "r21"),
    "--standoff": (["2"], lambda r: r.standoff == 2.0),
    "--body": (["shrunk"], lambda r: r.body == "shrunk"),
    "--avoid": (["Vessel"], lambda r: r.avoid == ["Vessel"]),
    "--avoid-file": (["vessel.nrrd"], lambda r: r.avoid_files == ["vessel.nrrd"]),
    "--clearance": (["2.5"], lambda r: r.clearance_mm == 2.5),
    "--aspiration-radius": (["3"], lambda r: r.aspiration_radius_mm == 3.0),
    "--weights": (["0.5", "0.25", "0.25"], lambda r: r.params.weights == (0.5, 0.25, 0.25)),
    "--shells": (["5"], lambda r: r.params.shells == 5),
    "--jump": (["12"], lambda r: r.params.jump_mm == 12.0),
    "--seed": (["7"], lambda r: r.params.seed == 7),
}


PLANNER_ONLY = {"--weights", "--shells", "--jump", "--seed"}


class _Made(Exception):
    """Raised by the patched request: the command has built it, nothing more needs to run."""


@pytest.mark.parametrize("command", ["info", "plan", "compare-planners", "tubes", "margins", "trajectory", "procedure"])
def test_every_shared_option_reaches_the_request(command, tmp_path, monkeypatch):
    from vcpp.cli import main
    from vcpp.plan import document

    made = []
    original = document.PlanRequest.__post_init__

    def record(self):
        original(self)
        made.append(self)
        raise _Made

    monkeypatch.setattr(document.PlanRequest, "__post_init__", record)
    base = commands(tmp_path)[command]
    for option, (values, shows) in SHARED.items():
        made.clear()
        if command == "info" and option in PLANNER_ONLY:  # info plans nothing: refused, not ignored
            with pytest.raises(SystemExit) as exit_:
                main(base + [option, *values])
            assert exit_.value.code == 2
            continue
        with pytest.raises(_Made):
            main(base + [option, *values])
        assert shows(made[0]), f"vcpp {command} {option} {' '.join(values)}: not in the request it made"


@pytest.mark.parametrize("command", ["info", "tubes", "margins", "trajectory", "procedure", "plan"])
def test_a_structure_to_avoid_that_is_not_there_is_refused_by_every_command(command, tmp_path, capsys):
    from vcpp.cli import main

    code = main(commands(tmp_path)[command] + ["--avoid", "NoSuchSegment"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and "'NoSuchSegment' not found" in err[0]


def test_library_errors_name_parameters_and_the_command_line_names_its_options():
    """A Slicer user reads the library's messages: they name the parameter in words; the command line
    shows the same message with its option."""
    import ast
    import re

    from vcpp.cli import option_of
    from vcpp.errors import VCPPError
    from vcpp.robot.kinematics import resolve_robot

    try:
        resolve_robot(None, -3)
    except VCPPError as exc:
        assert "the tube radius must be a positive number" in str(exc) and "--" not in str(exc)
        assert exc.text(option_of).startswith("--radius must be a positive number")
    # no message raised in the library (outside the command line) names an option, but in a command to run
    root = Path(__file__).resolve().parents[1] / "Logic" / "vcpp"
    flag = re.compile(r"(?<![\w`'])--[a-z]")
    for path in root.rglob("*.py"):
        if "cli" in path.parts:
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Raise) and node.exc is not None:
                text = " ".join(c.value for c in ast.walk(node.exc) if isinstance(c, ast.Constant) and isinstance(c.value, str))
                for m in flag.finditer(text):
                    before = text[:m.start()]
                    assert "vcpp " in before[-40:], f"{path.name}: a library message names an option: {text[:120]}"
