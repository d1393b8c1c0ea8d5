"""Volume-conserving plastic clay on a fractional-occupancy voxel grid (compiled kernels).

The clay is a grid of cells (default 2.5 mm) holding the fraction of the cell filled with clay.
A finger moves in sub-steps of at most half a cell. After each sub-step:

1. the finger's fractional coverage of every cell near it is computed from its signed distance;
2. clay that no longer fits in a cell (occupancy > 1 - coverage) is removed there and *pushed
   ahead* along the finger's motion, cell by cell, into the first cells with room — so a wall the
   finger closes on moves with it (the push reaches ``max_push_cells`` ahead, about a finger's
   thickness: clay is stiff, not a fluid);
3. what could not be placed (e.g. squeezed between the two fingers, or pressed against the
   stage) flows to the nearest free space: a multi-source Dijkstra search through clay and air,
   never through a finger, below the stage, or into the space the finger has just swept
   (nothing appears behind a moving finger). The search steps to all 26 neighbours with a
   near-Euclidean cost, so no horizontal direction is preferred; moving up is cheaper than
   sideways, sideways cheaper than down, so a squeezed wall grows taller.

Volume is conserved exactly (up to float rounding) except where a wall tears (see
``pinchbot.sim.world``). Everything works in a window around the gripper, so a pinch costs a few
milliseconds.
"""

from __future__ import annotations

import heapq

import numpy as np
from numba import njit

# Search costs per unit step: up, sideways, down.
COST_UP, COST_SIDE, COST_DOWN = 2, 3, 4


def _neighbour_costs():
    """The 26 neighbour steps and their integer costs: a near-Euclidean metric (so the flow has no
    preferred horizontal direction) that is cheaper upwards than sideways, and dearest downwards."""
    steps, costs = [], []
    for di in (-1, 0, 1):
        for dj in (-1, 0, 1):
            for dk in (-1, 0, 1):
                if di == dj == dk == 0:
                    continue
                vz = COST_UP if dk > 0 else COST_DOWN
                steps.append((di, dj, dk))
                costs.append(int(round(10 * np.sqrt(COST_SIDE**2 * (di * di + dj * dj) + (vz * dk) ** 2))))
    return np.array(steps, dtype=np.int64), np.array(costs, dtype=np.int64)


NEIGHBOURS, NEIGHBOUR_COST = _neighbour_costs()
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
    occ, cov, owner, swept, visited, dist, demand, stamp, lo, hi, origin, h, push_dirs, max_push_cells
):
    """Remove clay that overlaps the fingers in lo..hi, push it ahead, flow the rest to free space.

    push_dirs (2, 3): the motion direction (unit, world) of finger 0 and finger 1 in this sub-step.
    swept (bool grid) marks cells a finger covered earlier in this motion; updated here.
    visited, dist (int32), demand (float32), flat with one entry per cell, and stamp: scratch.
    All pushed parcels advance together one cell at a time and share a contested cell's room in
    proportion to what they carry, so the result does not depend on the grid's index order.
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
    target = np.full(n, -1, dtype=np.int64)
    for m in range(1, max_push_cells + 1):
        for s in range(n):
            target[s] = -1
            if stopped[s] or ex[s] <= 1e-9:
                continue
            x0, y0, z0 = src_pos[s]
            ux, uy, uz = src_dir[s]
            ci = int(np.floor((x0 + ux * m * h - origin[0]) / h))
            cj = int(np.floor((y0 + uy * m * h - origin[1]) / h))
            ck = int(np.floor((z0 + uz * m * h - origin[2]) / h))
            if _blocked(cov, swept, lo, hi, ci, cj, ck):
                stopped[s] = True
                continue
            t = ci * ny * nz + cj * nz + ck
            target[s] = t
            last[s] = t
            demand[t] += ex[s]
        for s in range(n):
            t = target[s]
            if t < 0:
                continue
            if demand[t] >= 0.0:
                # first parcel at this cell: its share of the room, from the room before this step
                i, j, k = t // (ny * nz), (t // nz) % ny, t % nz
                room = max(1.0 - cov[i, j, k] - occ[i, j, k], 0.0)
                demand[t] = -1.0 - min(room / demand[t], 1.0)
            share = -1.0 - demand[t]
            put = ex[s] * share
            occ.flat[t] += put
            ex[s] -= put
        for s in range(n):
            if target[s] >= 0:
                demand[target[s]] = 0.0
    seeds = [0]
    seeds.pop()
    pool = 0.0
    for s in range(n):
        if ex[s] > 1e-9:
            seeds.append(last[s])
            pool += ex[s]
    lost = 0.0
    if pool > 0.0:
        lost = _flow_to_free_space(occ, cov, swept, visited, dist, stamp, lo, hi, seeds, pool)
    for i in range(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            for k in range(lo[2], hi[2]):
                if cov[i, j, k] > 0.0:
                    swept[i, j, k] = True
    return moved, lost


@njit(cache=True)
def _flow_to_free_space(occ, cov, swept, visited, dist, stamp, lo, hi, seeds, pool):
    """Multi-source Dijkstra from ``seeds``: fill the nearest cells with room until ``pool`` is placed.

    Cells at the same search cost are filled together, in proportion to their room, so the result
    does not depend on the grid's index order (this keeps the clay close to rotation-equivariant).
    """
    nx, ny, nz = occ.shape
    heap = [(0, seeds[0])]
    heap.pop()
    for s in seeds:
        if visited[s] != stamp:
            visited[s] = stamp
            dist[s] = 0
            heapq.heappush(heap, (0, s))
    budget = 400000
    level = [seeds[0]]
    while len(heap) > 0 and pool > 1e-9 and budget > 0:
        cost = heap[0][0]
        level.clear()
        while len(heap) > 0 and heap[0][0] == cost:
            c0, idx = heapq.heappop(heap)
            if dist[idx] == c0:
                level.append(idx)
                dist[idx] = -1  # settled
        budget -= len(level)
        room_total = 0.0
        for idx in level:
            i, j, k = idx // (ny * nz), (idx // nz) % ny, idx % nz
            if not _blocked(cov, swept, lo, hi, i, j, k):
                room_total += max(1.0 - cov[i, j, k] - occ[i, j, k], 0.0)
        if room_total > 0.0:
            frac = min(pool / room_total, 1.0)
            for idx in level:
                i, j, k = idx // (ny * nz), (idx // nz) % ny, idx % nz
                if not _blocked(cov, swept, lo, hi, i, j, k):
                    room = max(1.0 - cov[i, j, k] - occ[i, j, k], 0.0)
                    occ[i, j, k] += room * frac
            pool -= room_total * frac
            if pool <= 1e-9:
                break
        for idx in level:
            i, j, k = idx // (ny * nz), (idx // nz) % ny, idx % nz
            for nb in range(26):
                di, dj, dk = NEIGHBOURS[nb, 0], NEIGHBOURS[nb, 1], NEIGHBOURS[nb, 2]
                step = NEIGHBOUR_COST[nb]
                a, b, c = i + di, j + dj, k + dk
                if _blocked(cov, swept, lo, hi, a, b, c):
                    continue
                nidx = a * ny * nz + b * nz + c
                new_cost = cost + step
                if visited[nidx] != stamp:
                    visited[nidx] = stamp
                    dist[nidx] = new_cost
                    heapq.heappush(heap, (new_cost, nidx))
                elif dist[nidx] > new_cost:
                    dist[nidx] = new_cost
                    heapq.heappush(heap, (new_cost, nidx))
    return max(pool, 0.0)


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
