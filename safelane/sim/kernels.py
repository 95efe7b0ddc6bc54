"""Compiled kernels (numba) for the simulation's hottest array cores.

A kernel is written here only where one loop over the vehicles replaces dozens of numpy calls on
(lanes x vehicles) or (pairs) arrays, and only where numba cannot change a result:

- :func:`lane_neighbours` and :func:`closest_lanes` use only comparisons, additions and
  subtractions (no product a compiler could fuse into a multiply-add), whose IEEE results numba
  and numpy share: the same answers as their numpy twins, bit for bit;
- :func:`collision_candidates` is the collision broad phase, a conservative filter: its margins
  (``safelane.sim.road``: 1e-9 relative, 1e-6 m) dwarf the last-bit differences a compiled
  ``sin``/``cos`` or sum may have, and the pairs it keeps get the stock ``handle_collisions``.

Numba compiles on first use and caches the machine code beside this module (or in its user cache
where that is read-only), so ``import safelane`` does not pay for it. :data:`ENABLED` is True where
numba imports; the tests run both paths (``tests/test_fast_sim_vector.py``,
``tests/test_fast_sim_traffic.py``).
"""

from __future__ import annotations

import importlib.util

import numpy as np

__all__ = ["ENABLED", "closest_lanes", "collision_candidates", "lane_neighbours", "load"]

#: Whether the simulation runs these kernels (numba imports) rather than their numpy twins.
ENABLED = importlib.util.find_spec("numba") is not None

_compiled: dict = {}


def _kernel(f):
    """``f`` compiled by numba (once per process; the machine code is cached on disk)."""
    if f not in _compiled:
        import numba

        _compiled[f] = numba.njit(cache=True, nogil=True)(f)
    return _compiled[f]


def load() -> None:
    """Compile every kernel now (or read it from the disk cache: ~1 s with numba's import), e.g.
    in a process that forks workers, so that they do not each pay it."""
    if ENABLED:
        one = np.zeros(1)
        lane_neighbours(one, one, None, 1, one, one, one, one, one)
        collision_candidates(one, one, np.zeros(1, np.int64), *[one] * 5, 0.1, 0.0, 0.0, 0.0)
        closest_lanes(one, one, one, one, one, one)


