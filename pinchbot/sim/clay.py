"""Volume-conserving plastic clay on a fractional-occupancy voxel grid (compiled kernels).

The clay is a grid of cells (default 2.5 mm) holding the fraction of the cell filled with clay.
A finger moves in sub-steps of at most half a cell. After each sub-step:

1. the finger's fractional coverage of every cell near it is computed from its signed distance;
2. clay that no longer fits in a cell (occupancy > 1 - coverage) is removed there and *pushed
   ahead* along the finger's motion, one cell length at a time, into the first cells with room
   (each parcel is spread over the 8 cells around the point it has reached, with trilinear weights)
   — so a wall the finger closes on moves with it (the push reaches ``max_push_cells`` ahead,
   about a finger's thickness: clay is stiff, not a fluid);
3. what could not be placed (e.g. squeezed between the two fingers, or pressed against the
   stage) flows to the nearest free space: a multi-source Dijkstra search through clay and air,
   never through a finger, below the stage, or into the space the finger has just swept
   (nothing appears behind a moving finger). Distances are Euclidean from the search's seeds, with
   moving up cheaper than sideways and sideways cheaper than down (so a squeezed wall grows
   taller), and the clay fills the nearest cells with a one-cell ramp at the edge of the filled
   region, so its new surface lies at the right distance to within a fraction of a cell.

Steps 2 and 3 avoid every choice that follows the grid's axes (whole-cell targets, stencil
distances, whole-cell fills): the world is then close to rotation-equivariant, which the rotation
augmentation relies on (a demonstration's rotated actions reproduce its rotated states to 1.3-1.5 mm
CD; ``tests/test_data_augmentation_sim.py``, ``benchmarks/bench_sim.py --rotation``).

Volume is conserved exactly (up to float rounding) except where a wall tears (see
``pinchbot.sim.world``). Everything works in a window around the gripper, so a pinch costs a few
milliseconds.
"""

from __future__ import annotations

import heapq

import numpy as np
from numba import njit

# Flow distance weights per cell of displacement: up, sideways, down; and integer cost units per
# weighted cell (the search's resolution).
COST_UP, COST_SIDE, COST_DOWN = 2, 3, 4
COST_QUANTUM = 10


def _neighbours():
    """The 26 neighbour steps of a cell."""
    steps = [
        (di, dj, dk) for di in (-1, 0, 1) for dj in (-1, 0, 1) for dk in (-1, 0, 1) if not di == dj == dk == 0
    ]
    return np.array(steps, dtype=np.int64)


NEIGHBOURS = _neighbours()
FULL = np.float32(0.999)


@njit(cache=True)
def finger_coverage(occ_shape, cov, owner, lo, hi, origin, h, rot, tcp, gap, geom):
    """Fractional coverage of cells lo..hi (exclusive) by the two fingers at opening ``gap``.

    cov (float32 grid) gets coverage in [0, 1]; owner (int8 grid) the finger index (0 convex on
    tool -y, 1 concave on tool +y) or -1. Returns the number of covered cells.
    """
    thick, width, tip, body, sag = geom[0], geom[1], geom[2], geom[3], geom[4]
    half_w = 0.5 * width
    n = 0
    for i in range(lo[0], hi[0]):
        px = origin[0] + (i + 0.5) * h - tcp[0]
        for j in range(lo[1], hi[1]):
            py = origin[1] + (j + 0.5) * h - tcp[1]
            for k in range(lo[2], hi[2]):
                pz = origin[2] + (k + 0.5) * h - tcp[2]
                # tool coordinates q = R^T p
                qx = rot[0, 0] * px + rot[1, 0] * py + rot[2, 0] * pz
                qy = rot[0, 1] * px + rot[1, 1] * py + rot[2, 1] * pz
                qz = rot[0, 2] * px + rot[1, 2] * py + rot[2, 2] * pz
                u = qx / half_w
                bend = sag * (1.0 - u * u) if u * u < 1.0 else 0.0
                dx = abs(qx) - half_w
                dz = max(-body - qz, qz - tip)
                best = 1e9
                who = -1
                for f in range(2):
                    if f == 0:
                        y_lo, y_hi = -0.5 * gap - thick + bend, -0.5 * gap + bend
                    else:
                        y_lo, y_hi = 0.5 * gap + bend, 0.5 * gap + thick + bend
                    dy = max(y_lo - qy, qy - y_hi)
                    ox, oy, oz = max(dx, 0.0), max(dy, 0.0), max(dz, 0.0)
                    sdf = np.sqrt(ox * ox + oy * oy + oz * oz) + min(max(dx, max(dy, dz)), 0.0)
                    if sdf < best:
                        best = sdf
                        who = f
                c = 0.5 - best / h
                if c > 0.0:
                    cov[i, j, k] = min(c, 1.0)
                    owner[i, j, k] = who
                    n += 1
                else:
                    cov[i, j, k] = 0.0
                    owner[i, j, k] = -1
    return n


