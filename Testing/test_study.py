"""Batch studies (resumable, local or Dask) and tube selection."""

from __future__ import annotations

import csv
import json
import shutil
import signal
import subprocess
import sys
import time

import numpy as np
import pytest

from conftest import PHANTOMS
from vcpp.planning.pipeline import PlanRequest, run_plan
from vcpp.plan.document import PlannerParams
from vcpp.study import read_rows, run_study, select_tube, tube_robot

TIMING = {"planning_time_s"}


@pytest.fixture(scope="module")
def cases(tmp_path_factory):
    d = tmp_path_factory.mktemp("cases")
    for n in (6, 7):
        shutil.copy(PHANTOMS / f"case{n}.seg.nrrd", d / f"case{n}.seg.nrrd")
    return d


@pytest.fixture(scope="module")
def study(cases, tmp_path_factory):
    out = tmp_path_factory.mktemp("study")
    rows = run_study(sorted(cases.iterdir()), out, entries=2, tubes=["r17", "r21"], workers=2, progress=lambda _: None)
    return out, rows


def test_one_row_per_run_equal_to_single_plans(study, cases):
    out, rows = study
    assert len(rows) == 2 * 2 * 2 * 2
    assert len({r["run"] for r in rows}) == len(rows)
    on_disk = read_rows(out / "runs.csv")
    assert len(on_disk) == len(rows)
    assert all(r["status"] == "ok" for r in rows), [r["reason"] for r in rows]
    # one run of each planner with each tube, the cases taken in turn, planned again alone
    by_kind = {}
    for r in sorted(rows, key=lambda r: (r["case"], r["run"])):
        by_kind.setdefault((r["planner"], r["tube"]), []).append(r)
    sample = [runs[i % len(runs)] for i, runs in enumerate(by_kind.values())]
    assert {r["case"] for r in sample} == {"case6", "case7"} and len(sample) == 4
    for r in sample:
        req = PlanRequest(str(cases / f"{r['case']}.seg.nrrd"), (float(r["entry_r"]), float(r["entry_a"]), float(r["entry_s"])),
                          (float(r["target_r"]), float(r["target_a"]), float(r["target_s"])), robot=tube_robot(r["tube"]),
                          params=PlannerParams(planner=r["planner"], seed=int(r["seed"])))
        m = run_plan(req).metrics
        for k in ("coverage", "reachable_fraction", "dist_q", "dist_r3"):
            assert float(r[k]) == pytest.approx(m[k], rel=1e-12), (r["run"], k)
        assert int(r["waypoints"]) == m["waypoints"]


def test_a_row_equals_the_vcpp_plan_command(study, cases, tmp_path):
    out, rows = study
    r = min((x for x in rows if x["planner"] == "vcpp"), key=lambda x: int(x["waypoints"]))  # the quickest to plan again
    cmd = [sys.executable, "-m", "vcpp", "plan", str(cases / f"{r['case']}.seg.nrrd"),
           f"--entry={r['entry_r']},{r['entry_a']},{r['entry_s']}", f"--target={r['target_r']},{r['target_a']},{r['target_s']}",
           "--radius", r["tube"].lstrip("r"), "--seed", r["seed"], "--no-picture", "--out", str(tmp_path)]
    p = subprocess.run(cmd, capture_output=True, text=True)
    assert p.returncode == 0, p.stderr
    m = json.loads((tmp_path / "plan.json").read_text())["metrics"]
    assert m["dist_q"] == pytest.approx(float(r["dist_q"]), rel=1e-12)
    assert m["coverage"] == pytest.approx(float(r["coverage"]), rel=1e-12)


def test_figures_and_report(study):
    import matplotlib.image as mpimg

    out, rows = study
    for name in ("coverage_per_tube.png", "dist_q_per_case.png", "dist_r3_per_case.png", "planning_time.png"):
        img = mpimg.imread(out / name)
        assert img.shape[0] > 200 and img.shape[1] > 200
        assert img[..., :3].std() > 0.05  # not a blank canvas
    report = (out / "report.md").read_text()
    assert "coverage_per_tube.png" in report and "VCPP / layer-by-layer distQ" in report
    assert "paired runs" in report
    summary = list(csv.reader(open(out / "summary.csv")))
    assert summary[0] == ["table", "case", "tube", "planner", "mean", "sd", "n"]
    cov = [row for row in summary if row[0] == "coverage"]
    vals = [float(r["coverage"]) for r in rows if r["tube"] == "r17" and r["planner"] == "vcpp"]
    assert float(next(c for c in cov if c[2] == "r17")[4]) == pytest.approx(np.mean(vals))


