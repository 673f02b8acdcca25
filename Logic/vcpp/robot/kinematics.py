"""Two-tube concentric-tube aspiration robot: parameters, forward and inverse kinematics, cost.

Robot frame (mm): origin at the front plate (the restrained outlet), ``+z`` the
insertion axis. Configuration ``q = (beta1, beta2, alpha)``: proximal-end
positions of the inner and outer tube (mm, negative) and the inner tube's
rotation (rad). Derived lengths: ``l1 = beta2 + Ls2`` is the outer tube's
extension beyond the front plate, ``l2 = beta1 - beta2 - Ls2 + Ls1 + Lc`` the
exposed curved length of the inner tube (``../shared/paper/NOTES.md``, Eqs. 4-9).

Tip, with ``k = 1/r`` and ``d = (1 - cos(k l2)) / k`` (the tip's distance from the axis)::

    x = sin(alpha) d,   y = -cos(alpha) d,   z = l1 + sin(k l2) / k

so ``alpha = 0`` bends the tip toward the robot frame's ``-y`` axis (see
:mod:`vcpp.entry` for where that points in the patient).

Every function takes one configuration ``(3,)`` or many ``(n, 3)``.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from .. import defaults
from ..errors import VCPPError

#: Paper's cost weights (beta1, beta2, alpha) of Eq. (10).
PAPER_WEIGHTS = defaults.WEIGHTS
DEFAULT_TUBE = defaults.TUBE
#: Paper's in vitro tip speed (mm/s).
PAPER_TIP_SPEED = 2.5


@dataclass(frozen=True)
class Robot:
    """Tube geometry (mm), joint velocity limits and rotation range.

    ``Lc`` defaults to ``r * pi`` (a half circle, the paper's simulation set).
    ``v_beta`` (mm/s) and ``v_alpha`` (rad/s) are actuator velocity limits used
    for time estimates; the defaults move the tip at about the paper's 2.5 mm/s
    (``v_alpha = 2.5 / r``: the tip at one radius from the axis moves 2.5 mm/s).
    ``alpha_range`` ``None`` means free rotation (angle differences wrap);
    otherwise ``(lo, hi)`` in rad, inclusive.
    """

    r: float
    Ls1: float = 160.0
    Ls2: float = 160.0
    Lc: float | None = None
    v_beta: float = PAPER_TIP_SPEED
    v_alpha: float | None = None
    alpha_range: tuple[float, float] | None = None
    name: str = ""

    def __post_init__(self) -> None:
        for key in ("r", "Ls1", "Ls2", "v_beta"):
            v = getattr(self, key)
            if not (np.isfinite(v) and v > 0):
                raise VCPPError(f"robot parameter {key} must be a positive number, got {v}")
        if self.Lc is None:
            object.__setattr__(self, "Lc", float(self.r * np.pi))
        if not (np.isfinite(self.Lc) and 0 < self.Lc <= self.r * np.pi + 1e-9):
            raise VCPPError(f"curved length Lc must be in (0, r*pi] = (0, {self.r * np.pi:.2f}] mm, got {self.Lc}")
        if self.v_alpha is None:
            object.__setattr__(self, "v_alpha", float(self.v_beta / self.r))
        if self.alpha_range is not None:
            lo, hi = self.alpha_range
            if not (np.isfinite(lo) and np.isfinite(hi) and lo < hi):
                raise VCPPError(f"alpha_range must be (lo, hi) with lo < hi in rad, got {self.alpha_range}")
        if self.Ls1 < self.Ls2 - 1e-9:
            raise VCPPError(f"the inner tube's straight part Ls1={self.Ls1} must be at least the outer tube length Ls2={self.Ls2}")

    @property
    def kappa(self) -> float:
        return 1.0 / self.r

    @property
    def free_rotation(self) -> bool:
        return self.alpha_range is None

    def to_dict(self) -> dict:
        d = asdict(self)
        d["alpha_range"] = list(self.alpha_range) if self.alpha_range else None
        return d

    @classmethod
    def from_dict(cls, d: dict) -> "Robot":
        d = dict(d)
        if d.get("alpha_range") is not None:
            d["alpha_range"] = tuple(d["alpha_range"])
        return cls(**d)

    # ------------------------------------------------------------ lengths --
    def lengths(self, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(l1, l2)`` in mm from configurations."""
        q = np.asarray(q, float)
        b1, b2 = q[..., 0], q[..., 1]
        return b2 + self.Ls2, b1 - b2 - self.Ls2 + self.Ls1 + self.Lc

    def config(self, l1: np.ndarray, l2: np.ndarray, alpha: np.ndarray) -> np.ndarray:
        """Configurations ``(..., 3)`` from lengths (mm) and rotation (rad): Eqs. (4), (5)."""
        l1, l2, alpha = np.broadcast_arrays(np.asarray(l1, float), np.asarray(l2, float), np.asarray(alpha, float))
        beta2 = l1 - self.Ls2
        beta1 = l2 + beta2 + self.Ls2 - self.Ls1 - self.Lc
        return np.stack([beta1, beta2, alpha], axis=-1)

    def within_limits(self, q: np.ndarray, tol: float = 1e-9) -> np.ndarray:
        """Joint limits (9): ``l1`` in ``[0, Ls2]``, ``l2`` in ``[0, Lc]``, alpha in range."""
        q = np.asarray(q, float)
        l1, l2 = self.lengths(q)
        ok = (l1 >= -tol) & (l1 <= self.Ls2 + tol) & (l2 >= -tol) & (l2 <= self.Lc + tol)
        if self.alpha_range is not None:
            lo, hi = self.alpha_range
            ok &= (q[..., 2] >= lo - tol) & (q[..., 2] <= hi + tol)
        return ok

    # ---------------------------------------------------------- kinematics --
    def radial_offset(self, l2: np.ndarray) -> np.ndarray:
        """The tip's distance from the insertion axis (mm) for exposed curved length ``l2``."""
        return (1.0 - np.cos(self.kappa * np.asarray(l2, float))) / self.kappa

    def tip_offset(self, q: np.ndarray) -> np.ndarray:
        """The tip's distance from the insertion axis (mm) at configuration(s) ``q``."""
        return self.radial_offset(self.lengths(q)[1])

    def fk(self, q: np.ndarray) -> np.ndarray:
        """Tip position(s) in the robot frame (mm)."""
        q = np.asarray(q, float)
        l1, l2 = self.lengths(q)
        d = self.radial_offset(l2)
        a = q[..., 2]
        return np.stack([np.sin(a) * d, -np.cos(a) * d, l1 + np.sin(self.kappa * l2) / self.kappa], axis=-1)

    def ik(self, p: np.ndarray, alpha_ref: np.ndarray | float = 0.0, tol: float = 1e-9) -> tuple[np.ndarray, np.ndarray]:
        """Configurations reaching tip position(s) ``p`` (robot frame, mm), and which are within the limits.

        Eqs. (6)-(8) in their consistent form: ``alpha = atan2(x, -y)``,
        ``l2 = arccos(1 - k d) / k``, ``l1 = z - sin(k l2) / k``. On the axis
        (``d`` = 0) alpha is free and taken from ``alpha_ref`` (least actuator
        change). Points farther than ``2 r`` from the axis get NaN
        configurations and ``False``.
        """
        p = np.asarray(p, float)
        x, y, z = p[..., 0], p[..., 1], p[..., 2]
        d = np.hypot(x, y)
        k = self.kappa
        arg = 1.0 - k * d
        ok = arg >= -1.0 - tol
        l2 = np.arccos(np.clip(arg, -1.0, 1.0)) / k
        l1 = z - np.sin(k * l2) / k
        on_axis = d < 1e-12
        alpha = np.where(on_axis, np.broadcast_to(np.asarray(alpha_ref, float), d.shape), np.arctan2(x, -y))
        if self.alpha_range is not None:
            # bring alpha into the allowed range where a 2*pi shift does it
            lo, hi = self.alpha_range
            shifted = alpha + 2 * np.pi * np.ceil((lo - alpha) / (2 * np.pi))
            alpha = np.where((alpha < lo) & (shifted <= hi), shifted, alpha)
        q = self.config(l1, l2, alpha)
        q = np.where(ok[..., None], q, np.nan)
        reach = ok & self.within_limits(np.nan_to_num(q, nan=1e30), tol=1e-9)
        return q, reach

    def backbone(self, q: np.ndarray, step: float = 0.5, z_from: float | np.ndarray = 0.0,
                 samples: int | None = None) -> np.ndarray:
        """Points (robot frame, mm) along the robot: the straight tubes on the axis from
        ``z_from`` to ``l1``, then the exposed curved section to the tip.

        For one configuration: ``(m, 3)`` with spacing at most ``step`` mm. For
        ``(n, 3)`` configurations: ``(n, samples_straight + samples_curve, 3)``
        with the same count for all, chosen so that every spacing is at most
        ``step`` (pass ``samples`` to fix the per-part count).
        """
        q = np.asarray(q, float)
        single = q.ndim == 1
        qs = q.reshape(-1, 3)
        l1, l2 = self.lengths(qs)
        z0 = np.broadcast_to(np.asarray(z_from, float), l1.shape)
        straight_len = np.maximum(l1 - z0, 0.0)
        if samples is None:
            ns = int(np.ceil(max(straight_len.max(initial=0.0), 1e-9) / step)) + 1
            nc = int(np.ceil(max(l2.max(initial=0.0), 1e-9) / step)) + 1
        else:
            ns = nc = int(samples)
        t = np.linspace(0.0, 1.0, ns)
        zs = z0[:, None] + straight_len[:, None] * t[None, :]
        straight = np.stack([np.zeros_like(zs), np.zeros_like(zs), np.minimum(zs, l1[:, None])], axis=-1)
        pts = np.concatenate([straight, self.curve(qs, nc)], axis=1)
        return pts[0] if single else pts

    def curve(self, q: np.ndarray, samples: int) -> np.ndarray:
        """``(n, samples, 3)`` points (robot frame, mm) evenly spaced along the exposed curved
        section of each configuration, from the outer tube tip to the tube tip."""
        qs = np.asarray(q, float).reshape(-1, 3)
        l1, l2 = self.lengths(qs)
        s = l2[:, None] * np.linspace(0.0, 1.0, samples)[None, :]
        k = self.kappa
        d = (1.0 - np.cos(k * s)) / k
        a = qs[:, 2:3]
        return np.stack([np.sin(a) * d, -np.cos(a) * d, l1[:, None] + np.sin(k * s) / k], axis=-1)

    # ---------------------------------------------------------------- cost --
    def angle_difference(self, a_from: np.ndarray, a_to: np.ndarray) -> np.ndarray:
        """``a_to - a_from`` in rad, wrapped to ``[-pi, pi)`` when rotation is free."""
        diff = np.asarray(a_to, float) - np.asarray(a_from, float)
        if self.free_rotation:
            diff = (diff + np.pi) % (2 * np.pi) - np.pi
        return diff

    def rotation_mm(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
        """The rotation of a move as millimetres of tip travel.

        ``|dalpha| * (d_from + d_to) / 2``: the arc the tip sweeps about the
        axis at the mean of its start and end distances from the axis. A
        rotation with the tip on the axis costs nothing, as it moves nothing.
        """
        q_from, q_to = np.asarray(q_from, float), np.asarray(q_to, float)
        d_from = self.tip_offset(q_from)
        d_to = self.tip_offset(q_to)
        return np.abs(self.angle_difference(q_from[..., 2], q_to[..., 2])) * (d_from + d_to) / 2

    def cost(self, q_from: np.ndarray, q_to: np.ndarray, weights=PAPER_WEIGHTS) -> np.ndarray:
        """Eq. (10): ``w1 |dbeta1| + w2 |dbeta2| + w3 |dalpha in mm|`` (see :meth:`rotation_mm`)."""
        q_from, q_to = np.asarray(q_from, float), np.asarray(q_to, float)
        w1, w2, w3 = weights
        return (
            w1 * np.abs(q_to[..., 0] - q_from[..., 0])
            + w2 * np.abs(q_to[..., 1] - q_from[..., 1])
            + w3 * self.rotation_mm(q_from, q_to)
        )

    def joint_distance(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
        """The paper's ``|q_j - q_i|`` of distQ (Eq. 11): Euclidean norm of (dbeta1 mm, dbeta2 mm, dalpha rad)."""
        q_from, q_to = np.asarray(q_from, float), np.asarray(q_to, float)
        da = self.angle_difference(q_from[..., 2], q_to[..., 2])
        return np.sqrt((q_to[..., 0] - q_from[..., 0]) ** 2 + (q_to[..., 1] - q_from[..., 1]) ** 2 + da**2)

    def move_time(self, q_from: np.ndarray, q_to: np.ndarray) -> np.ndarray:
        """Seconds for a synchronous point-to-point move at the velocity limits (the slowest joint sets the pace)."""
        q_from, q_to = np.asarray(q_from, float), np.asarray(q_to, float)
        t1 = np.abs(q_to[..., 0] - q_from[..., 0]) / self.v_beta
        t2 = np.abs(q_to[..., 1] - q_from[..., 1]) / self.v_beta
        t3 = np.abs(self.angle_difference(q_from[..., 2], q_to[..., 2])) / self.v_alpha
        return np.maximum(np.maximum(t1, t2), t3)

    def sample_moves(self, q_from: np.ndarray, q_to: np.ndarray, counts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Configurations at ``counts[i]`` evenly spaced instants (ends included) of each synchronous
        move ``q_from[i] -> q_to[i]``, all moves after one another; and where each move's instants start."""
        q_from, q_to = np.atleast_2d(q_from), np.atleast_2d(q_to)
        counts = np.asarray(counts, np.int64)
        starts = np.concatenate([[0], np.cumsum(counts)[:-1]]).astype(np.int64)
        owner = np.repeat(np.arange(len(counts)), counts)
        t = (np.arange(len(owner)) - starts[owner]) / np.maximum(counts[owner] - 1, 1)
        dq = q_to - q_from
        dq[:, 2] = self.angle_difference(q_from[:, 2], q_to[:, 2])
        return q_from[owner] + t[:, None] * dq[owner], starts

    def interpolate(self, q_from: np.ndarray, q_to: np.ndarray, t: np.ndarray) -> np.ndarray:
        """Synchronous point-to-point motion: configurations at fractions ``t`` in [0, 1] (linear in joint space)."""
        q_from, q_to = np.asarray(q_from, float), np.asarray(q_to, float)
        t = np.asarray(t, float)[:, None]
        dq = q_to - q_from
        dq[2] = self.angle_difference(q_from[2], q_to[2])
        return q_from + t * dq


#: Tube sets by name: the paper's physical tube and its simulation radii.
TUBES = {
    "paper-physical": dict(r=17.62, Lc=49.5, Ls1=160.0, Ls2=160.0),
    **{f"r{r}": dict(r=float(r), Ls1=160.0, Ls2=160.0) for r in (17, 19, 21, 23)},
}
#: The simulation tube set of the paper.
SIMULATION_SET = ("r17", "r19", "r21", "r23")


def robot_by_name(name: str, **overrides) -> Robot:
    """A robot of the named tube (``paper-physical``, ``r17``, ``r19``, ``r21``, ``r23``)."""
    if name not in TUBES:
        raise VCPPError(f"unknown tube '{name}': choose one of {', '.join(TUBES)} or give «radius» in mm")
    return Robot(name=name, **{**TUBES[name], **overrides})


def robot_with_radius(r: float, **overrides) -> Robot:
    """A simulation tube of curvature radius ``r`` mm (``Lc = r pi``, ``Ls1 = Ls2 = 160``)."""
    return Robot(r=float(r), name=f"r{r:g}", **overrides)


def resolve_robot(tube: str | None = None, radius: float | None = None) -> Robot:
    """The robot a user asked for: a named tube, or a simulation tube by radius (mm), or the default.

    ``tube`` may also be a radius written as ``r<mm>`` (``r18.5``), as studies name tubes."""
    if radius is not None and tube:
        raise VCPPError("give either «radius» or «tube», not both")
    if radius is not None:
        try:
            r = float(radius)
        except (TypeError, ValueError):
            raise VCPPError(f"«radius» must be a number of mm, got {radius!r}") from None
        if not (np.isfinite(r) and r > 0):
            raise VCPPError(f"«radius» must be a positive number of mm, got {radius}")
        return robot_with_radius(r)
    name = tube or DEFAULT_TUBE
    if name in TUBES:
        return robot_by_name(name)
    try:
        return resolve_robot(radius=float(name[1:])) if name[:1] == "r" else robot_by_name(name)
    except ValueError:
        return robot_by_name(name)  # the unknown-tube message


__all__ = ["Robot", "TUBES", "SIMULATION_SET", "robot_by_name", "robot_with_radius", "resolve_robot", "PAPER_WEIGHTS"]
