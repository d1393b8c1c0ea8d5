"""Where squeezed clay goes: the flow to the nearest free space (compiled kernels for ``clay``).

Clay that a finger cannot push ahead flows to the free space nearest to where it was squeezed out:
a multi-source Dijkstra search through clay and air, never through a finger, below the stage, or
into the space the finger has just swept. A cell's distance is the weighted Euclidean length of its
displacement from the seed its path started at (moving up cheaper than sideways, sideways cheaper
than down), quantised to integer cost units, and the clay fills the nearest cells with a one-cell
ramp at the edge of the filled region (see ``flow_to_free_space``).

Because costs are small integers (at most a few thousand on the default grid), the search keeps its
frontier in one bucket per cost (Dial's algorithm) instead of a binary heap: a whole cost level is
taken at once and settled in ascending cell index, exactly the order in which a heap of
``(cost, index)`` pairs pops it, so the result is the heap search's, bit for bit, at a fraction of
the cost.
"""

from __future__ import annotations

import numpy as np
from numba import njit

# Flow distance weights per cell of displacement: up, sideways, down; and integer cost units per
# weighted cell (the search's resolution).
COST_UP, COST_SIDE, COST_DOWN = 2, 3, 4
COST_QUANTUM = 10
FULL = np.float32(0.999)
# The search stops after settling this many cells (a bound that a pinch's flow never reaches).
SEARCH_BUDGET_CELLS = 400000


def _neighbours():
    """The 26 neighbour steps of a cell."""
    steps = [
        (di, dj, dk) for di in (-1, 0, 1) for dj in (-1, 0, 1) for dk in (-1, 0, 1) if not di == dj == dk == 0
    ]
    return np.array(steps, dtype=np.int64)


NEIGHBOURS = _neighbours()


def n_cost_buckets(shape) -> int:
    """How many search costs a grid of ``shape`` cells can have (0 to that of the longest
    displacement, downwards: an upper bound)."""
    return int(_euclid_cost(shape[0], shape[1], -shape[2])) + 1


@njit(cache=True)
def off_limits(i, j, k, shape, window):
    """Whether cell (i, j, k) is outside the grid of ``shape`` or above the gripper's index box
    ``window`` = (lo_i, lo_j, hi_i, hi_j, hi_k) over its footprint (finger or hand: never clay)."""
    if i < 0 or j < 0 or k < 0 or i >= shape[0] or j >= shape[1] or k >= shape[2]:
        return True
    return k >= window[4] and window[0] <= i < window[2] and window[1] <= j < window[3]


@njit(cache=True)
def closed(cov_c, swept_c):
    """Whether a grid cell of finger coverage ``cov_c`` and swept mark ``swept_c`` is closed to clay:
    (almost) all finger, or swept by a finger earlier in this motion and not covered now."""
    return cov_c >= FULL or (swept_c and cov_c <= 0.0)


@njit(cache=True)
def _euclid_cost(di, dj, dk):
    """Search cost of the displacement (di, dj, dk) cells: Euclidean with the vertical weighted
    (up cheaper than sideways, down dearest), in units of COST_QUANTUM."""
    vz = COST_UP if dk > 0 else COST_DOWN
    d2 = COST_SIDE * COST_SIDE * (di * di + dj * dj) + vz * vz * dk * dk
    return int(np.sqrt(d2) * COST_QUANTUM + 0.5)


@njit(cache=True)
def _grow(a, n):
    """``a`` with room for at least n entries (doubled; the first len(a) entries kept)."""
    if n <= len(a):
        return a
    b = np.empty(max(2 * len(a), n), dtype=a.dtype)
    b[: len(a)] = a
    return b


