"""Reachable space (Section II-B3, III-C): which voxels the tip can visit, and why not the others.

A configuration is *valid* when it is within the joint limits, the straight
tubes on the entry axis stay inside the allowed volume from the point where
the axis enters it (``z_in``) up to the outer tube tip ``l1`` (the outer tube
may pass through tissue only before ``z_in``), and the exposed curved tube
stays inside the allowed volume, checked on the backbone at a spacing finer
than a voxel. The *allowed* volume is the body volume (the hematoma by
default, or the margin-shrunk hematoma) minus every obstacle dilated by its
clearance.

A voxel of the margin-shrunk hematoma is *reachable* when its IK configuration
is valid. Motion between two valid configurations is checked by sampling the
synchronous point-to-point motion finely enough that no backbone point moves
more than the sampling step between instants.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from scipy import ndimage

from ..errors import VCPPError
from ..robot.checks import HAVE_NUMBA, configs_inside, moves_inside
from ..robot.entry import EntryFrame, transform_points
from ..robot.kinematics import Robot
from ..volume.grid import VoxelGrid
from ..volume.margin import MarginResult

REASONS = ("joint_limits", "tube_outside_volume", "axis_misses_volume")
_CHUNK = 4096


@dataclass(frozen=True)
class Obstacle:
    """A structure to avoid (vessel, ventricle): its mask and a clearance (mm)."""

    name: str
    grid: VoxelGrid
    clearance: float = 0.0
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    def forbidden(self, extra_mm: float = 0.0) -> VoxelGrid:
        """Where no part of the robot may be, on a padded copy of the obstacle's grid, conservatively.

        A point looked up here (nearest voxel) is flagged whenever it lies within
        ``clearance + extra_mm`` of an obstacle voxel (the whole voxel, not its centre):
        the dilation adds the grid's voxel diagonal, half for the voxel's own extent and
        half for the nearest-voxel lookup. ``extra_mm`` lets a coarser grid sample this
        one safely (half that grid's voxel diagonal).
        """
        key = round(float(extra_mm), 9)
        if key not in self._cache:
            reach = self.clearance + extra_mm + float(np.linalg.norm(self.grid.spacing))
            pad = int(np.ceil(reach / self.grid.spacing.min())) + 1
            mask = np.pad(self.grid.mask, pad)
            m = self.grid.ijk_to_ras.copy()
            m[:3, 3] = m[:3, :3] @ np.full(3, -pad) + m[:3, 3]
            dist = ndimage.distance_transform_edt(~mask, sampling=self.grid.spacing)
            self._cache[key] = VoxelGrid(dist <= reach + 1e-9, m)
        return self._cache[key]


@dataclass
class Workspace:
    """Everything a planner needs about the robot in this patient.

    ``tips``: the margin-shrunk hematoma (where the tip may go);
    ``hematoma``: the whole hematoma; ``body``: where the tube body must stay
    (one of the two). ``robot_to_ras``: 4x4 robot frame -> RAS. ``step``:
    backbone sampling spacing (mm), half a voxel by default.
    """

    robot: Robot
    frame: EntryFrame
    hematoma: VoxelGrid
    tips: VoxelGrid
    body: VoxelGrid
    obstacles: list[Obstacle]
    step: float
    robot_to_ras: np.ndarray = field(init=False)
    z_in: float = field(init=False)
    z_out: float = field(init=False)
    axis_notes: list = field(init=False, default_factory=list)
    axis_warnings: list = field(init=False, default_factory=list)
    _robot_to_body_ijk: np.ndarray = field(init=False, repr=False)
    _obstacle_masks: list[np.ndarray] = field(init=False, repr=False)
    allowed: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.robot_to_ras = self.frame.robot_to_ras()
        self._robot_to_body_ijk = self.body.ras_to_ijk @ self.robot_to_ras
        # obstacles sampled at the body grid's voxel centres, dilated by half its voxel diagonal too, so a
        # point anywhere in an allowed body voxel keeps the clearance (the checks look points up by voxel)
        centers = self.body.ijk_to_ras_points(np.argwhere(np.ones(self.body.shape, bool)))
        half_diag = float(np.linalg.norm(self.body.spacing)) / 2
        self._obstacle_masks = [ob.forbidden(half_diag).contains_ras(centers).reshape(self.body.shape)
                                for ob in self.obstacles]
        self.allowed = self.body.mask.copy()
        for m in self._obstacle_masks:
            self.allowed &= ~m
        self.z_in, self.z_out = self._axis_interval()
        if self.hematoma.contains_ras(self.frame.entry_ras[None])[0]:
            self.axis_warnings.append("the entry point lies inside the hematoma: put it on the skull, where the tube "
                                      "enters the head")

    # ------------------------------------------------------------- regions --
    def _lookup(self, mask: np.ndarray, pts_robot: np.ndarray) -> np.ndarray:
        """``mask`` (on the body grid) at robot-frame points ``(..., 3)``, nearest voxel; False outside."""
        m = self._robot_to_body_ijk
        ijk = np.rint(pts_robot @ m[:3, :3].T + m[:3, 3]).astype(np.int64)
        ok = np.all((ijk >= 0) & (ijk < np.array(mask.shape)), axis=-1)
        out = np.zeros(ijk.shape[:-1], dtype=bool)
        sel = ijk[ok]
        out[ok] = mask[sel[:, 0], sel[:, 1], sel[:, 2]]
        return out

    def _axis_interval(self) -> tuple[float, float]:
        """Where the straight tubes enter the allowed volume along the axis, and where they leave it
        (robot z, mm): the run of the axis inside the allowed volume that holds the target; when
        the target lies outside every run, the longest run. Runs before it (a corner of a jagged
        wall the axis grazes) are passed through like tissue and said in ``axis_notes``."""
        z = np.arange(0.0, self.robot.Ls2 + self.robot.r * 2 + self.step, self.step / 2)
        pts = np.stack([np.zeros_like(z), np.zeros_like(z), z], axis=-1)
        allowed = self._lookup(self.allowed, pts)
        self.axis_notes = []
        self.axis_warnings = []
        if not allowed.any():
            return float("nan"), float("nan")
        edges = np.diff(np.concatenate([[0], allowed.astype(np.int8), [0]]))
        starts, ends = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1  # inclusive sample ranges
        tz = self.frame.target_z
        hold = [k for k in range(len(starts)) if tz is not None and z[starts[k]] - self.step <= tz <= z[ends[k]] + self.step]
        if hold:
            k = hold[0]
        else:
            k = int(np.argmax(z[ends] - z[starts]))
            if tz is not None:
                self.axis_warnings.append(
                    f"the target lies outside the hematoma ({tz:.1f} mm along the trajectory; the axis is inside it "
                    f"from {z[starts[k]]:.1f} to {z[ends[k]]:.1f} mm): aim the target inside the hematoma")
        first, last = int(starts[k]), int(ends[k])
        for j in range(k):
            self.axis_notes.append(
                f"the axis grazes the hematoma for {z[ends[j]] - z[starts[j]] + self.step / 2:.1f} mm at "
                f"{z[starts[j]]:.1f} mm before entering it at {z[first]:.1f} mm: the outer tube passes that "
                "sliver like tissue")
        if z[last] - z[first] < 2.0:
            self.axis_warnings.append(
                f"the trajectory only grazes the hematoma ({z[last] - z[first] + self.step / 2:.1f} mm of its axis "
                "inside): aim it through the hematoma's body")
        # obstacles on the straight path through tissue (before the hematoma) refuse the trajectory
        if self.obstacles:
            before = (z >= self.frame.standoff) & (z <= z[first])
            ras = transform_points(self.robot_to_ras, pts[before])
            for ob in self.obstacles:
                if ob.forbidden().contains_ras(ras).any():
                    raise VCPPError(
                        f"the trajectory's straight part crosses '{ob.name}' (within its {ob.clearance:g} mm "
                        "clearance) before reaching the hematoma: choose another entry point or target")
        return float(z[first]), float(z[last])

    @property
    def axis_enters(self) -> bool:
        return bool(np.isfinite(self.z_in))

    def retraction_point_ras(self) -> np.ndarray | None:
        """RAS mm of the point where the entry axis enters the allowed volume (the planner's retraction point)."""
        if not self.axis_enters:
            return None
        return transform_points(self.robot_to_ras, np.array([0.0, 0.0, self.z_in]))

    def exit_point_ras(self) -> np.ndarray | None:
        if not self.axis_enters:
            return None
        return transform_points(self.robot_to_ras, np.array([0.0, 0.0, self.z_out]))

    # ---------------------------------------------------------- validity --
    @property
    def curve_samples(self) -> int:
        return int(np.ceil(self.robot.Lc / self.step)) + 1

    def inside(self, q: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """Per configuration ``(n, 3)``: the straight tubes from ``z_in`` to ``l1`` and the curved
        tube lie in ``mask`` (a boolean array on the body grid; default the allowed volume)."""
        q = np.ascontiguousarray(np.nan_to_num(np.atleast_2d(np.asarray(q, float))))
        mask = self.allowed if mask is None else mask
        if not self.axis_enters:
            return np.zeros(len(q), dtype=bool)
        r = self.robot
        if HAVE_NUMBA:
            return configs_inside(q, r.Ls1, r.Ls2, r.Lc, r.kappa, self._robot_to_body_ijk, mask,
                                  self.curve_samples, self.step, self.z_out)
        return self.inside_numpy(q, mask)

    def inside_numpy(self, q: np.ndarray, mask: np.ndarray | None = None) -> np.ndarray:
        """:meth:`inside` in plain numpy (the fallback without numba, and the tests' second method)."""
        q = np.nan_to_num(np.atleast_2d(np.asarray(q, float)))
        mask = self.allowed if mask is None else mask
        out = np.zeros(len(q), dtype=bool)
        if not self.axis_enters:
            return out
        m = self._robot_to_body_ijk
        shape = np.array(mask.shape)
        r = self.robot
        for s in range(0, len(q), _CHUNK):
            qs = q[s:s + _CHUNK]
            l1, l2 = r.lengths(qs)
            # the compiled check's points: n = min(samples, ceil(l2 / step) + 1) (at least 2) evenly
            # spaced over the exposed length; here padded to ``samples`` by repeating the last point
            n = np.clip(np.ceil(l2 / self.step).astype(np.int64) + 1, 2, self.curve_samples)
            j = np.minimum(np.arange(self.curve_samples)[None, :], (n - 1)[:, None])
            arc = r.kappa * l2[:, None] * j / (n - 1)[:, None]
            d = (1.0 - np.cos(arc)) / r.kappa
            a = qs[:, 2:3]
            pts = np.stack([np.sin(a) * d, -np.cos(a) * d, l1[:, None] + np.sin(arc) / r.kappa], axis=-1)
            ijk = np.rint(pts @ m[:3, :3].T + m[:3, 3]).astype(np.int64)
            ok = np.all((ijk >= 0) & (ijk < shape), axis=-1)
            ins = np.zeros(ok.shape, dtype=bool)
            sel = ijk[ok]
            ins[ok] = mask[sel[:, 0], sel[:, 1], sel[:, 2]]
            out[s:s + _CHUNK] = ins.all(axis=1)
        l1, _ = self.robot.lengths(q)
        return out & (l1 <= self.z_out + 1e-9)

    def valid(self, q: np.ndarray) -> np.ndarray:
        """Whether each configuration is valid (limits, tube inside the allowed volume)."""
        q = np.atleast_2d(np.asarray(q, float))
        return self.robot.within_limits(np.nan_to_num(q, nan=1e30)) & self.inside(q)

    def reasons(self, q: np.ndarray) -> np.ndarray:
        """Per configuration: ``""`` when valid, else ``joint_limits``, ``tube_outside_volume``
        or ``obstacle:<name>`` (the first obstacle that blocks it)."""
        q = np.atleast_2d(np.asarray(q, float))
        reason = np.full(len(q), "", dtype=object)
        if not self.axis_enters:
            reason[:] = "axis_misses_volume"
            return reason
        limits = self.robot.within_limits(np.nan_to_num(q, nan=1e30))
        reason[~limits] = "joint_limits"
        cand = np.nonzero(limits)[0]
        ok = self.inside(q[cand])
        bad = cand[~ok]
        if len(bad) and self.obstacles:
            in_body = self.inside(q[bad], self.body.mask)
            reason[bad[~in_body]] = "tube_outside_volume"
            rest = bad[in_body]
            for ob, om in zip(self.obstacles, self._obstacle_masks):
                if len(rest) == 0:
                    break
                hit = ~self.inside(q[rest], self.body.mask & ~om)
                reason[rest[hit]] = f"obstacle:{ob.name}"
                rest = rest[~hit]
            # blocked only by the obstacles together (never alone): name them all
            reason[rest] = "obstacle:" + "+".join(ob.name for ob in self.obstacles)
        else:
            reason[bad] = "tube_outside_volume"
        return reason

    def motion_instants(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
        """Instants to sample synchronous moves so no backbone point moves more than ``step`` between them.

        A backbone point moves at most ``|dl1| + |dl2| + d_max |dalpha|`` over a
        move, ``d_max`` the larger end's tip distance from the axis (the radial
        offset grows along the curve and with ``l2`` up to ``l2 = r pi``).
        """
        q_from, q_to = np.atleast_2d(q_from), np.atleast_2d(q_to)
        return motion_instants(self.robot, q_from, q_to, self.step)

    def motions_valid(self, q_from: np.ndarray, q_to: np.ndarray, ends_valid: np.ndarray | None = None) -> np.ndarray:
        """Whether each synchronous move ``q_from[i] -> q_to[i]`` keeps the robot valid at every sampled instant.

        ``ends_valid`` (optional) is what :meth:`valid` says of both ends, when the caller knows it already.
        """
        q_from = np.ascontiguousarray(np.atleast_2d(np.asarray(q_from, float)))
        q_to = np.ascontiguousarray(np.atleast_2d(np.asarray(q_to, float)))
        if len(q_from) == 0:
            return np.zeros(0, dtype=bool)
        ends = self.valid(q_from) & self.valid(q_to) if ends_valid is None else np.asarray(ends_valid, bool)
        counts = self.motion_instants(q_from, q_to)
        dalpha = np.ascontiguousarray(self.robot.angle_difference(q_from[:, 2], q_to[:, 2]))
        r = self.robot
        if HAVE_NUMBA:
            between = moves_inside(q_from, q_to, dalpha, counts, r.Ls1, r.Ls2, r.Lc, r.kappa,
                                   self._robot_to_body_ijk, self.allowed, self.curve_samples, self.step, self.z_out)
            return ends & between
        qs, starts = r.sample_moves(q_from, q_to, counts)
        return ends & np.logical_and.reduceat(self.valid(qs), starts)

    def moves_run_directly(self, q_from: np.ndarray, q_to: np.ndarray, jump_mm: float) -> np.ndarray:
        """Whether each move ``q_from[i] -> q_to[i]`` runs as one synchronous move: its tip jumps at most
        ``jump_mm`` and it passes the motion check (else the motion assembly sends it through the
        retraction path)."""
        q_from, q_to = np.atleast_2d(q_from), np.atleast_2d(q_to)
        ok = np.linalg.norm(self.robot.fk(q_to) - self.robot.fk(q_from), axis=1) <= jump_mm
        ok[ok] = self.motions_valid(q_from[ok], q_to[ok])
        return ok

    def motion_valid(self, q_from: np.ndarray, q_to: np.ndarray) -> bool:
        return bool(self.motions_valid(np.asarray(q_from)[None], np.asarray(q_to)[None])[0])


def motion_instants(robot: Robot, q_from: np.ndarray, q_to: np.ndarray, step: float) -> np.ndarray:
    """Samples per synchronous move (ends included) so no backbone point moves more than ``step`` mm between two."""
    l1a, l2a = robot.lengths(q_from)
    l1b, l2b = robot.lengths(q_to)
    da = np.abs(robot.angle_difference(q_from[..., 2], q_to[..., 2]))
    d_max = robot.radial_offset(np.maximum(np.clip(l2a, 0, None), np.clip(l2b, 0, None)))
    bound = np.abs(l1b - l1a) + np.abs(l2b - l2a) + d_max * da
    return np.ceil(bound / step).astype(np.int64) + 1


@dataclass
class Reachability:
    """Reachable voxels of the tip volume, their configurations, and why the others are not."""

    indices: np.ndarray  # (n, 3) tip-volume voxel indices (all of them)
    tips_ras: np.ndarray  # (n, 3) their centres
    q: np.ndarray  # (n, 3) IK configurations (NaN where there is none)
    reachable: np.ndarray  # (n,) bool
    reason: np.ndarray  # (n,) object: "" when reachable
    hematoma_voxels: int

    @property
    def reachable_voxels(self) -> int:
        return int(self.reachable.sum())

    @property
    def fraction(self) -> float:
        """The paper's ``fcov`` estimate: reachable voxels / all hematoma voxels."""
        return self.reachable_voxels / self.hematoma_voxels if self.hematoma_voxels else 0.0

    def counts(self) -> dict[str, int]:
        vals, cnt = np.unique(self.reason[~self.reachable], return_counts=True)
        return {str(v): int(c) for v, c in zip(vals, cnt)}


def build_workspace(
    hematoma: VoxelGrid,
    margin: MarginResult,
    robot: Robot,
    frame: EntryFrame,
    body: Literal["hematoma", "shrunk"] = "hematoma",
    obstacles: list[Obstacle] | None = None,
    step: float | None = None,
    body_grid: VoxelGrid | None = None,
) -> Workspace:
    """Assemble a :class:`Workspace`; ``body`` is ``"hematoma"`` (default) or ``"shrunk"``, or
    ``body_grid`` gives the volume the tube must stay in explicitly (same grid as the hematoma)."""
    if body not in ("hematoma", "shrunk"):
        raise VCPPError(f"body volume must be 'hematoma' or 'shrunk', got {body!r}")
    if body_grid is not None and (body_grid.shape != hematoma.shape or
                                  not np.allclose(body_grid.ijk_to_ras, hematoma.ijk_to_ras)):
        raise VCPPError("the body volume is not on the hematoma's grid")
    if margin.grid.shape != hematoma.shape or not np.allclose(margin.grid.ijk_to_ras, hematoma.ijk_to_ras):
        raise VCPPError("the margin result is not on the hematoma's grid")
    step = float(step) if step is not None else hematoma.voxel_size / 2
    if body_grid is None:
        body_grid = hematoma if body == "hematoma" else margin.grid
    return Workspace(robot, frame, hematoma, margin.grid, body_grid, list(obstacles or []), step)


def compute_reachability(ws: Workspace) -> Reachability:
    """IK, limits and the tube-inside check for every voxel of the margin-shrunk hematoma."""
    idx = ws.tips.indices()
    ras = ws.tips.ijk_to_ras_points(idx)
    p_robot = transform_points(np.linalg.inv(ws.robot_to_ras), ras)
    q, in_limits = ws.robot.ik(p_robot, alpha_ref=0.0)
    reason = np.full(len(idx), "joint_limits", dtype=object)
    if not ws.axis_enters:  # the root cause, whatever the joint limits say
        reason[:] = "axis_misses_volume"
    else:
        reason[in_limits] = ws.reasons(q[in_limits])
    reachable = reason == ""
    return Reachability(idx, ras, q, reachable, reason, ws.hematoma.voxels)
