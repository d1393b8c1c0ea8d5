"""Compiled kernels of the MPM clay (``pinchbot.sim.mpm.mls_mpm``): MLS-MPM with von Mises plasticity.

One substep is the moving-least-squares MPM of Hu et al. 2018 (quadratic B-splines, APIC
transfers): particles to grid (mass, momentum and the Kirchhoff stress's force), grid update
(gravity, damping, the boundaries: a sticky stage, slip walls, and the two fingers as moving
frictional bodies given by the voxel clay's own finger signed distance), grid to particles (velocity,
affine velocity, deformation gradient), then the return mapping of the elastic deformation gradient
onto the von Mises yield surface in Hencky (logarithmic) strain, as in PlasticineLab (Huang et al.
2021) and Genesis's ``ElastoPlastic`` material. Plastic flow is isochoric: only the deviatoric
strain is projected, so volume changes are elastic (bounded by stress / bulk modulus).

Everything runs serially in a fixed order: same input, same output, bit for bit.
Units: SI (m, s, kg, Pa). Arrays: positions x (N, 3), velocities v (N, 3), affine velocity C and
deformation gradient F (N, 3, 3), Kirchhoff stress tau (N, 3, 3); grid mass (nx, ny, nz), grid
velocity (nx, ny, nz, 3), node (i, j, k) at ``origin + (i, j, k) * dx``.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from pinchbot.sim.clay import _finger_sdf


@njit(cache=True)
def _sym_eig3(a, q):
    """Eigen-decomposition of the symmetric 3x3 ``a`` in place by cyclic Jacobi rotations:
    afterwards diag(a) holds the eigenvalues and the columns of ``q`` the eigenvectors."""
    for i in range(3):
        for j in range(3):
            q[i, j] = 1.0 if i == j else 0.0
    for _sweep in range(12):
        off = a[0, 1] * a[0, 1] + a[0, 2] * a[0, 2] + a[1, 2] * a[1, 2]
        scale = a[0, 0] * a[0, 0] + a[1, 1] * a[1, 1] + a[2, 2] * a[2, 2]
        if off <= 1e-30 * scale or off == 0.0:
            return
        for p in range(2):
            for r in range(p + 1, 3):
                apr = a[p, r]
                if apr == 0.0:
                    continue
                theta = (a[r, r] - a[p, p]) / (2.0 * apr)
                t = (1.0 if theta >= 0.0 else -1.0) / (abs(theta) + np.sqrt(theta * theta + 1.0))
                c = 1.0 / np.sqrt(t * t + 1.0)
                s = t * c
                for k in range(3):  # a <- J^T a J
                    akp, akr = a[k, p], a[k, r]
                    a[k, p], a[k, r] = c * akp - s * akr, s * akp + c * akr
                for k in range(3):
                    apk, ark = a[p, k], a[r, k]
                    a[p, k], a[r, k] = c * apk - s * ark, s * apk + c * ark
                for k in range(3):
                    qkp, qkr = q[k, p], q[k, r]
                    q[k, p], q[k, r] = c * qkp - s * qkr, s * qkp + c * qkr


@njit(cache=True)
def return_mapping(F, tau, mu, lam, yield_dev):
    """Project every particle's F (N, 3, 3) onto the von Mises yield surface in Hencky strain and
    write its Kirchhoff stress into tau. yield_dev: the largest deviatoric strain norm,
    sqrt(2/3) * uniaxial yield stress / (2 mu)."""
    b = np.empty((3, 3))
    q = np.empty((3, 3))
    eps = np.empty(3)
    for n in range(F.shape[0]):
        f = F[n]
        for i in range(3):
            for j in range(3):
                b[i, j] = f[i, 0] * f[j, 0] + f[i, 1] * f[j, 1] + f[i, 2] * f[j, 2]
        _sym_eig3(b, q)
        for i in range(3):
            eps[i] = 0.5 * np.log(max(b[i, i], 1e-12))
        tr = eps[0] + eps[1] + eps[2]
        d0, d1, d2 = eps[0] - tr / 3.0, eps[1] - tr / 3.0, eps[2] - tr / 3.0
        norm = np.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
        excess = norm - yield_dev
        if excess > 0.0:
            s = excess / norm
            e_new = (eps[0] - s * d0, eps[1] - s * d1, eps[2] - s * d2)
            ratio = (np.exp(e_new[0] - eps[0]), np.exp(e_new[1] - eps[1]), np.exp(e_new[2] - eps[2]))
            eps[0], eps[1], eps[2] = e_new
            # F <- Q diag(ratio) Q^T F (F = Q Sigma W^T, so this sets Sigma to exp(eps)).
            g = np.zeros((3, 3))
            for i in range(3):
                for j in range(3):
                    for e in range(3):
                        g[i, j] += q[i, e] * ratio[e] * q[j, e]
            fn = g @ f
            F[n] = fn
        tr = eps[0] + eps[1] + eps[2]
        t0, t1, t2 = 2 * mu * eps[0] + lam * tr, 2 * mu * eps[1] + lam * tr, 2 * mu * eps[2] + lam * tr
        for i in range(3):
            for j in range(3):
                tau[n, i, j] = q[i, 0] * t0 * q[j, 0] + q[i, 1] * t1 * q[j, 1] + q[i, 2] * t2 * q[j, 2]


@njit(cache=True)
def _weights(xi, inv_dx, w):
    """Quadratic B-spline weights w (3,) and fractional offset of one coordinate (relative to the
    grid origin) -> (index of the first of its 3 nodes, fractional offset from it)."""
    gx = xi * inv_dx
    b = int(np.floor(gx - 0.5))
    fx = gx - b
    w[0] = 0.5 * (1.5 - fx) ** 2
    w[1] = 0.75 - (fx - 1.0) ** 2
    w[2] = 0.5 * (fx - 0.5) ** 2
    return b, fx


@njit(cache=True)
def _finger_normal(qx, qy, qz, gap, geom_t, rot, eps):
    """World-frame outward unit normal of the nearer finger at the tool-frame point q [m] (central
    differences of its signed distance, step ``eps``); (0, 0, 0) where the gradient vanishes."""
    gxn = _finger_sdf(qx + eps, qy, qz, gap, geom_t)[0] - _finger_sdf(qx - eps, qy, qz, gap, geom_t)[0]
    gyn = _finger_sdf(qx, qy + eps, qz, gap, geom_t)[0] - _finger_sdf(qx, qy - eps, qz, gap, geom_t)[0]
    gzn = _finger_sdf(qx, qy, qz + eps, gap, geom_t)[0] - _finger_sdf(qx, qy, qz - eps, gap, geom_t)[0]
    nwx = rot[0, 0] * gxn + rot[0, 1] * gyn + rot[0, 2] * gzn
    nwy = rot[1, 0] * gxn + rot[1, 1] * gyn + rot[1, 2] * gzn
    nwz = rot[2, 0] * gxn + rot[2, 1] * gyn + rot[2, 2] * gzn
    nn = np.sqrt(nwx * nwx + nwy * nwy + nwz * nwz)
    if nn == 0.0:
        return 0.0, 0.0, 0.0
    return nwx / nn, nwy / nn, nwz / nn


@njit(cache=True)
def _side_tag(px, py, pz, rot, gap, geom_t):
    """Which side of each finger the point (world offset from the TCP [m]) lies on, where a finger lies
    between it and the other side: bit 0 / 2 whether it is within finger 0 / 1's extent across its
    pad (tool x, z), bit 1 / 3 whether it lies on the +y side of that finger's mid-surface."""
    thick, width, tip, body, sag = geom_t
    qx = rot[0, 0] * px + rot[1, 0] * py + rot[2, 0] * pz
    qy = rot[0, 1] * px + rot[1, 1] * py + rot[2, 1] * pz
    qz = rot[0, 2] * px + rot[1, 2] * py + rot[2, 2] * pz
    half_w = 0.5 * width
    if abs(qx) >= half_w or qz <= -body or qz >= tip:
        return 0
    u = qx / half_w
    bend = sag * (1.0 - u * u)
    tag = 1 | 4
    if qy > -0.5 * gap - 0.5 * thick + bend:
        tag |= 2
    if qy > 0.5 * gap + 0.5 * thick + bend:
        tag |= 8
    return tag


