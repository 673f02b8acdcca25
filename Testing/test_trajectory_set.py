"""Plans of several trajectories: chosen for what each adds, planned on what the earlier ones leave,
executed one after the other with a journal each; closed forms on two balls that one trajectory
cannot both reach."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from test_whole_clot import two_spheres  # noqa: F401  (the fixture)

#: one worker runs them all: their module fixture plans once
pytestmark = pytest.mark.xdist_group("trajectory_set")



def _traj(entry, target):
    return ["--entry=" + ",".join(map(str, entry)), "--target=" + ",".join(map(str, target))]


@pytest.fixture(scope="module")
def two_ball_set(two_spheres, tmp_path_factory):  # noqa: F811
    path, entry, target, near_ras, far_ras = two_spheres
    out = tmp_path_factory.mktemp("set") / "set"
    r = subprocess.run([sys.executable, "-m", "vcpp", "trajectory", str(path), *_traj(entry, target), "--margin", "2",
                        "--trajectories", "2", "--cone", "35", "--candidates", "30", "--out", str(out)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    return path, entry, out, json.loads((out / "plan_set.json").read_text()), near_ras, far_ras, r.stdout


def test_a_second_pass_through_the_same_burr_hole_takes_the_ball_the_first_cannot_reach(two_ball_set):
    path, entry, out, s, near_ras, far_ras, stdout = two_ball_set
    total = (len(near_ras) + len(far_ras)) / 1000
    assert s["format"] == "vcpp-plan-set" and s["total_ml"] == pytest.approx(total)
    t1, t2 = s["trajectories"]
    # both through the one burr hole: re-angled, the entry point unchanged
    assert t1["burr_hole"] == t2["burr_hole"] == 1 and np.allclose(t1["entry_ras"], entry) and np.allclose(t2["entry_ras"], entry)
    one, two = s["by_count"]
    # with one trajectory the far ball is left whole; the second takes a real share of it (what a 17 mm
    # tube reaches of a 10 mm ball through a 2 mm margin: a part, not all)
    far_ml = len(far_ras) / 1000
    assert one["residual_ml"] >= far_ml - 1e-9
    assert two["residual_ml"] < one["residual_ml"] - 0.2 * far_ml
    far_piece = next(p for p in s["pieces"] if p["ml"] == pytest.approx(far_ml))
    assert far_piece["planned"] and far_piece["residual_ml"] < 0.8 * far_ml
    assert two["residual_ml"] == pytest.approx(s["residual_ml"])
    # what each adds sums to the removal of the whole clot; the residual is the sum over the pieces
    assert t1["added_removed_ml"] + t2["added_removed_ml"] == pytest.approx(s["removed_ml"])
    assert s["residual_ml"] == pytest.approx(total - s["removed_ml"])
    assert sum(p["residual_ml"] for p in s["pieces"]) == pytest.approx(s["residual_ml"])
    # every member is an ordinary plan, and lines and a picture come with the set
    from vcpp.plan.document import load_plan

    for k in (1, 2):
        doc = load_plan(out / f"trajectory_{k}" / "plan.json")
        assert len(doc) > 0
    # the set's figures are the plans' own: the first trajectory removes what its plan says (suction-on
    # moves only)
    first = json.loads((out / "trajectory_1" / "plan.json").read_text())["metrics"]
    assert one["removed_ml"] == pytest.approx(first["removed_ml"], abs=1e-9)
    for k in (1, 2):
        assert (out / f"trajectory_{k}.mrk.json").exists()
    assert (out / "plan_set.png").stat().st_size > 10_000
    assert "with  residual ml" in stdout and "burr hole" in stdout


def test_a_set_runs_in_order_and_resumes_with_each_waypoint_once(two_ball_set, controller):
    path, entry, out, s, *_ = two_ball_set
    ctl = controller("--time-scale", "0")
    cmd = [sys.executable, "-m", "vcpp", "execute", str(out / "plan_set.json"), "--port", str(ctl.port), "--quiet"]
    r = subprocess.run(cmd + ["--yes"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    assert "re-angle it through burr hole 1" in r.stdout and "the set is done: 2 trajectories" in r.stdout
    from vcpp.plan.document import load_plan
    from vcpp.plan.journal import read_journal

    sizes = [len(load_plan(out / f"trajectory_{k}" / "plan.json")) for k in (1, 2)]
    assert len(ctl.events("reached")) == sum(sizes)
    for k, n in zip((1, 2), sizes):
        assert read_journal(out / f"journal_{k}.jsonl").reached == list(range(n))
    r = subprocess.run(cmd + ["--yes", "--resume"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 0 and r.stdout.count(": already finished:") == 2
    assert len(ctl.events("reached")) == sum(sizes)  # nothing sent again
    # without --yes the run waits for the operator; end of input stops it before the second trajectory
    for k in (1, 2):
        (out / f"journal_{k}.jsonl").unlink()
    ctl2 = controller("--time-scale", "0")
    r = subprocess.run([*cmd[:-3], "--port", str(ctl2.port), "--quiet"], capture_output=True, text=True, timeout=60,
                       stdin=subprocess.DEVNULL)
    assert r.returncode == 130 and "stopped before trajectory 2" in r.stdout
    assert len(ctl2.events("reached")) == sizes[0]


@pytest.mark.parametrize("args,fragment", [
    (["--trajectories", "0"], "--trajectories must be at least 1"),
    (["--trajectories", "2", "--burr-holes", "0"], "--burr-holes must be at least 1"),
])
def test_bad_counts_are_one_line_and_write_nothing(two_spheres, tmp_path, args, fragment):  # noqa: F811
    path, entry, target, *_ = two_spheres
    r = subprocess.run([sys.executable, "-m", "vcpp", "trajectory", str(path), *_traj(entry, target), *args,
                        "--out", str(tmp_path / "out")], capture_output=True, text=True)
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and fragment in r.stderr
    assert not (tmp_path / "out").exists()


def test_a_set_with_a_missing_or_foreign_plan_is_refused_before_any_move(two_ball_set, tmp_path, controller):
    import shutil

    path, entry, out, s, *_ = two_ball_set
    ctl = controller("--time-scale", "0")
    broken = tmp_path / "broken"
    shutil.copytree(out, broken, ignore=shutil.ignore_patterns("journal_*"))
    shutil.rmtree(broken / "trajectory_2")
    r = subprocess.run([sys.executable, "-m", "vcpp", "execute", str(broken / "plan_set.json"), "--port", str(ctl.port),
                        "--yes"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "is missing" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    assert not ctl.events("reached") and not list(broken.glob("journal_*"))
    # a plan of another robot put into the set
    foreign = tmp_path / "foreign"
    shutil.copytree(out, foreign, ignore=shutil.ignore_patterns("journal_*"))
    plan2 = foreign / "trajectory_2" / "plan.json"
    d = json.loads(plan2.read_text())
    d["robot"]["r"] = 23.0
    d["robot"]["name"] = "r23"
    d["robot"]["Lc"] = 23.0 * np.pi
    plan2.write_text(json.dumps(d))
    r = subprocess.run([sys.executable, "-m", "vcpp", "execute", str(foreign / "plan_set.json"), "--port", str(ctl.port),
                        "--yes"], capture_output=True, text=True, timeout=60)
    assert r.returncode == 2 and "different robots" in r.stderr and not ctl.events("reached")


def test_replanning_a_set_takes_the_trajectory_the_robot_is_on(two_ball_set, controller, tmp_path):
    """After a set ran, `vcpp replan plan_set.json` re-plans with the set's last trajectory the journals
    say the robot ran, from where its journal leaves the robot (the last waypoint of that plan)."""
    import shutil

    from vcpp.plan.document import load_plan
    from vcpp.postop.aspiration import aspirate, tip_path_ras, write_scan
    from vcpp.volume.io import load_hematoma

    path, entry, out, s, *_ = two_ball_set
    mine = tmp_path / "set"
    shutil.copytree(out, mine, ignore=shutil.ignore_patterns("journal_*"))
    ctl = controller("--time-scale", "0")
    r = subprocess.run([sys.executable, "-m", "vcpp", "execute", str(mine / "plan_set.json"), "--port", str(ctl.port),
                        "--quiet", "--yes"], capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    # the new CT: what the first trajectory's path cleared (2 mm about it), nothing of the second's
    first = load_plan(mine / "trajectory_1" / "plan.json")
    pre = load_hematoma(str(path), voxel_size=1.0, component="all").clot
    post = aspirate(pre, tip_path_ras(first, len(first) - 1), 2.0)
    scan = tmp_path / "post.seg.nrrd"
    write_scan(scan, post, oblique=False)
    rp = subprocess.run([sys.executable, "-m", "vcpp", "replan", "--plan", str(mine / "plan_set.json"), "--post",
                         str(scan), "--out", str(tmp_path / "replan")], capture_output=True, text=True, timeout=120)
    assert rp.returncode == 0, rp.stdout + rp.stderr
    assert "trajectory 2 of the set's 2" in rp.stdout
    second = load_plan(mine / "trajectory_2" / "plan.json")
    re = load_plan(tmp_path / "replan" / "replan_plan.json")  # the second ball is not all gone: a re-plan
    assert np.allclose(re.q[0], second.q[-1], atol=1e-6)  # from where the second trajectory left the robot
    assert np.allclose(re.robot_to_ras, second.robot_to_ras)  # the second trajectory's registration
    assert not np.allclose(re.robot_to_ras, first.robot_to_ras)  # (the first's is another: re-angled)


def test_a_procedure_re_angles_through_the_burr_hole_when_its_trajectory_is_done(two_spheres, tmp_path):  # noqa: F811
    """`vcpp procedure --trajectories 2` on two balls: round 1 clears what its trajectory reaches of the
    near ball; when the new CT shows it reaches no more, the next round re-angles through the same burr
    hole toward the far ball and takes a real share of it."""
    from vcpp.plan.document import load_plan

    path, entry, target, near_ras, far_ras = two_spheres
    r = subprocess.run([sys.executable, "-m", "vcpp", "procedure", str(path), *_traj(entry, target), "--margin", "2",
                        "--rounds", "4", "--stop-ml", "0", "--trajectories", "2", "--cone", "35", "--out", str(tmp_path)],
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    import csv

    rows = list(csv.DictReader((tmp_path / "rounds.csv").open()))
    trajs = [int(x["trajectory"]) for x in rows]
    assert trajs[0] == 1 and 2 in trajs and trajs == sorted(trajs)
    k2 = trajs.index(2)
    one = load_plan(tmp_path / "round1" / "plan.json")
    two = load_plan(tmp_path / f"round{k2 + 1}" / "plan.json")
    assert np.allclose(two.request.entry_ras, entry) and not np.allclose(two.request.target_ras, one.request.target_ras)
    far_ml = len(far_ras) / 1000
    removed_by_second = sum(float(x["removed_ml"]) for x, t in zip(rows, trajs) if t == 2)
    assert removed_by_second > 0.2 * far_ml
    residuals = [float(x["residual_ml"]) for x in rows]
    assert all(b <= a + 1e-9 for a, b in zip(residuals, residuals[1:]))
