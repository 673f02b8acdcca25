"""The greedy visiting order of VCPP (Section II-C), compiled when numba is present.

Within the current spherical shell the next voxel is the unvisited one of
least cost (Eq. 10) from the current configuration. Exact ties go to the voxel
with the smallest random priority (a permutation drawn from the plan's seed),
so a tie is broken uniformly at random yet the plan is reproducible.

A voxel on the insertion axis has no rotation of its own: the robot keeps its
current alpha there (least actuator change), so its rotation cost is zero and
its recorded alpha is the current one.

:func:`greedy_order` runs the compiled loop (numba) or, without numba, the
same loop in plain Python; both give the same order.
"""

from __future__ import annotations

import numpy as np

from ..jit import njit


TIE_EPS = 1e-9


@njit(cache=True)
def _wrap(a):
    return (a + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True)
def _find(parent, p):
    """Union-find with path halving: the first unvisited position at or after ``p`` (len = none)."""
    while parent[p] != p:
        parent[p] = parent[parent[p]]
        p = parent[p]
    return p


@njit(cache=True)
def _cost(q, alpha, radial, on_axis, cur, j, w1, w2, w3, free_rotation):
    if on_axis[j]:
        rot = 0.0
    else:
        da = q[j, 2] - alpha[cur]
        if free_rotation:
            da = _wrap(da)
        rot = abs(da) * (radial[cur] + radial[j]) * 0.5
    return w1 * abs(q[j, 0] - q[cur, 0]) + w2 * abs(q[j, 1] - q[cur, 1]) + w3 * rot


#: Width (mm of beta1) of the bins of the pruned search.
BIN_MM = 0.5


@njit(cache=True)
def _scan_bin(q, alpha, radial, on_axis, priority, members, key2, right, left, lo, hi, gap_cost, cur,
              w1, w2, w3, free_rotation, best, best_c, best_p, best_pos):
    """Walk one beta1 bin (positions lo..hi-1, sorted by beta2) outward from the current beta2,
    while ``gap_cost + w2 |dbeta2|`` can still reach the best cost; update and return the best."""
    b2 = q[cur, 1]
    pos = lo + np.searchsorted(key2[lo:hi], b2)
    r = _find(right, pos)
    while r < hi and gap_cost + w2 * (key2[r] - b2) <= best_c + TIE_EPS:
        j = members[r]
        c = _cost(q, alpha, radial, on_axis, cur, j, w1, w2, w3, free_rotation)
        if c < best_c - TIE_EPS or (c <= best_c + TIE_EPS and priority[j] < best_p):
            best_c = c if c < best_c - TIE_EPS else min(c, best_c)
            best, best_p, best_pos = j, priority[j], r
        r = _find(right, r + 1)
    l = _find(left, pos)
    while l > lo and gap_cost + w2 * (b2 - key2[l - 1]) <= best_c + TIE_EPS:
        j = members[l - 1]
        c = _cost(q, alpha, radial, on_axis, cur, j, w1, w2, w3, free_rotation)
        if c < best_c - TIE_EPS or (c <= best_c + TIE_EPS and priority[j] < best_p):
            best_c = c if c < best_c - TIE_EPS else min(c, best_c)
            best, best_p, best_pos = j, priority[j], l - 1
        l = _find(left, l - 1)
    return best, best_c, best_p, best_pos


