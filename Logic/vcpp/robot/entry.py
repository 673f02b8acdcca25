"""The robot frame in the patient: from the surgeon's trajectory to a 4x4 robot->RAS matrix.

The insertion axis ``+z`` runs from the entry point on the skull toward the
target. The front plate (the robot frame's origin) stands ``standoff`` mm
before the entry point, outside the head, a set-up parameter of the robot.

Roll about the axis: ``alpha = 0`` bends the tip toward the robot's ``-y``
axis, which is chosen as the patient's **anterior** direction projected onto
the plane perpendicular to the axis (or **superior** when the axis is within
10 degrees of anterior-posterior). So with ``alpha = 0`` the curved tube opens
toward the face; ``alpha = pi/2`` turns it toward the robot ``+x`` axis
(``x = y x z``, right-handed).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..errors import VCPPError

ANTERIOR = np.array([0.0, 1.0, 0.0])
SUPERIOR = np.array([0.0, 0.0, 1.0])


def _point(p, what: str) -> np.ndarray:
    a = np.asarray(p, dtype=float).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise VCPPError(f"{what} must be three finite numbers R,A,S in mm, got {p!r}")
    return a


@dataclass(frozen=True)
class EntryFrame:
    """Robot frame placement: entry point (RAS mm), unit direction, front-plate stand-off (mm),
    and the target the user aimed at (RAS mm; ``None`` when only a direction was given)."""

    entry_ras: np.ndarray
    direction: np.ndarray
    standoff: float = 0.0
    target_ras: np.ndarray | None = None

    @property
    def target_z(self) -> float | None:
        """The target's depth along the axis in the robot frame (mm from the front plate)."""
        if self.target_ras is None:
            return None
        return float(self.standoff + (self.target_ras - self.entry_ras) @ self.direction)

    @classmethod
    def from_points(cls, entry_ras, target_ras, standoff: float = 0.0) -> "EntryFrame":
        """From the entry point on the skull and a target point along the trajectory (RAS mm)."""
        e, t = _point(entry_ras, "entry point"), _point(target_ras, "target point")
        v = t - e
        n = np.linalg.norm(v)
        if n < 1e-6:
            raise VCPPError("entry and target points coincide: give a target point along the trajectory")
        f = cls.from_direction(e, v / n, standoff)
        return cls(f.entry_ras, f.direction, f.standoff, t)

    @classmethod
    def from_direction(cls, entry_ras, direction, standoff: float = 0.0) -> "EntryFrame":
        e, d = _point(entry_ras, "entry point"), _point(direction, "direction")
        n = np.linalg.norm(d)
        if n < 1e-9:
            raise VCPPError("the trajectory direction is zero: give a direction or a distinct target")
        if not (np.isfinite(standoff) and standoff >= 0):
            raise VCPPError(f"front-plate stand-off must be >= 0 mm, got {standoff}")
        return cls(e, d / n, float(standoff))

    def robot_to_ras(self) -> np.ndarray:
        """4x4 matrix taking robot-frame points (mm) to RAS mm."""
        z = self.direction
        ref = ANTERIOR if abs(z @ ANTERIOR) < np.cos(np.deg2rad(10)) else SUPERIOR
        minus_y = ref - (ref @ z) * z
        minus_y /= np.linalg.norm(minus_y)
        y = -minus_y
        x = np.cross(y, z)
        m = np.eye(4)
        m[:3, 0], m[:3, 1], m[:3, 2] = x, y, z
        m[:3, 3] = self.entry_ras - self.standoff * z
        return m

    def to_dict(self) -> dict:
        return {"entry_ras": self.entry_ras.tolist(), "direction": self.direction.tolist(), "standoff": self.standoff,
                "target_ras": None if self.target_ras is None else self.target_ras.tolist()}


def transform_points(m: np.ndarray, pts: np.ndarray) -> np.ndarray:
    """Apply a 4x4 matrix to points ``(..., 3)``."""
    pts = np.asarray(pts, float)
    return pts @ m[:3, :3].T + m[:3, 3]