@njit(cache=True)
def flow_to_free_space(occ, cov, swept, visited, dist, source, buckets, stamp, lo, hi, seeds, pool):
    """Place ``pool`` [cells] of clay in the free space nearest to ``seeds`` (flat cell indices);
    returns what found no place [cells].

    visited, dist (int32), source (int64): flat scratch with one entry per cell, valid where
    ``visited == stamp``; buckets (int64, ``n_cost_buckets(shape)`` entries, all -1): the head of
    each cost's list, left all -1 again.

    A cell's distance is the weighted Euclidean length of its displacement from the seed its path
    started at (``source``), not the sum of the steps' costs (a stencil metric is up to 8 % off
    between the stencil's directions). The clay then fills the ball ``distance < r`` with a one-cell
    linear ramp at its edge (cells with room get ``room * clamp(0.5 + (r - distance) / ramp, 0, 1)``,
    ramp = one sideways cell), ``r`` chosen so that exactly ``pool`` is placed. Filling whole cells
    nearest-first instead leaves a staircase whose steps sit wherever the grid's cells are, so the
    deposit (and the bowl) would depend on how the pinch is oriented to the grid; the ramp puts the
    clay's surface (occupancy 0.5) at distance ``r`` to within a fraction of a cell, in any
    orientation.
    """
    nx, ny, nz = occ.shape
    shape = (nx, ny, nz)
    window = (lo[0], lo[1], hi[0], hi[1], hi[2])
    occ_flat, cov_flat, swept_flat = occ.reshape(-1), cov.reshape(-1), swept.reshape(-1)
    offsets = NEIGHBOURS[:, 0] * (ny * nz) + NEIGHBOURS[:, 1] * nz + NEIGHBOURS[:, 2]  # flat index steps
    # Frontier entries: cell index and the next entry of the same cost (-1 ends a list).
    entry_cell = np.empty(4096, dtype=np.int64)
    entry_next = np.empty(4096, dtype=np.int64)
    n_entries = 0
    n_live = 0
    for s in seeds:
        if visited[s] != stamp:
            visited[s] = stamp
            dist[s] = 0
            source[s] = s
            if n_entries >= len(entry_cell):
                entry_cell = _grow(entry_cell, n_entries + 1)
                entry_next = _grow(entry_next, n_entries + 1)
            entry_cell[n_entries] = s
            entry_next[n_entries] = buckets[0]
            buckets[0] = n_entries
            n_entries += 1
            n_live += 1
    ramp = COST_SIDE * COST_QUANTUM
    cand = np.empty(1024, dtype=np.int64)
    cand_d = np.empty(1024)
    cand_room = np.empty(1024)
    n_cand = 0
    total = 0.0
    r0 = -1
    budget = SEARCH_BUDGET_CELLS
    level = np.empty(256, dtype=np.int64)
    cost = 0
    while n_live > 0 and budget > 0:
        while buckets[cost] < 0:
            cost += 1
        if r0 >= 0 and cost > r0 + ramp:
            break
        # Take this cost's whole list (entries pushed while it is expanded form the next level).
        n_level = 0
        e = buckets[cost]
        buckets[cost] = -1
        while e >= 0:
            if n_level >= len(level):
                level = _grow(level, n_level + 1)
            level[n_level] = entry_cell[e]
            n_level += 1
            n_live -= 1
            e = entry_next[e]
        level[:n_level].sort()
        n_settled = 0
        for m in range(n_level):
            idx = level[m]
            if dist[idx] == cost:  # a live entry (not superseded by a cheaper one); duplicates fail here
                level[n_settled] = idx
                n_settled += 1
                dist[idx] = -1  # settled
        budget -= n_settled
        for m in range(n_settled):
            idx = level[m]
            i, j, k = idx // (ny * nz), (idx // nz) % ny, idx % nz
            if not (off_limits(i, j, k, shape, window) or closed(cov_flat[idx], swept_flat[idx])):
                room = max(1.0 - cov_flat[idx] - occ_flat[idx], 0.0)
                if room > 0.0:
                    if n_cand >= len(cand):
                        cand = _grow(cand, n_cand + 1)
                        cand_d = _grow(cand_d, n_cand + 1)
                        cand_room = _grow(cand_room, n_cand + 1)
                    cand[n_cand] = idx
                    cand_d[n_cand] = float(cost)
                    cand_room[n_cand] = room
                    n_cand += 1
                    total += room
        if r0 < 0 and total >= pool:
            r0 = cost
        for m in range(n_settled):
            idx = level[m]
            i, j, k = idx // (ny * nz), (idx // nz) % ny, idx % nz
            src = source[idx]
            si, sj, sk = src // (ny * nz), (src // nz) % ny, src % nz
            # Away from the grid's faces and below the gripper's box no neighbour is off limits.
            inside = 0 < i < nx - 1 and 0 < j < ny - 1 and 0 < k < min(nz, window[4]) - 1
            for nb in range(26):
                a, b, c = i + NEIGHBOURS[nb, 0], j + NEIGHBOURS[nb, 1], k + NEIGHBOURS[nb, 2]
                if not inside and off_limits(a, b, c, shape, window):
                    continue
                nidx = idx + offsets[nb]
                if visited[nidx] == stamp and dist[nidx] <= cost:
                    continue  # settled, or already as near: the step cannot improve it
                if closed(cov_flat[nidx], swept_flat[nidx]):
                    continue
                new_cost = max(_euclid_cost(a - si, b - sj, c - sk), cost)
                if visited[nidx] != stamp or dist[nidx] > new_cost:
                    visited[nidx] = stamp
                    dist[nidx] = new_cost
                    source[nidx] = src
                    if n_entries >= len(entry_cell):
                        entry_cell = _grow(entry_cell, n_entries + 1)
                        entry_next = _grow(entry_next, n_entries + 1)
                    entry_cell[n_entries] = nidx
                    entry_next[n_entries] = buckets[new_cost]
                    buckets[new_cost] = n_entries
                    n_entries += 1
                    n_live += 1
    buckets[:] = -1
    if r0 < 0:  # not enough room within reach: fill everything found
        for m in range(n_cand):
            occ_flat[cand[m]] += cand_room[m]
        return max(pool - total, 0.0)
    # Bisection for r: the placed volume grows monotonically with r; at r0 + ramp / 2 every cell
    # nearer than r0 is full, which already holds the pool.
    r_lo, r_hi = -float(ramp), r0 + 0.5 * ramp
    for _ in range(50):
        r = 0.5 * (r_lo + r_hi)
        placed = 0.0
        for m in range(n_cand):
            placed += cand_room[m] * min(max(0.5 + (r - cand_d[m]) / ramp, 0.0), 1.0)
        if placed < pool:
            r_lo = r
        else:
            r_hi = r
    fills = np.empty(n_cand)
    placed = 0.0
    for m in range(n_cand):
        fills[m] = cand_room[m] * min(max(0.5 + (r_hi - cand_d[m]) / ramp, 0.0), 1.0)
        placed += fills[m]
    scale = pool / placed if placed > 0.0 else 0.0
    for m in range(n_cand):
        occ_flat[cand[m]] += fills[m] * scale
    return 0.0
