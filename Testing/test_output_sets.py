"""An output set is written as one: a reader sees all of the old plan's files or all of the new one's,
whatever instant a Ctrl-C arrives at; an earlier plan is replaced only when asked."""

from __future__ import annotations

import csv
import json
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import PHANTOMS

CASE = [str(PHANTOMS / "case7.seg.nrrd"), "--trajectory", str(PHANTOMS / "case7.trajectory.mrk.json")]


def vcpp(*args):
    return [sys.executable, "-m", "vcpp", *map(str, args)]


def set_of(folder):
    """(planner, waypoints in plan.json, rows in waypoints.csv, points in path.mrk.json) of a folder."""
    plan = json.loads((folder / "plan.json").read_text())
    with open(folder / "waypoints.csv") as f:
        rows = len(list(csv.reader(f))) - 1
    curve = json.loads((folder / "path.mrk.json").read_text())
    points = len(curve["markups"][0]["controlPoints"])
    return plan["inputs"]["planner"]["planner"], len(plan["waypoints"]), rows, points


def test_a_folder_of_other_files_is_never_replaced(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    r = subprocess.run(vcpp("plan", *CASE, "--planner", "aspiration", "--out", tmp_path, "--force"),
                       capture_output=True, text=True)
    assert r.returncode == 2 and "not a VCPP output" in r.stderr
    assert [p.name for p in tmp_path.iterdir()] == ["notes.txt"]


def test_interrupted_at_random_instants_all_old_or_all_new(tmp_path):
    out = tmp_path / "out"
    # the earlier plan without its picture (the set is what plan.json, the CSV and the curve say)
    first = subprocess.run(vcpp("plan", *CASE, "--planner", "aspiration", "--no-picture", "--out", out),
                           capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    old = set_of(out)
    # an earlier plan is replaced only with --force: without it, one line and the folder untouched
    before = {p.name: p.stat().st_mtime_ns for p in out.iterdir()}
    again = subprocess.run(vcpp("plan", *CASE, "--planner", "layered", "--out", out), capture_output=True, text=True)
    assert again.returncode == 2 and "--force" in again.stderr and len(again.stderr.strip().splitlines()) == 1
    assert {p.name: p.stat().st_mtime_ns for p in out.iterdir()} == before
    rng = np.random.default_rng(7)
    # a plan of another planner over it, interrupted at instants spread over its whole run (imports,
    # planning, writing), the last one late enough that the run may already be done
    seen = set()
    for delay in sorted(rng.uniform(0.05, 2.0, 2)):
        proc = subprocess.Popen(vcpp("plan", *CASE, "--planner", "layered", "--out", out, "--force"),
                                stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
        time.sleep(delay)
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=120)
        assert proc.returncode in (0, 130), err
        assert "Traceback" not in err and "ImportError" not in err
        if proc.returncode == 130:
            assert err.strip().splitlines()[-1] == "vcpp: interrupted"
        now = set_of(out)
        assert now[1] == now[2] == now[3], "plan.json, waypoints.csv and path.mrk.json of different plans"
        assert now == old or now[0] == "layered"
        seen.add(proc.returncode)
        assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]  # no staging folder left behind
    # and once uninterrupted, the new set whole
    forced = subprocess.run(vcpp("plan", *CASE, "--planner", "layered", "--out", out, "--force"),
                            capture_output=True, text=True)
    assert forced.returncode == 0, forced.stderr
    name, n_plan, n_csv, n_curve = set_of(out)
    assert name == "layered" and n_plan == n_csv == n_curve


def test_the_files_are_written_again_from_plan_json_alone(tmp_path):
    first = subprocess.run(vcpp("plan", *CASE, "--planner", "aspiration", "--no-picture", "--out", tmp_path / "a"),
                           capture_output=True, text=True)
    assert first.returncode == 0, first.stderr
    again = subprocess.run(vcpp("outputs", tmp_path / "a" / "plan.json", "--out", tmp_path / "b"),
                           capture_output=True, text=True)
    assert again.returncode == 0, again.stderr
    # the same plan: waypoints, their CSV rows and the curve's points to the byte
    for name in ("waypoints.csv", "path.mrk.json", "path.vtp"):
        assert (tmp_path / "a" / name).read_bytes() == (tmp_path / "b" / name).read_bytes(), name
    a, b = (json.loads((tmp_path / x / "plan.json").read_text()) for x in ("a", "b"))
    assert a["waypoints"] == b["waypoints"] and a["metrics"] == b["metrics"]
    import nrrd

    for name in ("coverage.seg.nrrd", "coverage_planning_grid.seg.nrrd"):
        assert np.array_equal(nrrd.read(str(tmp_path / "a" / name))[0], nrrd.read(str(tmp_path / "b" / name))[0])