def lane_neighbours(x, y, road, n_veh, sx, sy, hw, min_s, max_s):
    """:func:`safelane.sim.substep.lane_neighbours` (the same arguments and answers), compiled."""
    if road is None:
        road = np.zeros(x.size, dtype=np.int64)
    f64 = np.float64
    return _kernel(_lane_neighbours)(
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


def collision_candidates(
    x, y, road, speed, diagonal, heading, half_len, half_wid, dt, rel_margin, abs_margin, sep_margin
):
    """The pairs ``(i, j)``, ``i < j`` of one road, sorted by ``i`` then ``j``, that the broad
    phases of ``safelane.sim.traffic._close_pairs`` keep: near along x, then the spherical
    pre-check (:func:`safelane.sim.road.pairs_close`), then not surely separated
    (:func:`safelane.sim.road.separated_pairs`). Every value must be finite."""
    f64 = np.float64
    return _kernel(_collision_candidates)(
        *(np.ascontiguousarray(a, dtype=f64) for a in (x, y)),
        np.ascontiguousarray(road, dtype=np.int64),
        *(
            np.ascontiguousarray(a, dtype=f64)
            for a in (speed, diagonal, heading, half_len, half_wid)
        ),
        float(dt),
        float(rel_margin),
        float(abs_margin),
        float(sep_margin),
    )


def _collision_candidates(
    x, y, road, speed, diagonal, heading, half_len, half_wid, dt, rel_margin, abs_margin, sep_margin
):
    """Sweep each road's vehicles by x (an insertion sort: nearly sorted lists); a pair further
    apart along x than any pre-check radius (``limit``) cannot pass it. The two tests are those
    of ``road.py``, expression for expression."""
    n = x.size
    reach = 0.0
    top = 0.0
    for i in range(n):
        if i == 0 or diagonal[i] > reach:
            reach = diagonal[i]
        if speed[i] * dt > top:
            top = speed[i] * dt
    limit = 1.01 * (reach + top) + 1.0  # far above the pre-check's own margins
    by_x = np.empty(n, np.int64)
    first = np.empty(0, np.int64)
    second = np.empty(0, np.int64)
    pairs_i = []
    pairs_j = []
    start = 0
    while start < n:
        end = start
        while end < n and road[end] == road[start]:
            end += 1
        for a in range(start, end):
            xa = x[a]
            b = a
            while b > start and xa < x[by_x[b - 1]]:
                by_x[b] = by_x[b - 1]
                b -= 1
            by_x[b] = a
        for a in range(start, end):
            p = by_x[a]
            for c in range(a + 1, end):
                q = by_x[c]
                if x[q] - x[p] > limit:
                    break
                i = min(p, q)
                j = max(p, q)
                dx = x[i] - x[j]
                dy = y[i] - y[j]
                radius = (diagonal[i] + diagonal[j]) / 2 + speed[i] * dt
                bound = max(radius, 0.0) * (1.0 + rel_margin) + abs_margin
                if not dx * dx + dy * dy <= bound * bound:
                    continue
                ca = np.cos(heading[i])
                sa = np.sin(heading[i])
                cb = np.cos(heading[j])
                sb = np.sin(heading[j])
                dx = x[j] - x[i]
                dy = y[j] - y[i]
                sd = abs(np.sin(heading[j] - heading[i]))
                cd = abs(np.cos(heading[j] - heading[i]))
                rvx = (speed[i] * ca - speed[j] * cb) * dt
                rvy = (speed[i] * sa - speed[j] * sb) * dt
                la = half_len[i]
                wa = half_wid[i]
                lb = half_len[j]
                wb = half_wid[j]
                gap_lat = (
                    abs(ca * dy - sa * dx) - wa - (lb * sd + wb * cd) - abs(ca * rvy - sa * rvx)
                )
                gap_lon = (
                    abs(ca * dx + sa * dy) - la - (lb * cd + wb * sd) - abs(ca * rvx + sa * rvy)
                )
                tol = sep_margin + rel_margin * ((abs(x[i]) + abs(y[i])) + (abs(x[j]) + abs(y[j])))
                sizes_ok = la > 0 and wa > 0 and lb > 0 and wb > 0
                if sizes_ok and (gap_lat > tol or gap_lon > tol):
                    continue
                pairs_i.append(i)
                pairs_j.append(j)
        start = end
    m = len(pairs_i)
    if m:
        first = np.empty(m, np.int64)
        second = np.empty(m, np.int64)
        for c in range(m):
            first[c] = pairs_i[c]
            second[c] = pairs_j[c]
        key = first * n + second
        order = np.argsort(key)
        first = first[order]
        second = second[order]
    return first, second


def closest_lanes(x, y, angle, sx, sy, length):
    """``(best, bad)`` of :func:`safelane.sim.substep.closest_lanes` from the rows' heading
    distance ``angle`` (computed there: it needs the float remainder): per row, the first lane
    of the smallest ``|y - sy| + max(s - length, 0) + max(0 - s, 0) + angle`` (``s = x - sx``),
    and whether a distance is NaN (then ``best`` is not meaningful)."""
    f64 = np.float64
    return _kernel(_closest_lanes)(
        *(np.ascontiguousarray(a, dtype=f64) for a in (x, y, angle, sx, sy, length))
    )


def _closest_lanes(x, y, angle, sx, sy, length):
    """``np.argmin`` of the stock distances, summed in the stock order."""
    n = x.size
    best = np.zeros(n, np.int64)
    bad = np.zeros(n, np.bool_)
    for i in range(n):
        low = np.inf
        first = True
        for j in range(sx.size):
            s = x[i] - sx[j]
            past = s - length[j]
            before = 0.0 - s
            d = abs(y[i] - sy[j])
            d = d + (0.0 if past < 0 else past)
            d = d + (0.0 if before < 0 else before)
            d = d + angle[i]
            if d != d:
                bad[i] = True
            elif first or d < low:
                low = d
                best[i] = j
                first = False
    return best, bad
