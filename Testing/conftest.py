"""Shared fixtures: analytic shapes written through independent writers, and the shipped phantoms."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

ROOT = Path(__file__).resolve().parents[1]
PHANTOMS = ROOT / "Resources" / "Phantoms"


def rotation(ax: float, ay: float, az: float) -> np.ndarray:
    cx, sx, cy, sy, cz, sz = np.cos(ax), np.sin(ax), np.cos(ay), np.sin(ay), np.cos(az), np.sin(az)
    rx = np.array([[1, 0, 0], [0, cx, -sx], [0, sx, cx]])
    ry = np.array([[cy, 0, sy], [0, 1, 0], [-sy, 0, cy]])
    rz = np.array([[cz, -sz, 0], [sz, cz, 0], [0, 0, 1]])
    return rz @ ry @ rx


def labelmap_of(inside, spacing, rot, center, half_extent, label=1):
    """An int labelmap of the analytic shape ``inside(ras) -> bool`` on a grid with the given
    axis directions (columns of ``rot``) and spacing, covering ``center +- half_extent`` mm."""
    spacing = np.asarray(spacing, float)
    n = np.ceil(2 * half_extent / spacing).astype(int) + 1
    m = np.eye(4)
    m[:3, :3] = rot * spacing
    m[:3, 3] = np.asarray(center, float) - m[:3, :3] @ ((n - 1) / 2)
    ii, jj, kk = np.meshgrid(*(np.arange(v) for v in n), indexing="ij")
    ras = np.stack([ii, jj, kk], axis=-1) @ m[:3, :3].T + m[:3, 3]
    data = np.where(inside(ras), label, 0).astype(np.int16)
    return data, m


def sphere(center, radius):
    c = np.asarray(center, float)
    return lambda ras: np.linalg.norm(ras - c, axis=-1) <= radius


def ellipsoid(center, axes, rot):
    c = np.asarray(center, float)
    a = np.asarray(axes, float)

    def inside(ras):
        local = (ras - c) @ rot  # coordinates along the ellipsoid's axes
        return np.sum((local / a) ** 2, axis=-1) <= 1.0

    return inside


def write_nrrd_labelmap(path, data, ijk_to_ras, space="left-posterior-superior"):
    """A plain labelmap NRRD written with pynrrd directly (not through VCPP's writer)."""
    import nrrd

    m = np.asarray(ijk_to_ras, float)
    if space == "left-posterior-superior":
        m = np.diag([-1.0, -1.0, 1.0, 1.0]) @ m
    header = {"space": space, "space directions": m[:3, :3].T, "space origin": m[:3, 3], "kinds": ["domain"] * 3}
    nrrd.write(str(path), data, header, index_order="F")


@pytest.fixture(scope="session")
def phantom_paths():
    return {n: (PHANTOMS / f"case{n}.seg.nrrd", PHANTOMS / f"case{n}.trajectory.mrk.json") for n in range(1, 8)}