def test_killed_study_resumes_without_recomputing(cases, tmp_path):
    out = tmp_path / "s"
    cmd = [sys.executable, "-m", "vcpp", "study", str(cases), "--entries", "1", "--radii", "17,21", "--workers", "1",
           "--out", str(out)]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline:
        if (out / "runs.csv").exists() and len(read_rows(out / "runs.csv")) >= 3:
            break
        time.sleep(0.05)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    before = {r["run"]: r for r in read_rows(out / "runs.csv")}
    assert 3 <= len(before) < 8
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    after = {x["run"]: x for x in read_rows(out / "runs.csv")}
    assert len(after) == 8  # 2 cases x 1 entry x 2 tubes x 2 planners
    for k, row in before.items():
        assert after[k] == row  # same line, timing included: not recomputed


def test_dask_local_cluster_gives_identical_rows(study, cases, tmp_path):
    distributed = pytest.importorskip("distributed")
    out, rows = study
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None) as cluster:
        dask_rows = run_study(sorted(cases.iterdir()), tmp_path, entries=2, tubes=["r17", "r21"],
                              scheduler=cluster.scheduler_address, progress=lambda _: None)
    strip = lambda rs: [{k: v for k, v in r.items() if k not in TIMING} for r in rs]  # noqa: E731
    assert strip(dask_rows) == strip(rows)


def test_failed_runs_are_recorded_and_the_study_goes_on(cases, tmp_path, monkeypatch):
    import vcpp.study as study_mod

    real = study_mod._loaded

    def flaky(path, voxel_size):
        if "case6" in path:
            raise OSError("disk went away")
        return real(path, voxel_size)

    monkeypatch.setattr(study_mod, "_loaded", flaky)
    rows = run_study(sorted(cases.iterdir()), tmp_path / "o", entries=1, tubes=["r17"], planners=["vcpp"], workers=1,
                     progress=lambda _: None)
    by_case = {r["case"]: r for r in rows}
    assert by_case["case6"]["status"] == "failed" and "disk went away" in by_case["case6"]["reason"]
    assert by_case["case7"]["status"] == "ok"
    assert "1 failed" in (tmp_path / "o" / "report.md").read_text()


def test_tube_selection_recommends_the_least_whole_clot_residual_then_shortest_path():
    from vcpp.volume.markups import read_trajectory

    e, t = read_trajectory(PHANTOMS / "case7.trajectory.mrk.json")
    req = PlanRequest(str(PHANTOMS / "case7.seg.nrrd"), tuple(e), tuple(t))
    rows, best = select_tube(req, ["r17", "r19", "r23"])
    assert [r["tube"] for r in rows] == ["r17", "r19", "r23"]
    least = min(r["residual_ml"] for r in rows)
    tied = [r for r in rows if abs(r["residual_ml"] - least) < 1e-6]
    assert best["residual_ml"] == least and best["dist_r3"] == min(r["dist_r3"] for r in tied)


def test_study_progress_in_a_log_is_lines_and_counts_say_what_they_count(tmp_path):
    one = tmp_path / "one"
    one.mkdir()
    shutil.copy(PHANTOMS / "case7.seg.nrrd", one)
    r = subprocess.run([sys.executable, "-m", "vcpp", "study", str(one), "--entries", "2", "--radii", "17",
                        "--planners", "layered,vcpp", "--workers", "1", "--out", str(tmp_path / "out")],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert "\r" not in r.stderr and "\r" not in r.stdout  # stderr is a pipe here: lines, not a redrawn bar
    assert "4 plans" in r.stdout and "(2 layered plans)" in r.stdout  # the per-tube mean is of the first planner


def test_a_folder_holding_another_study_is_refused(cases, tmp_path):
    from vcpp import VCPPError

    run_study(sorted(cases.iterdir())[:1], tmp_path, entries=1, tubes=["r17"], planners=["vcpp"], workers=1,
              progress=lambda _: None)
    with pytest.raises(VCPPError, match="other parameters"):
        run_study(sorted(cases.iterdir())[:1], tmp_path, entries=2, tubes=["r17"], planners=["vcpp"], workers=1,
                  progress=lambda _: None)
