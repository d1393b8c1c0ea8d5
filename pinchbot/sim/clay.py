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
``pinchbot.sim.world``). Everything works in a window around the gripper. Speed (about 25 ms of CPU
per pinch; ``benchmarks/bench_sim.py``): one compiled call runs a whole finger motion
(``pinch_motion``); coverage is computed only on the stretch of each grid column that a finger can
touch (``cover_cells``), and later steps visit only the covered cells; the hot loops call no helper
that takes arrays (numba passed those with reference counting, about 50 ns a call, some 20 times an
inline check: the push and flow spent most of their time there).
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pinchbot.sim.flow import closed, flow_to_free_space, off_limits


@njit(cache=True)
def _slab_sdf(dx, dy, dz):
    """Signed distance [m] of a box from the per-axis distances (dx, dy, dz) [m] outside its faces."""
    ox, oy, oz = max(dx, 0.0), max(dy, 0.0), max(dz, 0.0)
    return np.sqrt(ox * ox + oy * oy + oz * oz) + min(max(dx, max(dy, dz)), 0.0)


@njit(cache=True)
def _finger_sdf(qx, qy, qz, gap, geom):
    """(signed distance [m], finger index) of the nearer finger to the tool-frame point q [m];
    geom: the finger geometry (thickness, width, tip, body, curvature) [m] as a tuple.

    The fingers differ only in their y slab and the distance grows with dy, so finger 0 is the nearer
    one wherever its dy is not larger (no need to evaluate finger 1); elsewhere both are compared
    (finger 0 on a tie, as ever)."""
    thick, width, tip, body, sag = geom
    half_w = 0.5 * width
    u = qx / half_w
    bend = sag * (1.0 - u * u) if u * u < 1.0 else 0.0
    dx = abs(qx) - half_w
    dz = max(-body - qz, qz - tip)
    dy0 = max(-0.5 * gap - thick + bend - qy, qy - (-0.5 * gap + bend))
    dy1 = max(0.5 * gap + bend - qy, qy - (0.5 * gap + thick + bend))
    sdf0 = _slab_sdf(dx, dy0, dz)
    if dy0 <= dy1:
        return sdf0, 0
    sdf1 = _slab_sdf(dx, dy1, dz)
    return (sdf1, 1) if sdf1 < sdf0 else (sdf0, 0)


@njit(cache=True)
def _k_range(a, b, inv_b, q_lo, q_hi, k0, k1):
    """The cells k in [k0, k1) of a grid column whose tool coordinate ``a + k b`` [m] lies in
    (q_lo, q_hi), empty as (k0, k0). (q_lo, q_hi) carries a tolerance far above the rounding of
    ``a + k b`` (and of ``inv_b`` = 1 / b), so no cell in the open interval is missed."""
    if abs(b) < 1e-12:  # (nearly) constant along the column: within a tolerance
        return (k0, k1) if q_lo < a < q_hi else (k0, k0)
    t1, t2 = (q_lo - a) * inv_b, (q_hi - a) * inv_b
    if t1 > t2:
        t1, t2 = t2, t1
    lo, hi = max(k0, int(np.floor(t1)) + 1), min(k1, int(np.ceil(t2)))
    return (lo, hi) if lo < hi else (k0, k0)