@njit(cache=True)
def _apart(a, b):
    """Whether points of side tags a and b lie on opposite sides of a finger (no transfer between)."""
    return ((a & b & 1) != 0 and ((a ^ b) & 2) != 0) or ((a & b & 4) != 0 and ((a ^ b) & 8) != 0)


@njit(cache=True)
def substeps(
    n_steps, x, v, C, F, tau, vol0, pmass, gm, gv, origin, dx, dt, mu, lam, yield_dev, gravity,
    damping, stage_k, fingers_on, tcp, dtcp, gap, dgap, rot, geom, vel, friction,
):  # fmt: skip
    """Advance the clay by ``n_steps`` substeps of ``dt`` [s]; the fingers (if ``fingers_on``) start at
    TCP ``tcp`` (3,) [m] and opening ``gap`` [m] and move by ``dtcp`` / ``dgap`` per substep, finger f
    with world velocity ``vel[f]`` [m/s]. Nodes with k <= stage_k are the stage (sticky). Returns the
    final (tcp, gap)."""
    nx, ny, nz = gm.shape
    inv_dx = 1.0 / dx
    wx, wy, wz = np.empty(3), np.empty(3), np.empty(3)
    t = tcp.copy()
    thick, width, tip, body, sag = geom[0], geom[1], geom[2], geom[3], geom[4]
    geom_t = (thick, width, tip, body, sag)
    eps = 0.25 * dx
    # Compatible transfers (CPIC, Hu et al. 2018): a particle and a node with a finger between them
    # exchange nothing, so a finger a few cells thin still separates the clay on its two sides.
    ptag = np.zeros(x.shape[0], dtype=np.int64)
    gtag = np.zeros(gm.shape, dtype=np.int64)
    for _step in range(n_steps):
        gm[:] = 0.0
        gv[:] = 0.0
        if fingers_on:
            for p in range(x.shape[0]):
                ptag[p] = _side_tag(x[p, 0] - t[0], x[p, 1] - t[1], x[p, 2] - t[2], rot, gap, geom_t)
            for i in range(nx):
                for j in range(ny):
                    for k in range(nz):
                        gtag[i, j, k] = _side_tag(
                            origin[0] + i * dx - t[0], origin[1] + j * dx - t[1], origin[2] + k * dx - t[2],
                            rot, gap, geom_t,
                        )  # fmt: skip
        # ---- particles to grid
        for p in range(x.shape[0]):
            bx, fx = _weights(x[p, 0] - origin[0], inv_dx, wx)
            by, fy = _weights(x[p, 1] - origin[1], inv_dx, wy)
            bz, fz = _weights(x[p, 2] - origin[2], inv_dx, wz)
            m = pmass[p]
            k_s = -dt * vol0[p] * 4.0 * inv_dx * inv_dx
            a = np.empty((3, 3))
            for i in range(3):
                for j in range(3):
                    a[i, j] = k_s * tau[p, i, j] + m * C[p, i, j]
            for i in range(3):
                dpx = (i - fx) * dx
                for j in range(3):
                    dpy = (j - fy) * dx
                    for k in range(3):
                        dpz = (k - fz) * dx
                        gi, gj, gk = bx + i, by + j, bz + k
                        if _apart(ptag[p], gtag[gi, gj, gk]):
                            continue
                        w = wx[i] * wy[j] * wz[k]
                        gm[gi, gj, gk] += w * m
                        for c in range(3):
                            gv[gi, gj, gk, c] += w * (
                                m * v[p, c] + a[c, 0] * dpx + a[c, 1] * dpy + a[c, 2] * dpz
                            )
        # ---- grid update and boundaries
        keep = 1.0 / (1.0 + damping * dt)
        for i in range(nx):
            for j in range(ny):
                for k in range(nz):
                    mm = gm[i, j, k]
                    if mm <= 0.0:
                        continue
                    vx = gv[i, j, k, 0] / mm * keep
                    vy = gv[i, j, k, 1] / mm * keep
                    vz = (gv[i, j, k, 2] / mm - dt * gravity) * keep
                    if k <= stage_k:
                        vx, vy, vz = 0.0, 0.0, 0.0
                    if (i < 2 and vx < 0) or (i > nx - 3 and vx > 0):
                        vx = 0.0
                    if (j < 2 and vy < 0) or (j > ny - 3 and vy > 0):
                        vy = 0.0
                    if k > nz - 3 and vz > 0:
                        vz = 0.0
                    if fingers_on:
                        px = origin[0] + i * dx - t[0]
                        py = origin[1] + j * dx - t[1]
                        pz = origin[2] + k * dx - t[2]
                        qx = rot[0, 0] * px + rot[1, 0] * py + rot[2, 0] * pz
                        qy = rot[0, 1] * px + rot[1, 1] * py + rot[2, 1] * pz
                        qz = rot[0, 2] * px + rot[1, 2] * py + rot[2, 2] * pz
                        sd, who = _finger_sdf(qx, qy, qz, gap, geom_t)
                        if sd < 0.0:
                            nwx, nwy, nwz = _finger_normal(qx, qy, qz, gap, geom_t, rot, eps)
                            if nwx != 0.0 or nwy != 0.0 or nwz != 0.0:
                                fvx, fvy, fvz = vel[who, 0], vel[who, 1], vel[who, 2]
                                rx, ry, rz = vx - fvx, vy - fvy, vz - fvz
                                vn = rx * nwx + ry * nwy + rz * nwz
                                if vn < 0.0:
                                    tx, ty, tz = rx - vn * nwx, ry - vn * nwy, rz - vn * nwz
                                    vt = np.sqrt(tx * tx + ty * ty + tz * tz)
                                    s = 0.0 if vt <= -friction * vn else 1.0 + friction * vn / vt
                                    vx, vy, vz = fvx + s * tx, fvy + s * ty, fvz + s * tz
                    gv[i, j, k, 0], gv[i, j, k, 1], gv[i, j, k, 2] = vx, vy, vz
        # ---- grid to particles
        hi_x = origin[0] + (nx - 2.5) * dx
        hi_y = origin[1] + (ny - 2.5) * dx
        hi_z = origin[2] + (nz - 2.5) * dx
        for p in range(x.shape[0]):
            bx, fx = _weights(x[p, 0] - origin[0], inv_dx, wx)
            by, fy = _weights(x[p, 1] - origin[1], inv_dx, wy)
            bz, fz = _weights(x[p, 2] - origin[2], inv_dx, wz)
            nv = np.zeros(3)
            nc = np.zeros((3, 3))
            wsum = 0.0
            for i in range(3):
                dpx = (i - fx) * dx
                for j in range(3):
                    dpy = (j - fy) * dx
                    for k in range(3):
                        dpz = (k - fz) * dx
                        gi, gj, gk = bx + i, by + j, bz + k
                        if _apart(ptag[p], gtag[gi, gj, gk]):
                            continue
                        w = wx[i] * wy[j] * wz[k]
                        wsum += w
                        for c in range(3):
                            gvc = gv[gi, gj, gk, c]
                            nv[c] += w * gvc
                            nc[c, 0] += 4.0 * inv_dx * inv_dx * w * gvc * dpx
                            nc[c, 1] += 4.0 * inv_dx * inv_dx * w * gvc * dpy
                            nc[c, 2] += 4.0 * inv_dx * inv_dx * w * gvc * dpz
            if 0.0 < wsum < 1.0 - 1e-12:  # some nodes were across a finger: the rest stand for them
                nv /= wsum
                nc /= wsum
            for c in range(3):
                v[p, c] = nv[c]
            C[p] = nc
            x[p, 0] = min(max(x[p, 0] + dt * nv[0], origin[0] + 1.5 * dx), hi_x)
            x[p, 1] = min(max(x[p, 1] + dt * nv[1], origin[1] + 1.5 * dx), hi_y)
            x[p, 2] = min(max(x[p, 2] + dt * nv[2], origin[2] + 1.5 * dx), hi_z)
            if fingers_on:
                # A particle that entered a finger (the grid cannot hold clay off a finger thinner than
                # a few cells) goes back to its surface, and loses its velocity into the finger.
                px, py, pz = x[p, 0] - t[0], x[p, 1] - t[1], x[p, 2] - t[2]
                qx = rot[0, 0] * px + rot[1, 0] * py + rot[2, 0] * pz
                qy = rot[0, 1] * px + rot[1, 1] * py + rot[2, 1] * pz
                qz = rot[0, 2] * px + rot[1, 2] * py + rot[2, 2] * pz
                sd, who = _finger_sdf(qx, qy, qz, gap, geom_t)
                if sd < 0.0:
                    nwx, nwy, nwz = _finger_normal(qx, qy, qz, gap, geom_t, rot, eps)
                    x[p, 0] -= sd * nwx
                    x[p, 1] -= sd * nwy
                    x[p, 2] -= sd * nwz
                    vn = (v[p, 0] - vel[who, 0]) * nwx + (v[p, 1] - vel[who, 1]) * nwy
                    vn += (v[p, 2] - vel[who, 2]) * nwz
                    if vn < 0.0:
                        v[p, 0] -= vn * nwx
                        v[p, 1] -= vn * nwy
                        v[p, 2] -= vn * nwz
            g = np.eye(3) + dt * nc
            F[p] = g @ F[p]
        return_mapping(F, tau, mu, lam, yield_dev)
        t += dtcp
        gap += dgap
    return t, gap


