"""The package's layering: no import cycles, executing a plan loads no planner, numba, scipy or
matplotlib, and a planner is one module plus one registration."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PKG = ROOT / "Logic" / "vcpp"


def _module_name(path: Path) -> str:
    rel = path.relative_to(PKG.parent).with_suffix("")
    parts = list(rel.parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every vcpp module ``path`` imports, at module level, inside functions or for type checkers
    (``TYPE_CHECKING``: a type a module names is a dependency a reader follows), as absolute names."""
    name = _module_name(path)
    package = name if path.name == "__init__.py" else name.rsplit(".", 1)[0]
    out = set()
    tree = ast.parse(path.read_text())
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            if node.level:
                base = package.split(".")
                base = base[: len(base) - (node.level - 1)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            if mod.startswith("vcpp"):
                out.add(mod)
                out.update(f"{mod}.{a.name}" for a in node.names)  # "from . import x" names a module
        elif isinstance(node, ast.Import):
            out.update(a.name for a in node.names if a.name.startswith("vcpp"))
    return out


def test_no_import_cycles_between_modules():
    modules = {_module_name(p): p for p in PKG.rglob("*.py")}
    graph = {m: {i for i in _imports(p) if i in modules and i != m and not m.startswith(i + ".")}
             for m, p in modules.items()}
    # packages' __init__ import nothing heavy; drop edges to a package's own __init__ (Python loads it first anyway)
    state: dict[str, int] = {}

    def visit(m, stack):
        state[m] = 1
        for n in graph[m]:
            if state.get(n) == 1:
                raise AssertionError("import cycle: " + " -> ".join(stack[stack.index(n):] + [n]))
            if n not in state:
                visit(n, stack + [n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])


#: The floors of the package, lowest first: a module imports only from its own package or from
#: packages on lower floors (the data flow of the README, one direction).
FLOORS = [
    {"errors", "defaults"},
    {"__init__", "atomic", "progress", "jit", "measures"},
    {"volume", "robot"},
    {"plan"},
    {"planning", "link"},
    {"outputs", "trajectory", "sim"},
    {"trajectory_set"},  # a procedure re-angles with it
    {"margins", "postop", "study"},
    {"workflows"},
    {"cli"},
    {"__main__"},
]


def _floor(module: str) -> tuple[int, str]:
    top = module.split(".")[1] if "." in module else "__init__"
    for n, floor in enumerate(FLOORS):
        if top in floor:
            return n, top
    raise AssertionError(f"{module} is on no floor: add its package to FLOORS")


def test_no_import_runs_up_or_across_the_floors():
    modules = {_module_name(p): p for p in PKG.rglob("*.py")}
    wrong = []
    for m, p in modules.items():
        fm, pm = _floor(m)
        for i in _imports(p):
            if i not in modules:
                continue
            fi, pi = _floor(i)
            if pi != pm and fi >= fm:
                wrong.append(f"{m} -> {i}")
    assert not wrong, "imports from a floor to one not below it: " + ", ".join(sorted(wrong))


def test_executing_a_plan_loads_no_planner_numba_scipy_or_matplotlib():
    code = ("import sys, vcpp.link.execution, vcpp.link.set_execution, vcpp.plan.document, vcpp.plan.journal; "
            "print(sorted(sys.modules))")
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    loaded = set(eval(r.stdout))  # a printed list of names
    for heavy in ("numba", "scipy", "matplotlib", "vtkmodules", "vcpp.planning.planner", "vcpp.planning.tour",
                  "vcpp.robot.checks", "vcpp.volume.grid", "vcpp.sim", "vcpp.sim.controller"):
        assert heavy not in loaded, heavy


class ReversedLayers:
    """A toy planner for the registry test: the layered order, backwards."""

    name = "reversed"

    def plan_stops(self, ws, cand, params):
        from vcpp.planning.interface import Stops
        from vcpp.planning.layered import LayeredPlanner

        s = LayeredPlanner().plan_stops(ws, cand, params)
        return Stops(s.q[::-1].copy(), s.tips_ras[::-1].copy(), s.voxel[::-1].copy())


def test_a_new_planner_is_one_class_and_one_registration(monkeypatch, tmp_path):
    from vcpp.planning import registry
    from vcpp.plan.document import PlannerParams
    from vcpp.planning.pipeline import plan_prepared, prepare
    from vcpp.plan.document import PlanRequest
    from vcpp.volume.markups import read_trajectory

    monkeypatch.setitem(registry._REGISTRY, "reversed", ("test_architecture", "ReversedLayers", "layered, backwards"))
    assert "reversed" in registry.planner_names()
    e, t = read_trajectory(ROOT / "Resources" / "Phantoms" / "case7.trajectory.mrk.json")
    req = PlanRequest(str(ROOT / "Resources" / "Phantoms" / "case7.seg.nrrd"), tuple(e), tuple(t))
    prep = prepare(req)
    rev = plan_prepared(req, prep, PlannerParams(planner="reversed"))
    lay = plan_prepared(req, prep, PlannerParams(planner="layered"))
    # the same voxels, in the opposite order, with the shared motion assembly (start kind, vias, metrics)
    v_rev, v_lay = rev.plan.voxel[rev.plan.visit_mask], lay.plan.voxel[lay.plan.visit_mask]
    assert np.array_equal(v_rev, v_lay[::-1])
    assert rev.plan.kind[0] == "start" and rev.metrics["visits"] == lay.metrics["visits"]
    ws = prep.workspace
    assert ws.motions_valid(rev.plan.q[:-1], rev.plan.q[1:]).all()
    # and the command line offers it by name, with its summary in the help
    from vcpp.cli import build_parser

    plan_help = " ".join(build_parser()._subparsers._group_actions[0].choices["plan"].format_help().split())
    assert "reversed: layered, backwards" in plan_help
    with pytest.raises(Exception, match="unknown planner 'nope'"):
        plan_prepared(req, prep, PlannerParams(planner="nope"))


def test_plan_document_round_trips_and_rejects_damage(tmp_path):
    from vcpp.errors import PlanFileError
    from vcpp.plan.document import PlanDocument, PlanRequest, load_plan
    from vcpp.robot.kinematics import robot_by_name

    robot = robot_by_name("r19")
    q = np.array([[-60.0, -10.0, 0.1], [-55.0, -10.0, 0.2], [-55.0, -12.0, -0.3]])
    doc = PlanDocument(["start", "via", "visit"], q, robot.fk(q), np.array([[1, 2, 3], [-1, -1, -1], [4, 5, 6]]),
                       request=PlanRequest("x.seg.nrrd", (1, 2, 3), (4, 5, 6), robot=robot), robot=robot,
                       robot_to_ras=np.eye(4), grid_ijk_to_ras=np.eye(4), grid_shape=(10, 11, 12))
    path = doc.write(tmp_path / "plan.json")
    back = load_plan(path)
    assert np.array_equal(back.q, q) and np.array_equal(back.voxel, doc.voxel) and back.request == doc.request
    assert back.plan_id == doc.plan_id and back.robot == robot and back.grid_shape == (10, 11, 12)
    raw = json.loads(path.read_text())
    assert "voxel" not in raw["waypoints"][1]  # a via visits no voxel
    # the hand-formatted waypoint lines are the JSON document the encoder would write
    assert raw == json.loads(json.dumps({**doc.to_dict(), "waypoints": doc.waypoint_dicts()}))
    for damage, message in ((lambda d: d.update(version=2), "version 2"),
                            (lambda d: d["waypoints"][1].update(kind="jump"), "kind 'jump'"),
                            (lambda d: d["waypoints"][2].update(q=[1, "a", 2]), "q"),
                            (lambda d: d["waypoints"][2].update(index=7), "index 7"),
                            (lambda d: d.update(robot_to_ras=[[1, 0], [0, 1]]), "robot_to_ras")):
        bad = json.loads(path.read_text())
        damage(bad)
        (tmp_path / "bad.json").write_text(json.dumps(bad))
        with pytest.raises(PlanFileError, match=message):
            load_plan(tmp_path / "bad.json")
    assert back.swept is None  # a plan without the per-waypoint swept share (older files) reads as before
    # with it: read back, the same document the encoder writes, and damage named
    doc.swept = np.array([0.0, 0.1234567891, 0.25])
    path = doc.write(tmp_path / "swept.json")
    back = load_plan(path)
    assert np.allclose(back.swept, [0.0, 0.123457, 0.25], atol=0, rtol=0)
    raw = json.loads(path.read_text())
    assert raw == json.loads(json.dumps({**doc.to_dict(), "waypoints": doc.waypoint_dicts()}))
    for value in ("a", 1.5, -0.1):
        raw["waypoints"][1]["swept"] = value
        (tmp_path / "bad.json").write_text(json.dumps(raw))
        with pytest.raises(PlanFileError, match="'swept'"):
            load_plan(tmp_path / "bad.json")


def test_journal_reader_survives_a_torn_line_and_refuses_another_plan(tmp_path):
    from vcpp.errors import JournalError
    from vcpp.plan.journal import Journal, read_journal

    j = Journal(tmp_path / "j.jsonl")
    j.write_start("abc", "plan.json", 5, 100.0)
    j.write(event="reached", index=0, t=130.0)
    with j.path.open("a") as f:
        f.write('{"event": "reached", "ind')  # a crash mid-write
    j.write(event="reached", index=1, t=160.0)  # the next record is not swallowed
    rec = read_journal(j.path, "abc")
    assert rec.reached == [0, 1] and rec.last_reached == 1 and rec.duration_min == pytest.approx(1.0)
    with pytest.raises(JournalError, match="another plan"):
        read_journal(j.path, "other")


def test_no_module_of_the_package_is_over_500_lines():
    long = {str(p.relative_to(PKG)): n for p in PKG.rglob("*.py") if (n := len(p.read_text().splitlines())) > 500}
    assert not long, f"split by idea: {long}"