@njit(cache=True)
def _blocked(cov, swept, lo, hi, i, j, k):
    if i < 0 or j < 0 or k < 0 or i >= cov.shape[0] or j >= cov.shape[1] or k >= cov.shape[2]:
        return True
    # Above the window, over the gripper's footprint, is finger or hand: never clay.
    if k >= hi[2] and lo[0] <= i < hi[0] and lo[1] <= j < hi[1]:
        return True
    if cov[i, j, k] >= FULL:
        return True
    return swept[i, j, k] and cov[i, j, k] <= 0.0


@njit(cache=True)
def push_and_flow(
    occ, cov, owner, swept, visited, dist, source, demand, stamp, lo, hi, origin, h, push_dirs, max_push_cells
):
    """Remove clay that overlaps the fingers in lo..hi, push it ahead, flow the rest to free space.

    push_dirs (2, 3): the motion direction (unit, world) of finger 0 and finger 1 in this sub-step.
    swept (bool grid) marks cells a finger covered earlier in this motion; updated here.
    visited, dist (int32), source (int64), demand (float32), flat with one entry per cell, and stamp:
    scratch.
    All pushed parcels advance together one cell length at a time and share a contested cell's room in
    proportion to what they bring, so the result does not depend on the grid's index order.
    Returns (volume moved [cells], volume that found no place [cells]).
    """
    nx, ny, nz = occ.shape
    src_pos = []
    src_dir = []
    src_ex = []
    src_last = []
    moved = 0.0
    for i in range(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            for k in range(lo[2], hi[2]):
                c = cov[i, j, k]
                if c <= 0.0:
                    continue
                cap = 1.0 - c
                excess = occ[i, j, k] - cap
                if excess <= 1e-7:
                    continue
                occ[i, j, k] = cap
                moved += excess
                f = owner[i, j, k]
                src_pos.append(
                    (origin[0] + (i + 0.5) * h, origin[1] + (j + 0.5) * h, origin[2] + (k + 0.5) * h)
                )
                src_dir.append((push_dirs[f, 0], push_dirs[f, 1], push_dirs[f, 2]))
                src_ex.append(excess)
                src_last.append(i * ny * nz + j * nz + k)
    n = len(src_ex)
    ex = np.array(src_ex) if n > 0 else np.zeros(0)
    last = np.array(src_last, dtype=np.int64) if n > 0 else np.zeros(0, dtype=np.int64)
    stopped = np.zeros(n, dtype=np.bool_)
    target = np.full((n, 8), -1, dtype=np.int64)
    weight = np.zeros((n, 8))
    for m in range(1, max_push_cells + 1):
        for s in range(n):
            target[s, :] = -1
            if stopped[s] or ex[s] <= 1e-9:
                continue
            # The parcel's point m cells ahead, spread over the 8 cells around it (trilinear weights),
            # so that where it lands does not depend on how the motion is oriented to the grid.
            x0, y0, z0 = src_pos[s]
            ux, uy, uz = src_dir[s]
            gx = (x0 + ux * m * h - origin[0]) / h - 0.5
            gy = (y0 + uy * m * h - origin[1]) / h - 0.5
            gz = (z0 + uz * m * h - origin[2]) / h - 0.5
            bi, bj, bk = int(np.floor(gx)), int(np.floor(gy)), int(np.floor(gz))
            fx, fy, fz = gx - bi, gy - bj, gz - bk
            open_w = 0.0
            best_w = -1.0
            for c in range(8):
                ci, cj, ck = bi + (c >> 2), bj + ((c >> 1) & 1), bk + (c & 1)
                w = (
                    (fx if c >> 2 else 1.0 - fx)
                    * (fy if (c >> 1) & 1 else 1.0 - fy)
                    * (fz if c & 1 else 1.0 - fz)
                )
                if w <= 0.0 or _blocked(cov, swept, lo, hi, ci, cj, ck):
                    continue
                t = ci * ny * nz + cj * nz + ck
                target[s, c] = t
                weight[s, c] = w
                open_w += w
                if w > best_w:
                    best_w = w
                    last[s] = t
            if open_w < 0.5:  # mostly inside a finger or swept space: the push stops here
                stopped[s] = True
                target[s, :] = -1
                continue
            for c in range(8):
                if target[s, c] >= 0:
                    weight[s, c] /= open_w
                    demand[target[s, c]] += ex[s] * weight[s, c]
        for s in range(n):
            put = 0.0
            for c in range(8):
                t = target[s, c]
                if t < 0:
                    continue
                if demand[t] >= 0.0:
                    # first parcel at this cell: the cell's share of the room, from the room before this step
                    i, j, k = t // (ny * nz), (t // nz) % ny, t % nz
                    room = max(1.0 - cov[i, j, k] - occ[i, j, k], 0.0)
                    demand[t] = -1.0 - min(room / demand[t], 1.0) if demand[t] > 0.0 else -1.0
                p_c = ex[s] * weight[s, c] * (-1.0 - demand[t])
                occ.flat[t] += p_c
                put += p_c
            ex[s] -= put
        for s in range(n):
            for c in range(8):
                if target[s, c] >= 0:
                    demand[target[s, c]] = 0.0
    seeds = [0]
    seeds.pop()
    pool = 0.0
    for s in range(n):
        if ex[s] > 1e-9:
            seeds.append(last[s])
            pool += ex[s]
    lost = 0.0
    if pool > 0.0:
        lost = _flow_to_free_space(occ, cov, swept, visited, dist, source, stamp, lo, hi, seeds, pool)
    for i in range(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            for k in range(lo[2], hi[2]):
                if cov[i, j, k] > 0.0:
                    swept[i, j, k] = True
    return moved, lost


@njit(cache=True)
def _euclid_cost(di, dj, dk):
    """Search cost of the displacement (di, dj, dk) cells: Euclidean with the vertical weighted
    (up cheaper than sideways, down dearest), in units of COST_QUANTUM."""
    vz = COST_UP if dk > 0 else COST_DOWN
    d2 = COST_SIDE * COST_SIDE * (di * di + dj * dj) + vz * vz * dk * dk
    return int(np.sqrt(d2) * COST_QUANTUM + 0.5)


@njit(cache=True)
def _flow_to_free_space(occ, cov, swept, visited, dist, source, stamp, lo, hi, seeds, pool):
    """Place ``pool`` [cells] in the free space nearest to ``seeds``; returns what found no place.

    A multi-source Dijkstra search spreads through the 26 neighbours, but a cell's distance is the
    weighted Euclidean length of its displacement from the seed its path started at (``source``),
    not the sum of the steps' costs (a stencil metric is up to 8 % off between the stencil's
    directions). The clay then fills the ball ``distance < r`` with a one-cell linear ramp at its
    edge (cells with room get ``room * clamp(0.5 + (r - distance) / ramp, 0, 1)``, ramp = one
    sideways cell), ``r`` chosen so that exactly ``pool`` is placed. Filling whole cells
    nearest-first instead leaves a staircase whose steps sit wherever the grid's cells are, so the
    deposit (and the bowl) would depend on how the pinch is oriented to the grid; the ramp puts the
    clay's surface (occupancy 0.5) at distance ``r`` to within a fraction of a cell, in any
    orientation.
    """
    nx, ny, nz = occ.shape
    heap = [(0, seeds[0])]
    heap.pop()
    for s in seeds:
        if visited[s] != stamp:
            visited[s] = stamp
            dist[s] = 0
            source[s] = s
            heapq.heappush(heap, (0, s))
    ramp = COST_SIDE * COST_QUANTUM
    cand = [seeds[0]]
    cand.pop()
    cand_d = [0.0]
    cand_d.pop()
    cand_room = [0.0]
    cand_room.pop()
    total = 0.0
    r0 = -1
    budget = 400000
    level = [seeds[0]]
    while len(heap) > 0 and budget > 0:
        cost = heap[0][0]
        if r0 >= 0 and cost > r0 + ramp:
            break
        level.clear()
        while len(heap) > 0 and heap[0][0] == cost:
            c0, idx = heapq.heappop(heap)
            if dist[idx] == c0:
                level.append(idx)
                dist[idx] = -1  # settled
        budget -= len(level)
        for idx in level:
            i, j, k = idx // (ny * nz), (idx // nz) % ny, idx % nz
            if not _blocked(cov, swept, lo, hi, i, j, k):
                room = max(1.0 - cov[i, j, k] - occ[i, j, k], 0.0)
                if room > 0.0:
                    cand.append(idx)
                    cand_d.append(float(cost))
                    cand_room.append(room)
                    total += room
        if r0 < 0 and total >= pool:
            r0 = cost
        for idx in level:
            i, j, k = idx // (ny * nz), (idx // nz) % ny, idx % nz
            src = source[idx]
            si, sj, sk = src // (ny * nz), (src // nz) % ny, src % nz
            for nb in range(26):
                a, b, c = i + NEIGHBOURS[nb, 0], j + NEIGHBOURS[nb, 1], k + NEIGHBOURS[nb, 2]
                if _blocked(cov, swept, lo, hi, a, b, c):
                    continue
                nidx = a * ny * nz + b * nz + c
                new_cost = max(_euclid_cost(a - si, b - sj, c - sk), cost)
                if visited[nidx] != stamp or dist[nidx] > new_cost:
                    visited[nidx] = stamp
                    dist[nidx] = new_cost
                    source[nidx] = src
                    heapq.heappush(heap, (new_cost, nidx))
    n = len(cand)
    if r0 < 0:  # not enough room within reach: fill everything found
        for m in range(n):
            occ.flat[cand[m]] += cand_room[m]
        return max(pool - total, 0.0)
    # Bisection for r: the placed volume grows monotonically with r; at r0 + ramp / 2 every cell
    # nearer than r0 is full, which already holds the pool.
    r_lo, r_hi = -float(ramp), r0 + 0.5 * ramp
    for _ in range(50):
        r = 0.5 * (r_lo + r_hi)
        placed = 0.0
        for m in range(n):
            placed += cand_room[m] * min(max(0.5 + (r - cand_d[m]) / ramp, 0.0), 1.0)
        if placed < pool:
            r_lo = r
        else:
            r_hi = r
    fills = np.empty(n)
    placed = 0.0
    for m in range(n):
        fills[m] = cand_room[m] * min(max(0.5 + (r_hi - cand_d[m]) / ramp, 0.0), 1.0)
        placed += fills[m]
    scale = pool / placed if placed > 0.0 else 0.0
    for m in range(n):
        occ.flat[cand[m]] += fills[m] * scale
    return 0.0


def cylinder_occupancy(shape, origin, h, centre_xy, radius_m, height_m, supersample: int = 4) -> np.ndarray:
    """Fractional occupancy (float32 grid) of a solid upright cylinder standing on the grid floor."""
    s = supersample
    offs = (np.arange(s) + 0.5) / s
    xs = origin[0] + (np.arange(shape[0])[:, None] + offs[None, :]).ravel() * h
    ys = origin[1] + (np.arange(shape[1])[:, None] + offs[None, :]).ravel() * h
    inside = ((xs[:, None] - centre_xy[0]) ** 2 + (ys[None, :] - centre_xy[1]) ** 2) <= radius_m**2
    frac_xy = inside.reshape(shape[0], s, shape[1], s).mean(axis=(1, 3))
    z_lo = np.arange(shape[2]) * h
    frac_z = np.clip((height_m - z_lo) / h, 0.0, 1.0)
    return (frac_xy[:, :, None] * frac_z[None, None, :]).astype(np.float32)