@njit(cache=True)
def finger_clearance(x, tcp, gap, rot, geom):
    """Smallest signed distance [m] from any particle x (N, 3) to the fingers at TCP ``tcp``."""
    thick, width, tip, body, sag = geom[0], geom[1], geom[2], geom[3], geom[4]
    geom_t = (thick, width, tip, body, sag)
    best = 1e9
    for p in range(x.shape[0]):
        px, py, pz = x[p, 0] - tcp[0], x[p, 1] - tcp[1], x[p, 2] - tcp[2]
        qx = rot[0, 0] * px + rot[1, 0] * py + rot[2, 0] * pz
        qy = rot[0, 1] * px + rot[1, 1] * py + rot[2, 1] * pz
        qz = rot[0, 2] * px + rot[1, 2] * py + rot[2, 2] * pz
        best = min(best, _finger_sdf(qx, qy, qz, gap, geom_t)[0])
    return best


@njit(cache=True)
def splat_occupancy(occ, x, weight, origin, h):
    """Add each particle's ``weight`` (its volume / h^3) to the cells of ``occ`` (cell (i, j, k)
    centred at origin + (i + 0.5, j + 0.5, k + 0.5) h) with trilinear weights."""
    nx, ny, nz = occ.shape
    for p in range(x.shape[0]):
        gx = (x[p, 0] - origin[0]) / h - 0.5
        gy = (x[p, 1] - origin[1]) / h - 0.5
        gz = (x[p, 2] - origin[2]) / h - 0.5
        i0, j0, k0 = int(np.floor(gx)), int(np.floor(gy)), int(np.floor(gz))
        fx, fy, fz = gx - i0, gy - j0, gz - k0
        for di in range(2):
            wi = fx if di else 1.0 - fx
            for dj in range(2):
                wj = fy if dj else 1.0 - fy
                for dk in range(2):
                    wk = fz if dk else 1.0 - fz
                    # Clamped into the grid: nothing is lost (e.g. a particle below the first cell centre).
                    i = min(max(i0 + di, 0), nx - 1)
                    j = min(max(j0 + dj, 0), ny - 1)
                    k = min(max(k0 + dk, 0), nz - 1)
                    occ[i, j, k] += weight[p] * wi * wj * wk