@njit(cache=True)
def cover_cells(cov, owner, lo, hi, origin, h, rot, tcp, gap, geom, cells):
    """Set the fingers' coverage of the cells lo..hi (exclusive) that they touch; returns their number.

    Only touched cells are written: cov (float32 grid) gets their coverage in (0, 1], owner (int8
    grid) the finger index (0 convex on tool -y, 1 concave on tool +y); every other cell must hold
    0 / -1 already. cells (int64, flat) receives the touched cells' flat indices in i, j, k order.
    Each grid column is only searched where it passes within half a cell of a finger's tool-frame
    slab (a cell is touched where the signed distance is below half a cell).
    """
    nx, ny, nz = cov.shape
    thick, width, tip, body, sag = geom[0], geom[1], geom[2], geom[3], geom[4]
    geom_t = (thick, width, tip, body, sag)
    sag_lo, sag_hi = min(sag, 0.0), max(sag, 0.0)
    # A cell is touched where a finger's signed distance is below half a cell, so only where each
    # tool coordinate is within half a cell of the finger's slab (plus a tolerance for rounding).
    half_w, margin = 0.5 * width, 0.5 * h + 1e-6 * h
    y_lo0, y_hi0 = -0.5 * gap - thick + sag_lo - margin, -0.5 * gap + sag_hi + margin
    y_lo1, y_hi1 = 0.5 * gap + sag_lo - margin, 0.5 * gap + thick + sag_hi + margin
    # Tool coordinates along a column: q(k) = q(0) + k * h * R[2, :].
    bx, by, bz = rot[2, 0] * h, rot[2, 1] * h, rot[2, 2] * h
    ix = 1.0 / bx if abs(bx) >= 1e-12 else 0.0
    iy = 1.0 / by if abs(by) >= 1e-12 else 0.0
    iz = 1.0 / bz if abs(bz) >= 1e-12 else 0.0
    pz0 = origin[2] + 0.5 * h - tcp[2]
    n = 0
    for i in range(lo[0], hi[0]):
        px = origin[0] + (i + 0.5) * h - tcp[0]
        for j in range(lo[1], hi[1]):
            py = origin[1] + (j + 0.5) * h - tcp[1]
            ax = rot[0, 0] * px + rot[1, 0] * py + rot[2, 0] * pz0
            ay = rot[0, 1] * px + rot[1, 1] * py + rot[2, 1] * pz0
            az = rot[0, 2] * px + rot[1, 2] * py + rot[2, 2] * pz0
            k0, k1 = _k_range(ax, bx, ix, -half_w - margin, half_w + margin, lo[2], hi[2])
            k0, k1 = _k_range(az, bz, iz, -body - margin, tip + margin, k0, k1)
            s0, e0 = _k_range(ay, by, iy, y_lo0, y_hi0, k0, k1)
            s1, e1 = _k_range(ay, by, iy, y_lo1, y_hi1, k0, k1)
            if e0 <= s0:
                s0, e0 = s1, e1
            elif e1 <= s1:
                s1, e1 = s0, e0
            for k in range(min(s0, s1), max(e0, e1)):
                if not (s0 <= k < e0 or s1 <= k < e1):
                    continue
                pz = origin[2] + (k + 0.5) * h - tcp[2]
                # tool coordinates q = R^T p
                qx = rot[0, 0] * px + rot[1, 0] * py + rot[2, 0] * pz
                qy = rot[0, 1] * px + rot[1, 1] * py + rot[2, 1] * pz
                qz = rot[0, 2] * px + rot[1, 2] * py + rot[2, 2] * pz
                best, who = _finger_sdf(qx, qy, qz, gap, geom_t)
                c = 0.5 - best / h
                if c > 0.0:
                    cov[i, j, k] = min(c, 1.0)
                    owner[i, j, k] = who
                    cells[n] = i * ny * nz + j * nz + k
                    n += 1
    return n


@njit(cache=True)
def finger_coverage(occ_shape, cov, owner, lo, hi, origin, h, rot, tcp, gap, geom):
    """Fractional coverage of cells lo..hi (exclusive) by the two fingers at opening ``gap``.

    cov (float32 grid) gets coverage in [0, 1]; owner (int8 grid) the finger index (0 convex on
    tool -y, 1 concave on tool +y) or -1. Returns the number of covered cells.
    """
    cov[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = 0.0
    owner[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]] = -1
    n_window = max(hi[0] - lo[0], 0) * max(hi[1] - lo[1], 0) * max(hi[2] - lo[2], 0)
    cells = np.empty(n_window, dtype=np.int64)
    return cover_cells(cov, owner, lo, hi, origin, h, rot, tcp, gap, geom, cells)


@njit(cache=True)
def clear_cells(cov, owner, cells, n):
    """Undo ``cover_cells``: coverage 0 and owner -1 on the first n of ``cells``."""
    cov_flat, owner_flat = cov.reshape(-1), owner.reshape(-1)
    for m in range(n):
        cov_flat[cells[m]] = 0.0
        owner_flat[cells[m]] = -1