@njit(cache=True)
def _greedy(q, radial, on_axis, shell_order, shell_starts, priority, start, weights, free_rotation):
    """Order of visits (indices into ``q``) and the alpha used at each visited voxel.

    Exact greedy with pruning: since ``cost >= w1 |dbeta1| + w2 |dbeta2|``, the
    members of a shell are binned by beta1 (``BIN_MM``) and sorted by beta2
    within a bin; the search visits bins outward from the current beta1 and
    walks each outward from the current beta2, stopping wherever that bound
    exceeds the best cost found. Two union-find arrays skip visited members.
    The choice is the same as a full scan: least cost, ties (within
    ``TIE_EPS``) to the smallest priority (:func:`greedy_order_reference` is
    that full scan).
    """
    m = q.shape[0]
    visited = np.zeros(m, dtype=np.bool_)
    alpha = q[:, 2].copy()
    order = np.empty(m, dtype=np.int64)
    order[0] = start
    visited[start] = True
    n_out = 1
    cur = start
    w1, w2, w3 = weights[0], weights[1], weights[2]
    for sh in range(len(shell_starts) - 1):
        lo_s, hi_s = shell_starts[sh], shell_starts[sh + 1]
        n = hi_s - lo_s
        if n == 0:
            continue
        members = shell_order[lo_s:hi_s].copy()
        b1min = q[members, 0].min()
        nbins = int((q[members, 0].max() - b1min) / BIN_MM) + 1
        binid = ((q[members, 0] - b1min) / BIN_MM).astype(np.int64)
        # sort by (bin, beta2)
        srt = np.argsort(q[members, 1], kind="mergesort")
        members = members[srt]
        binid = binid[srt]
        srt = np.argsort(binid, kind="mergesort")
        members = members[srt]
        binid = binid[srt]
        key2 = q[members, 1].copy()
        bin_start = np.searchsorted(binid, np.arange(nbins + 1))
        right = np.arange(n + 1)
        left = np.arange(n + 1)
        remaining = 0
        for p in range(n):
            if visited[members[p]]:
                right[p] = p + 1
                left[p + 1] = p
            else:
                remaining += 1
        while remaining > 0:
            b1 = q[cur, 0]
            b0 = int(np.floor((b1 - b1min) / BIN_MM))
            best = -1
            best_c = np.inf
            best_p = 0
            best_pos = -1
            # bins outward from the current beta1: b0, b0 + 1, b0 - 1, b0 + 2, ...
            k = 0
            while True:
                any_in_range = False
                for side in range(2):
                    b = b0 + k if side == 0 else b0 - k
                    if side == 1 and k == 0:
                        continue
                    lo_edge = b1min + b * BIN_MM
                    gap = max(0.0, lo_edge - b1, b1 - (lo_edge + BIN_MM))
                    if w1 * gap > best_c + TIE_EPS:
                        continue
                    any_in_range = True
                    if b < 0 or b >= nbins:
                        continue
                    best, best_c, best_p, best_pos = _scan_bin(
                        q, alpha, radial, on_axis, priority, members, key2, right, left,
                        bin_start[b], bin_start[b + 1], w1 * gap, cur, w1, w2, w3, free_rotation,
                        best, best_c, best_p, best_pos)
                if not any_in_range or (b0 + k >= nbins and b0 - k < 0):
                    break
                k += 1
            visited[best] = True
            right[best_pos] = best_pos + 1
            left[best_pos + 1] = best_pos
            if on_axis[best]:
                alpha[best] = alpha[cur]
            order[n_out] = best
            n_out += 1
            cur = best
            remaining -= 1
    return order[:n_out], alpha


def greedy_order(q: np.ndarray, radial: np.ndarray, on_axis: np.ndarray, shell: np.ndarray, priority: np.ndarray,
                 start: int, weights, free_rotation: bool) -> tuple[np.ndarray, np.ndarray]:
    """Visit order over all voxels (``shell[i]`` is voxel i's shell, visited in increasing order).

    Returns the order (starting with ``start``) and the per-voxel alpha actually used.
    """
    shell = np.asarray(shell, np.int64)
    shell_order = np.argsort(shell, kind="stable").astype(np.int64)
    n_shells = int(shell.max()) + 1 if len(shell) else 0
    shell_starts = np.searchsorted(shell[shell_order], np.arange(n_shells + 1)).astype(np.int64)
    return _greedy(
        np.ascontiguousarray(q, np.float64),
        np.ascontiguousarray(radial, np.float64),
        np.ascontiguousarray(on_axis, np.bool_),
        shell_order,
        shell_starts,
        np.ascontiguousarray(priority, np.int64),
        int(start),
        np.asarray(weights, np.float64),
        bool(free_rotation),
    )


def greedy_order_reference(q, radial, on_axis, shell, priority, start, weights, free_rotation):
    """The same greedy order by a full numpy scan of the shell at every step (slow; the tests' second method)."""
    q = np.asarray(q, float)
    m = len(q)
    visited = np.zeros(m, dtype=bool)
    alpha = q[:, 2].copy()
    order = [int(start)]
    visited[start] = True
    cur = int(start)
    w1, w2, w3 = weights
    for sh in range(int(np.max(shell)) + 1):
        members = np.nonzero(shell == sh)[0]
        while True:
            cand = members[~visited[members]]
            if len(cand) == 0:
                break
            da = q[cand, 2] - alpha[cur]
            if free_rotation:
                da = (da + np.pi) % (2 * np.pi) - np.pi
            rot = np.where(on_axis[cand], 0.0, np.abs(da) * (radial[cur] + radial[cand]) / 2)
            c = w1 * np.abs(q[cand, 0] - q[cur, 0]) + w2 * np.abs(q[cand, 1] - q[cur, 1]) + w3 * rot
            ties = cand[c <= c.min() + TIE_EPS]
            best = int(ties[np.argmin(priority[ties])])
            visited[best] = True
            if on_axis[best]:
                alpha[best] = alpha[cur]
            order.append(best)
            cur = best
    return np.array(order, dtype=np.int64), alpha
