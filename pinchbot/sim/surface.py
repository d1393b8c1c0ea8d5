"""The clay's visible surface: a marching-cubes mesh of the occupancy grid and seeded samples of it.

The iso-surface is at occupancy 0.5, so fractional occupancy gives sub-cell accuracy. The face
that rests on the stage is left out: no camera sees it, as on the real rig.
"""

from __future__ import annotations

import numpy as np
from numba import njit
from skimage.measure import marching_cubes

SURFACE_OCCUPANCY = 0.02  # cells above this occupancy bound the meshed block


@njit(cache=True)
def _occupied_box(occ, threshold):
    """(lo, hi) index bounds (inclusive) of the cells with occupancy > threshold; hi < lo if none."""
    nx, ny, nz = occ.shape
    lo = np.array([nx, ny, nz], dtype=np.int64)
    hi = np.array([-1, -1, -1], dtype=np.int64)
    for i in range(nx):
        for j in range(ny):
            for k in range(nz):
                if occ[i, j, k] > threshold:
                    lo[0], hi[0] = min(lo[0], i), max(hi[0], i)
                    lo[1], hi[1] = min(lo[1], j), max(hi[1], j)
                    lo[2], hi[2] = min(lo[2], k), max(hi[2], k)
    return lo, hi


@njit(cache=True)
def _face_areas(verts, faces):
    """Area of each triangle (F,) [m^2]: half the norm of the cross product of its two edges from
    vertex 0 (the same float operations as numpy's cross and norm)."""
    area = np.empty(len(faces))
    for f in range(len(faces)):
        a, b, c = faces[f, 0], faces[f, 1], faces[f, 2]
        e1x, e1y, e1z = verts[b, 0] - verts[a, 0], verts[b, 1] - verts[a, 1], verts[b, 2] - verts[a, 2]
        e2x, e2y, e2z = verts[c, 0] - verts[a, 0], verts[c, 1] - verts[a, 1], verts[c, 2] - verts[a, 2]
        cx = e1y * e2z - e1z * e2y
        cy = e1z * e2x - e1x * e2z
        cz = e1x * e2y - e1y * e2x
        area[f] = 0.5 * np.sqrt(cx * cx + cy * cy + cz * cz)
    return area


def surface_mesh(occ: np.ndarray, origin: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Mesh of the clay surface -> (vertices (V, 3) float64 [m], faces (F, 3) int64).

    Faces on the stage (the bottom of the grid) are removed.
    """
    first, last = _occupied_box(occ, SURFACE_OCCUPANCY)
    if last[0] < 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    lo = np.maximum(first - 1, 0)
    hi = last + 2
    block = occ[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    # Pad with empty cells so the surface is closed; below the stage too (removed afterwards).
    padded = np.pad(block, 1, mode="constant")
    verts, faces, _, _ = marching_cubes(padded, level=0.5, allow_degenerate=False)
    verts = origin + (verts - 1 + lo + 0.5) * h
    stage_z = origin[2]
    tri_z = verts[:, 2][faces]
    keep = ~np.all(tri_z < stage_z + 0.25 * h, axis=1)
    return verts.astype(np.float64), faces[keep].astype(np.int64)


def sample_mesh(verts: np.ndarray, faces: np.ndarray, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """``n_points`` points uniformly on the mesh surface (area-weighted) -> (n, 3) float32."""
    if len(faces) == 0:
        raise ValueError("the clay has no visible surface to sample (all clay is gone)")
    area = _face_areas(verts, faces)
    idx = rng.choice(len(faces), size=n_points, p=area / area.sum())
    u, v = rng.random(n_points), rng.random(n_points)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = verts[faces[idx]]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return pts.astype(np.float32)
