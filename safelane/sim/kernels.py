"""Compiled kernels (numba) for the simulation's hottest array cores, bit for bit their numpy twins.

A kernel is written here only where one loop over the vehicles replaces dozens of numpy calls on
(lanes x vehicles) arrays, and only with operations whose IEEE results numba and numpy share:
comparisons and one subtraction (no sums, products or library maths, where a compiler may fuse or
call another ``pow``). Numba compiles on first use and caches the machine code beside this module
(or in its user cache where that is read-only), so ``import safelane`` does not pay for it.

:data:`ENABLED` is True where numba imports; the tests run both paths
(``tests/test_fast_sim_vector.py``).
"""

from __future__ import annotations

import importlib.util

import numpy as np

__all__ = ["ENABLED", "lane_neighbours"]

#: Whether :func:`safelane.sim.substep.lane_neighbours` runs the compiled kernel.
ENABLED = importlib.util.find_spec("numba") is not None

_compiled = None


def lane_neighbours(x, y, road, n_veh, sx, sy, hw, min_s, max_s):
    """:func:`safelane.sim.substep.lane_neighbours` (the same arguments and answers), compiled."""
    global _compiled
    if _compiled is None:
        import numba

        _compiled = numba.njit(cache=True, nogil=True)(_lane_neighbours)
    if road is None:
        road = np.zeros(x.size, dtype=np.int64)
    f64 = np.float64
    return _compiled(
        np.ascontiguousarray(x, dtype=f64),
        np.ascontiguousarray(y, dtype=f64),
        np.ascontiguousarray(road, dtype=np.int64),
        int(n_veh),
        *(np.ascontiguousarray(a, dtype=f64) for a in (sx, sy, hw, min_s, max_s)),
    )


def _lane_neighbours(x, y, road, n_veh, sx, sy, hw, min_s, max_s):
    """The stock scan's answers (``Road.neighbour_vehicles``), road by road and lane by lane.

    On lane ``j`` the objects are the items of the query's road with ``|y - sy| <= hw``,
    ``min_s <= s < max_s`` (``s = x - sx``, ``on_lane(margin=1)`` of an axis lane). Walking the
    road's items by x, each lane's objects come in non-decreasing s (the rounding of ``x - sx``
    is monotone), and so do the queries (NaN last). The front of query ``q`` at ``s_q`` is the
    last object in list order (the largest index) among the smallest ``s >= s_q``, ``q`` itself
    skipped; the rear the first (the smallest index) among the largest ``s < s_q``; a NaN
    ``s_q`` has neither. Equal s of unequal x (a rounding tie) fall in one group whatever their
    order, since a group's answer is its smallest or largest index.
    """
    n = x.size
    k = sx.size
    front = np.full((k, n_veh), -1, np.int64)
    rear = np.full((k, n_veh), -1, np.int64)
    order = np.arange(n)
    for a in range(1, n):
        if road[a] < road[a - 1]:  # the simulation's rows come road after road
            order = np.argsort(road, kind="mergesort")
            break
    by_x = np.empty(n, np.int64)
    on_item = np.empty(n, np.int64)
    on_s = np.empty(n, np.float64)
    group_of = np.empty(n, np.int64)
    group_first = np.empty(n, np.int64)
    group_last = np.empty(n, np.int64)
    group_last2 = np.empty(n, np.int64)
    start = 0
    while start < n:
        end = start
        while end < n and road[order[end]] == road[order[start]]:
            end += 1
        # the road's items by x, NaN last: an insertion sort (the lists are nearly in x order)
        for a in range(start, end):
            i = order[a]
            xi = x[i]
            b = a
            while b > start:
                xb = x[by_x[b - 1]]
                if xi < xb or (xb != xb and xi == xi):
                    by_x[b] = by_x[b - 1]
                    b -= 1
                else:
                    break
            by_x[b] = i
        for j in range(k):
            m = 0
            for a in range(start, end):
                i = by_x[a]
                s = x[i] - sx[j]
                if abs(y[i] - sy[j]) <= hw[j] and min_s[j] <= s and max_s[j] > s:
                    on_item[m] = i
                    on_s[m] = s
                    m += 1
            # groups of equal s: their smallest and two largest indices
            n_groups = 0
            a = 0
            while a < m:
                first = on_item[a]
                last = -1
                last2 = -1
                e = a
                while e < m and on_s[e] == on_s[a]:
                    i = on_item[e]
                    if i < first:
                        first = i
                    if i > last:
                        last2 = last
                        last = i
                    elif i > last2:
                        last2 = i
                    group_of[e] = n_groups
                    e += 1
                group_first[n_groups] = first
                group_last[n_groups] = last
                group_last2[n_groups] = last2
                n_groups += 1
                a = e
            p = 0  # the first object with s >= s_q: never moves back along by_x
            for a in range(start, end):
                q = by_x[a]
                if q >= n_veh:
                    continue
                s = x[q] - sx[j]
                if s != s:
                    continue
                while p < m and on_s[p] < s:
                    p += 1
                if p > 0:
                    rear[j, q] = group_first[group_of[p - 1]]
                if p < m:
                    g = group_of[p]
                    if group_last[g] != q:
                        front[j, q] = group_last[g]
                    elif group_last2[g] >= 0:
                        front[j, q] = group_last2[g]
                    elif g + 1 < n_groups:
                        front[j, q] = group_last[g + 1]
        start = end
    return front, rear
