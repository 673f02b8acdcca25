"""Robot kinematics, entry frame, reachable space, motion check."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from conftest import PHANTOMS
from vcpp import VCPPError
from vcpp.robot.entry import EntryFrame
from vcpp.volume.grid import VoxelGrid
from vcpp.volume.margin import apply_margin
from vcpp.planning.workspace import Obstacle, build_workspace, compute_reachability
from vcpp.robot.kinematics import Robot, robot_by_name

R = 20.0
ROBOT = Robot(r=R)  # Lc = 20 pi, Ls1 = Ls2 = 160


def q_of(robot, l1, l2, alpha):
    """Configuration from lengths by Eqs. (4), (5) written out here, independently of the code."""
    beta2 = l1 - robot.Ls2
    beta1 = l2 + beta2 + robot.Ls2 - robot.Ls1 - robot.Lc
    return np.array([beta1, beta2, alpha])


@pytest.mark.parametrize(
    "l1,l2,alpha,expected",
    [
        (50.0, 0.0, 0.3, (0.0, 0.0, 50.0)),  # straight: the tip on the axis at l1
        (40.0, R * np.pi / 2, 0.0, (0.0, -R, 40.0 + R)),  # quarter circle toward -y at alpha = 0
        (40.0, R * np.pi / 2, np.pi / 2, (R, 0.0, 40.0 + R)),  # quarter circle toward +x at alpha = pi/2
        (10.0, R * np.pi, 0.0, (0.0, -2 * R, 10.0)),  # half circle: back level with the outer tip
        (10.0, R * np.pi, np.pi, (0.0, 2 * R, 10.0)),
    ],
)
def test_fk_hand_computed(l1, l2, alpha, expected):
    assert np.allclose(ROBOT.fk(q_of(ROBOT, l1, l2, alpha)), expected, atol=1e-9)


def test_ik_round_trip_on_random_configurations():
    rng = np.random.default_rng(11)
    l1 = rng.uniform(0, ROBOT.Ls2, 100_000)
    l2 = rng.uniform(0.01, ROBOT.Lc, 100_000)
    alpha = rng.uniform(-np.pi, np.pi, 100_000)
    q = np.stack([q_of(ROBOT, a, b, c) for a, b, c in zip(l1[:5], l2[:5], alpha[:5])])
    assert np.allclose(ROBOT.config(l1[:5], l2[:5], alpha[:5]), q)
    q = ROBOT.config(l1, l2, alpha)
    p = ROBOT.fk(q)
    q2, ok = ROBOT.ik(p)
    assert ok.all()
    assert np.abs(ROBOT.fk(q2) - p).max() < 1e-9
    assert np.allclose(q2[:, :2], q[:, :2], atol=1e-6)


def test_ik_on_axis_keeps_the_reference_alpha():
    q, ok = ROBOT.ik(np.array([[0.0, 0.0, 30.0]]), alpha_ref=1.234)
    assert ok[0] and q[0, 2] == pytest.approx(1.234)


def test_limits_at_their_edges():
    eps = 1e-6
    for l1, l2, inside in [(0, 0, True), (ROBOT.Ls2, ROBOT.Lc, True), (-eps * 10, 5, False), (ROBOT.Ls2 + 1e-5, 5, False),
                           (50, -1e-5, False), (50, ROBOT.Lc + 1e-5, False)]:
        assert ROBOT.within_limits(q_of(ROBOT, l1, l2, 0.0)) == inside, (l1, l2)
    # farther than 2 r from the axis: no IK solution
    _, ok = ROBOT.ik(np.array([[2 * R + 0.01, 0, 50]]))
    assert not ok[0]
    # beyond the outer tube's reach along the axis
    _, ok = ROBOT.ik(np.array([[0, 0, ROBOT.Ls2 + 1.0]]))
    assert not ok[0]
    limited = Robot(r=R, alpha_range=(-np.pi / 2, np.pi / 2))
    assert not limited.within_limits(q_of(limited, 10, 10, 2.0))


def test_backbone_spacing_and_ends():
    q = q_of(ROBOT, 30.0, 25.0, 0.7)
    pts = ROBOT.backbone(q, step=0.5)
    assert np.allclose(pts[0], [0, 0, 0]) and np.allclose(pts[-1], ROBOT.fk(q))
    assert np.linalg.norm(np.diff(pts, axis=0), axis=1).max() <= 0.5 + 1e-9
    many = ROBOT.backbone(np.stack([q, q_of(ROBOT, 60, 10, -1)]), step=0.5)
    assert many.shape[0] == 2 and np.allclose(many[1, -1], ROBOT.fk(q_of(ROBOT, 60, 10, -1)))


def test_cost_and_distances():
    a = q_of(ROBOT, 30, 20, 0.0)
    b = q_of(ROBOT, 31, 20, 0.0)
    # pure outer-tube advance: dbeta1 = dbeta2 = 1
    assert ROBOT.cost(a, b) == pytest.approx(0.7 + 0.15)
    assert ROBOT.joint_distance(a, b) == pytest.approx(np.sqrt(2))
    # pure rotation by 0.5 rad at tip offset d: arc d * 0.5 weighted 0.15
    c = q_of(ROBOT, 30, 20, 0.5)
    d = (1 - np.cos(20 / R)) * R
    assert ROBOT.cost(a, c) == pytest.approx(0.15 * 0.5 * d)
    # free rotation wraps: 3.1 -> -3.1 is 0.083 rad, not 6.2
    e, f = q_of(ROBOT, 30, 20, 3.1), q_of(ROBOT, 30, 20, -3.1)
    assert ROBOT.joint_distance(e, f) == pytest.approx(2 * np.pi - 6.2)
    assert Robot(r=R, alpha_range=(-4, 4)).joint_distance(e, f) == pytest.approx(6.2)


def test_named_tubes():
    phys = robot_by_name("paper-physical")
    assert (phys.r, phys.Lc, phys.Ls1, phys.Ls2) == (17.62, 49.5, 160.0, 160.0)
    assert robot_by_name("r21").Lc == pytest.approx(21 * np.pi)
    with pytest.raises(VCPPError, match="unknown tube"):
        robot_by_name("r99")


def test_entry_frame_orthonormal_right_handed_and_alpha_zero_toward_anterior():
    f = EntryFrame.from_points([40, 30, 60], [20, 0, 10], standoff=12.0)
    m = f.robot_to_ras()
    rot = m[:3, :3]
    assert np.allclose(rot.T @ rot, np.eye(3)) and np.linalg.det(rot) == pytest.approx(1.0)
    d = np.array([20 - 40, 0 - 30, 10 - 60.0])
    assert np.allclose(rot[:, 2], d / np.linalg.norm(d))
    # the front plate stands 12 mm before the entry point
    assert np.allclose(m[:3, 3] + 12 * rot[:, 2], [40, 30, 60])
    # alpha = 0 bends toward anterior (projected): the robot -y axis has a positive A component
    minus_y = -rot[:, 1]
    assert minus_y[1] > 0 and abs(minus_y @ rot[:, 2]) < 1e-12
    # a trajectory along A-P falls back to superior
    g = EntryFrame.from_points([0, 80, 0], [0, 0, 0]).robot_to_ras()
    assert -g[2, 1] > 0.99


def slab_workspace(thickness_mm: float, robot: Robot):
    """A thin slab perpendicular to x, long in y and z, entered along +z."""
    n = (12, 60, 120)
    mask = np.zeros(n, bool)
    c = n[0] // 2
    h = int(thickness_mm // 2)
    mask[c - h:c + h + 1, :, 20:] = True
    m = np.eye(4)
    m[:3, 3] = [-c, -30, 0]
    grid = VoxelGrid(mask, m)
    margin = apply_margin(grid, 0.0)
    frame = EntryFrame.from_direction([0, 0, -5], [0, 0, 1])
    return build_workspace(grid, margin, robot, frame)


def test_tube_that_pokes_out_of_a_thin_slab_is_rejected_and_inside_a_sphere_accepted():
    robot = Robot(r=15.0)
    ws = slab_workspace(3, robot)
    # entered along +S: alpha = 0 bends toward +A (within the slab), alpha = pi/2 toward -R (across it)
    assert np.allclose(ws.robot_to_ras[:3, 1], [0, -1, 0]) and np.allclose(ws.robot_to_ras[:3, 0], [-1, 0, 0])
    l1, l2 = 60.0, 15.0
    q_in = robot.config(l1, l2, 0.0)
    q_out = robot.config(l1, l2, np.pi / 2)
    assert ws.valid(q_in[None])[0]
    assert not ws.valid(q_out[None])[0]
    assert ws.reasons(q_out[None])[0] == "tube_outside_volume"
    # sphere: any curve shorter than the distance to the wall is inside
    n = 61
    mask = np.linalg.norm(np.indices((n, n, n)).transpose(1, 2, 3, 0) - 30, axis=-1) <= 28
    m = np.eye(4)
    m[:3, 3] = [-30, -30, 0]
    grid = VoxelGrid(mask, m)
    ws2 = build_workspace(grid, apply_margin(grid, 0.0), robot, EntryFrame.from_direction([0, 0, -20], [0, 0, 1]))
    # sphere centre at z = 30 + 20 = 50 along the robot axis
    for a in np.linspace(-np.pi, np.pi, 9):
        assert ws2.valid(robot.config(50.0, 12.0, a)[None])[0]


def test_motion_through_a_notch_is_rejected_though_both_ends_are_fine():
    """A box with its R > 2 half missing, entered along +S. Robot -y is anterior and +x is -R
    (see vcpp.robot.entry), so a curved tube bent toward +A or -A lies in the box, but rotating it the
    short way from one to the other swings the tip through R = +15: out of the volume."""
    robot = Robot(r=15.0)
    ijk = np.indices((50, 50, 75)).transpose(1, 2, 3, 0)
    m = np.eye(4)
    m[:3, 3] = [-25, -25, -5]
    ras = ijk + m[:3, 3]
    mask = (ras[..., 0] <= 2) & (np.abs(ras[..., 1]) <= 20) & (ras[..., 2] >= 0) & (ras[..., 2] <= 60)
    grid = VoxelGrid(mask, m)
    ws = build_workspace(grid, apply_margin(grid, 0.0), robot, EntryFrame.from_direction([0, 0, -10], [0, 0, 1]))
    assert np.allclose(ws.robot_to_ras[:3, 0], [-1, 0, 0]) and np.allclose(ws.robot_to_ras[:3, 1], [0, -1, 0])
    qa = robot.config(30.0, robot.r * np.pi / 2, -0.1)  # tip near A = +15
    qb = robot.config(30.0, robot.r * np.pi / 2, np.pi + 0.1)  # tip near A = -15
    assert ws.valid(np.stack([qa, qb])).all()
    # the wrapped rotation from qa to qb runs through alpha = -pi/2: the tip toward robot -x = RAS +R
    mid = robot.interpolate(qa, qb, np.array([0.5]))[0]
    assert ws.robot_to_ras[:3, :3] @ robot.fk(mid) @ np.array([1.0, 0, 0]) > 10
    assert not ws.motion_valid(qa, qb)
    # the same move through the sheathed path passes every check
    from vcpp.planning.planner import via_configurations

    va, vb = via_configurations(ws, qa[None], qb[None])
    path = [qa, va[0], vb[0], qb]
    assert all(ws.motion_valid(a, b) for a, b in zip(path[:-1], path[1:]))


def test_compiled_and_numpy_checks_agree():
    lv_path = PHANTOMS / "case6.seg.nrrd"
    from vcpp.volume.markups import read_trajectory
    from vcpp.volume.io import load_hematoma

    lv = load_hematoma(lv_path)
    e, t = read_trajectory(PHANTOMS / "case6.trajectory.mrk.json")
    ws = build_workspace(lv.grid, apply_margin(lv.grid, 5.0), robot_by_name("r17"), EntryFrame.from_points(e, t))
    rng = np.random.default_rng(3)
    q = ws.robot.config(rng.uniform(ws.z_in - 5, ws.z_out + 5, 3000), rng.uniform(0, ws.robot.Lc, 3000),
                        rng.uniform(-np.pi, np.pi, 3000))
    fast = ws.inside(q)
    slow = ws.inside_numpy(q)
    assert 0 < fast.sum() < len(q)
    # the numpy check samples the same points (as many as each exposed length needs) by direct
    # cos/sin where the compiled one rotates by a fixed step: the same answer for every configuration
    assert np.array_equal(fast, slow)


def test_reachability_on_a_phantom_and_obstacles(tmp_path):
    from vcpp.volume.markups import read_trajectory
    from vcpp.volume.io import load_hematoma

    lv = load_hematoma(PHANTOMS / "case3.seg.nrrd")
    e, t = read_trajectory(PHANTOMS / "case3.trajectory.mrk.json")
    frame = EntryFrame.from_points(e, t)
    mr = apply_margin(lv.grid, 5.0)
    ws = build_workspace(lv.grid, mr, robot_by_name("r17"), frame)
    reach = compute_reachability(ws)
    assert reach.fraction == pytest.approx(reach.reachable_voxels / lv.grid.voxels)
    assert 0 < reach.reachable_voxels <= mr.grid.voxels
    assert sum(reach.counts().values()) + reach.reachable_voxels == mr.grid.voxels
    # every reachable voxel's configuration reaches its centre and is valid
    ok = reach.reachable
    tips = ws.robot.fk(reach.q[ok]) @ ws.robot_to_ras[:3, :3].T + ws.robot_to_ras[:3, 3]
    assert np.abs(tips - reach.tips_ras[ok]).max() < 1e-9
    assert ws.valid(reach.q[ok]).all()
    # a vessel across the middle of the hematoma: voxels only reachable through it become unreachable
    g = lv.grid
    vessel = np.zeros(g.shape, bool)
    c = np.rint(g.ras_to_ijk_points(g.centroid_ras())).astype(int)
    vessel[:, :, c[2]:c[2] + 2] = g.mask[:, :, c[2]:c[2] + 2]
    ob = Obstacle("Vessel", VoxelGrid(vessel, g.ijk_to_ras), clearance=1.0)
    ws_o = build_workspace(lv.grid, mr, robot_by_name("r17"), frame, obstacles=[ob])
    reach_o = compute_reachability(ws_o)
    assert reach_o.reachable_voxels < reach.reachable_voxels
    assert reach_o.counts().get("obstacle:Vessel", 0) > 0
    # a structure on the straight path through tissue refuses the trajectory
    path_pts = frame.entry_ras + np.linspace(2, 8, 7)[:, None] * frame.direction
    blocker = np.zeros((30, 30, 30), bool)
    m = np.eye(4)
    m[:3, 3] = path_pts[3] - 15
    blocker[13:17, 13:17, 13:17] = True
    with pytest.raises(VCPPError, match="crosses 'Ventricle'"):
        build_workspace(lv.grid, mr, robot_by_name("r17"), frame, obstacles=[Obstacle("Ventricle", VoxelGrid(blocker, m))])


def test_retraction_point_is_where_the_axis_enters():
    from vcpp.volume.markups import read_trajectory
    from vcpp.volume.io import load_hematoma

    lv = load_hematoma(PHANTOMS / "case4.seg.nrrd")
    e, t = read_trajectory(PHANTOMS / "case4.trajectory.mrk.json")
    ws = build_workspace(lv.grid, apply_margin(lv.grid, 5.0), robot_by_name("r17"), EntryFrame.from_points(e, t))
    p_in = ws.retraction_point_ras()
    d = ws.frame.direction
    assert lv.grid.contains_ras(p_in[None])[0]
    assert not lv.grid.contains_ras((p_in - 1.0 * d)[None])[0]
    assert lv.grid.contains_ras(ws.exit_point_ras()[None])[0]
    assert not lv.grid.contains_ras((ws.exit_point_ras() + 1.0 * d)[None])[0]


def test_cli_info_reports_reachability():
    r = subprocess.run([sys.executable, "-m", "vcpp", "info", str(PHANTOMS / "case7.seg.nrrd"), "--trajectory",
                        str(PHANTOMS / "case7.trajectory.mrk.json"), "--radius", "19", "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    info = json.loads(r.stdout)
    assert info["reachable_fraction"] == pytest.approx(info["reachable_voxels"] / info["voxels"])
    assert sum(info["unreachable"].values()) + info["reachable_voxels"] == info["margin_voxels"]


def test_numpy_fallback_motion_check_agrees_with_the_compiled_one(monkeypatch):
    import vcpp.planning.workspace as reach_mod
    from vcpp.volume.markups import read_trajectory
    from vcpp.volume.io import load_hematoma

    lv = load_hematoma(PHANTOMS / "case6.seg.nrrd")
    e, t = read_trajectory(PHANTOMS / "case6.trajectory.mrk.json")
    ws = build_workspace(lv.grid, apply_margin(lv.grid, 5.0), robot_by_name("r17"), EntryFrame.from_points(e, t))
    reach = compute_reachability(ws)
    q = reach.q[reach.reachable]
    rng = np.random.default_rng(5)
    a = q[rng.integers(0, len(q), 2000)]
    b = q[rng.integers(0, len(q), 2000)].copy()
    b[:1000, 2] += rng.uniform(-np.pi, np.pi, 1000)  # half of them swing the tube around: some leave
    fast = ws.motions_valid(a, b)
    monkeypatch.setattr(reach_mod, "HAVE_NUMBA", False)
    slow = ws.motions_valid(a, b)
    assert 0 < fast.sum() < len(a)
    assert np.array_equal(fast, slow)
