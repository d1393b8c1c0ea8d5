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
   (nothing appears behind a moving finger). Moving up is cheaper than sideways, sideways cheaper
   than down, so a squeezed wall grows taller.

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
def push_and_flow(occ, cov, owner, swept, visited, stamp, lo, hi, origin, h, push_dirs, max_push_cells):
    """Remove clay that overlaps the fingers in lo..hi, push it ahead, flow the rest to free space.

    push_dirs (2, 3): the motion direction (unit, world) of finger 0 and finger 1 in this sub-step.
    swept (bool grid) marks cells a finger covered earlier in this motion; updated here.
    visited (int32, flat, one entry per cell) and stamp: scratch for the search.
    Returns (volume moved [cells], volume that found no place [cells]).
    """
    nx, ny, nz = occ.shape
    seeds = []
    pool = 0.0
    moved = 0.0
    for i in range(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            for k in range(lo[2], hi[2]):
                c = cov[i, j, k]
                if c <= 0.0:
                    continue
                cap = 1.0 - c
                ex = occ[i, j, k] - cap
                if ex <= 1e-7:
                    continue
                occ[i, j, k] = cap
                moved += ex
                f = owner[i, j, k]
                ux, uy, uz = push_dirs[f, 0], push_dirs[f, 1], push_dirs[f, 2]
                x0 = origin[0] + (i + 0.5) * h
                y0 = origin[1] + (j + 0.5) * h
                z0 = origin[2] + (k + 0.5) * h
                last = i * ny * nz + j * nz + k
                for m in range(1, max_push_cells + 1):
                    ci = int(np.floor((x0 + ux * m * h - origin[0]) / h))
                    cj = int(np.floor((y0 + uy * m * h - origin[1]) / h))
                    ck = int(np.floor((z0 + uz * m * h - origin[2]) / h))
                    if _blocked(cov, swept, lo, hi, ci, cj, ck):
                        break
                    last = ci * ny * nz + cj * nz + ck
                    room = 1.0 - cov[ci, cj, ck] - occ[ci, cj, ck]
                    if room > 0.0:
                        put = min(room, ex)
                        occ[ci, cj, ck] += put
                        ex -= put
                        if ex <= 1e-9:
                            break
                if ex > 1e-9:
                    seeds.append(last)
                    pool += ex
    lost = 0.0
    if pool > 0.0:
        lost = _flow_to_free_space(occ, cov, swept, visited, stamp, lo, hi, seeds, pool)
    for i in range(lo[0], hi[0]):
        for j in range(lo[1], hi[1]):
            for k in range(lo[2], hi[2]):
                if cov[i, j, k] > 0.0:
                    swept[i, j, k] = True
    return moved, lost


@njit(cache=True)
def _flow_to_free_space(occ, cov, swept, visited, stamp, lo, hi, seeds, pool):
    """Multi-source Dijkstra from ``seeds``: fill the nearest cells with room until ``pool`` is placed."""
    nx, ny, nz = occ.shape
    heap = [(0, seeds[0])]
    heap.pop()
    for s in seeds:
        if visited[s] != stamp:
            visited[s] = stamp
            heapq.heappush(heap, (0, s))
    budget = 400000
    while len(heap) > 0 and pool > 1e-9 and budget > 0:
        budget -= 1
        cost, idx = heapq.heappop(heap)
        i = idx // (ny * nz)
        j = (idx // nz) % ny
        k = idx % nz
        if not _blocked(cov, swept, lo, hi, i, j, k):
            room = 1.0 - cov[i, j, k] - occ[i, j, k]
            if room > 0.0:
                put = min(room, pool)
                occ[i, j, k] += put
                pool -= put
                if pool <= 1e-9:
                    break
        for nb in range(6):
            di, dj, dk, step = 0, 0, 0, COST_SIDE
            if nb == 0:
                di = 1
            elif nb == 1:
                di = -1
            elif nb == 2:
                dj = 1
            elif nb == 3:
                dj = -1
            elif nb == 4:
                dk, step = 1, COST_UP
            else:
                dk, step = -1, COST_DOWN
            a, b, c = i + di, j + dj, k + dk
            if _blocked(cov, swept, lo, hi, a, b, c):
                continue
            nidx = a * ny * nz + b * nz + c
            if visited[nidx] == stamp:
                continue
            visited[nidx] = stamp
            heapq.heappush(heap, (cost + step, nidx))
    return pool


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
