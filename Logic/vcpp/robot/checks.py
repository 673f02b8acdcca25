"""Compiled inner loops of the tube-inside and motion checks (numba when present).

These are the hot paths of reachability and planning: for every
configuration, walk the exposed curved tube at ``samples`` evenly spaced
points, map each to the body grid (nearest voxel) and stop at the first point
outside the allowed mask. :mod:`vcpp.reachability` keeps a plain numpy version
of the same check, used without numba and as the tests' second method.
"""

from __future__ import annotations

import numpy as np

from ..jit import HAVE_NUMBA, njit


@njit(cache=True)
def _config_inside(b1, b2, alpha, Ls1, Ls2, Lc, kappa, M, mask, samples, step, z_out):
    l1 = b2 + Ls2
    l2 = b1 - b2 - Ls2 + Ls1 + Lc
    if l1 > z_out + 1e-9:
        return False
    sa, ca = np.sin(alpha), np.cos(alpha)
    ni, nj, nk = mask.shape
    # as many samples as the exposed length needs (at most ``step`` apart), never more than ``samples``
    n = min(samples, int(np.ceil(l2 / step)) + 1)
    if n < 2:
        n = 2
    # the bend angle kappa*s advances by a fixed step: rotate (cos, sin) instead of calling them
    dc, ds = np.cos(kappa * l2 / (n - 1)), np.sin(kappa * l2 / (n - 1))
    c, sn = 1.0, 0.0
    for j in range(n):
        if j:
            c, sn = c * dc - sn * ds, sn * dc + c * ds
        d = (1.0 - c) / kappa
        x, y, z = sa * d, -ca * d, l1 + sn / kappa
        i0 = int(np.rint(M[0, 0] * x + M[0, 1] * y + M[0, 2] * z + M[0, 3]))
        i1 = int(np.rint(M[1, 0] * x + M[1, 1] * y + M[1, 2] * z + M[1, 3]))
        i2 = int(np.rint(M[2, 0] * x + M[2, 1] * y + M[2, 2] * z + M[2, 3]))
        if i0 < 0 or i1 < 0 or i2 < 0 or i0 >= ni or i1 >= nj or i2 >= nk:
            return False
        if not mask[i0, i1, i2]:
            return False
    return True


@njit(cache=True)
def configs_inside(q, Ls1, Ls2, Lc, kappa, M, mask, samples, step, z_out):
    """Per configuration: curved tube inside ``mask`` and outer tube tip not beyond ``z_out``."""
    out = np.empty(q.shape[0], dtype=np.bool_)
    for n in range(q.shape[0]):
        out[n] = _config_inside(q[n, 0], q[n, 1], q[n, 2], Ls1, Ls2, Lc, kappa, M, mask, samples, step, z_out)
    return out


@njit(cache=True)
def path_length(qa, qb, dalpha, counts, Ls1, Ls2, Lc, kappa):
    """Tip path length (mm) of synchronous moves, each sampled at ``counts`` instants (chords summed)."""
    total = 0.0
    for n in range(qa.shape[0]):
        c = counts[n]
        px = py = pz = 0.0
        for t in range(c):
            f = t / (c - 1)
            b1 = qa[n, 0] + f * (qb[n, 0] - qa[n, 0])
            b2 = qa[n, 1] + f * (qb[n, 1] - qa[n, 1])
            a = qa[n, 2] + f * dalpha[n]
            l1 = b2 + Ls2
            l2 = b1 - b2 - Ls2 + Ls1 + Lc
            d = (1.0 - np.cos(kappa * l2)) / kappa
            x, y, z = np.sin(a) * d, -np.cos(a) * d, l1 + np.sin(kappa * l2) / kappa
            if t > 0:
                total += np.sqrt((x - px) ** 2 + (y - py) ** 2 + (z - pz) ** 2)
            px, py, pz = x, y, z
    return total


@njit(cache=True)
def moves_inside(qa, qb, dalpha, counts, Ls1, Ls2, Lc, kappa, M, mask, samples, step, z_out):
    """Per synchronous move: inside at each of its ``counts`` instants but the two ends (valid already)."""
    out = np.empty(qa.shape[0], dtype=np.bool_)
    for n in range(qa.shape[0]):
        ok = True
        c = counts[n]
        for t in range(1, c - 1):
            f = t / (c - 1)
            b1 = qa[n, 0] + f * (qb[n, 0] - qa[n, 0])
            b2 = qa[n, 1] + f * (qb[n, 1] - qa[n, 1])
            a = qa[n, 2] + f * dalpha[n]
            if not _config_inside(b1, b2, a, Ls1, Ls2, Lc, kappa, M, mask, samples, step, z_out):
                ok = False
                break
        out[n] = ok
    return out


__all__ = ["HAVE_NUMBA", "configs_inside", "moves_inside", "path_length"]