@njit(cache=True)
def push_and_flow(
    occ,
    cov,
    owner,
    swept,
    cells,
    n_cells,
    visited,
    dist,
    source,
    buckets,
    demand,
    stamp,
    lo,
    hi,
    origin,
    h,
    push_dirs,
    max_push_cells,
):
    """Remove clay that overlaps the fingers, push it ahead, flow the rest to free space.

    cells[:n_cells]: the cells the fingers cover (``cover_cells``), in i, j, k order.
    push_dirs (2, 3): the motion direction (unit, world) of finger 0 and finger 1 in this sub-step.
    swept (bool grid) marks cells a finger covered earlier in this motion; updated here.
    visited, dist (int32), source (int64), buckets (int64), demand (float32), and stamp: scratch
    (see ``flow.flow_to_free_space``; demand has one entry per cell, all 0).
    All pushed parcels advance together one cell length at a time and share a contested cell's room in
    proportion to what they bring, so the result does not depend on the grid's index order.
    Returns (volume moved [cells], volume that found no place [cells]).
    """
    nx, ny, nz = occ.shape
    shape = (nx, ny, nz)
    window = (lo[0], lo[1], hi[0], hi[1], hi[2])
    occ_flat, cov_flat, swept_flat = occ.reshape(-1), cov.reshape(-1), swept.reshape(-1)
    src_pos = np.empty((n_cells, 3))
    src_dir = np.empty((n_cells, 3))
    ex = np.empty(n_cells)
    last = np.empty(n_cells, dtype=np.int64)
    n = 0
    moved = 0.0
    for m in range(n_cells):
        t = cells[m]
        i, j, k = t // (ny * nz), (t // nz) % ny, t % nz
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
        src_pos[n, 0] = origin[0] + (i + 0.5) * h
        src_pos[n, 1] = origin[1] + (j + 0.5) * h
        src_pos[n, 2] = origin[2] + (k + 0.5) * h
        src_dir[n, 0], src_dir[n, 1], src_dir[n, 2] = push_dirs[f, 0], push_dirs[f, 1], push_dirs[f, 2]
        ex[n] = excess
        last[n] = t
        n += 1
    stopped = np.zeros(n, dtype=np.bool_)
    target = np.full((n, 8), -1, dtype=np.int64)
    weight = np.zeros((n, 8))
    for m in range(1, max_push_cells + 1):
        for s in range(n):
            for c in range(8):
                target[s, c] = -1
            if stopped[s] or ex[s] <= 1e-9:
                continue
            # The parcel's point m cells ahead, spread over the 8 cells around it (trilinear weights),
            # so that where it lands does not depend on how the motion is oriented to the grid.
            gx = (src_pos[s, 0] + src_dir[s, 0] * m * h - origin[0]) / h - 0.5
            gy = (src_pos[s, 1] + src_dir[s, 1] * m * h - origin[1]) / h - 0.5
            gz = (src_pos[s, 2] + src_dir[s, 2] * m * h - origin[2]) / h - 0.5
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
                if w <= 0.0 or off_limits(ci, cj, ck, shape, window):
                    continue
                t = ci * ny * nz + cj * nz + ck
                if closed(cov_flat[t], swept_flat[t]):
                    continue
                target[s, c] = t
                weight[s, c] = w
                open_w += w
                if w > best_w:
                    best_w = w
                    last[s] = t
            if open_w < 0.5:  # mostly inside a finger or swept space: the push stops here
                stopped[s] = True
                for c in range(8):
                    target[s, c] = -1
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
                    room = max(1.0 - cov_flat[t] - occ_flat[t], 0.0)
                    demand[t] = -1.0 - min(room / demand[t], 1.0) if demand[t] > 0.0 else -1.0
                p_c = ex[s] * weight[s, c] * (-1.0 - demand[t])
                occ_flat[t] += p_c
                put += p_c
            ex[s] -= put
        for s in range(n):
            for c in range(8):
                if target[s, c] >= 0:
                    demand[target[s, c]] = 0.0
    seeds = np.empty(n, dtype=np.int64)
    n_seeds = 0
    pool = 0.0
    for s in range(n):
        if ex[s] > 1e-9:
            seeds[n_seeds] = last[s]
            n_seeds += 1
            pool += ex[s]
    lost = 0.0
    if pool > 0.0:
        lost = flow_to_free_space(
            occ, cov, swept, visited, dist, source, buckets, stamp, lo, hi, seeds[:n_seeds], pool
        )
    for m in range(n_cells):
        swept_flat[cells[m]] = True
    return moved, lost


@njit(cache=True)
def pinch_motion(
    occ,
    cov,
    owner,
    swept,
    cells,
    visited,
    dist,
    source,
    buckets,
    demand,
    stamp,
    los,
    his,
    tcps,
    gaps,
    origin,
    h,
    rot,
    geom,
    push_dirs,
    max_push_cells,
    moved,
    lost,
):
    """One finger motion (the approach or the closing) in sub-steps: coverage, push, flow.

    Sub-step s has the TCP tcps[s] [m], the opening gaps[s] [m] and the grid index box
    los[s]..his[s] (empty: skipped). The swept marks start empty; coverage is left cleared.
    Returns (moved, lost, stamp): the volume moved and the volume that found no place [cells], each
    added to the given one, and the scratch stamp.
    """
    swept.reshape(-1)[:] = False
    n_cov = 0
    for s in range(len(gaps)):
        lo, hi = los[s], his[s]
        if hi[0] <= lo[0] or hi[1] <= lo[1] or hi[2] <= lo[2]:
            continue
        clear_cells(cov, owner, cells, n_cov)
        n_cov = cover_cells(cov, owner, lo, hi, origin, h, rot, tcps[s], gaps[s], geom, cells)
        if n_cov == 0:
            continue
        stamp += 1
        m, lst = push_and_flow(
            occ,
            cov,
            owner,
            swept,
            cells,
            n_cov,
            visited,
            dist,
            source,
            buckets,
            demand,
            stamp,
            lo,
            hi,
            origin,
            h,
            push_dirs,
            max_push_cells,
        )
        moved, lost = moved + m, lost + lst
    clear_cells(cov, owner, cells, n_cov)
    return moved, lost, stamp


@njit(cache=True)
def top_layer(occ) -> int:
    """1 + the highest layer k holding any clay (0 if none)."""
    nx, ny, nz = occ.shape
    top = 0
    for i in range(nx):
        for j in range(ny):
            for k in range(nz - 1, top - 1, -1):
                if occ[i, j, k] != 0.0:
                    top = k + 1
                    break
    return top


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
