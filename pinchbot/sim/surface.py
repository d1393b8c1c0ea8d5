"""The clay's visible surface: a marching-cubes mesh of the occupancy grid and seeded samples of it.

The iso-surface is at occupancy 0.5, so fractional occupancy gives sub-cell accuracy. The face
that rests on the stage is left out: no camera sees it, as on the real rig.
"""

from __future__ import annotations

import numpy as np
from skimage.measure import marching_cubes


def surface_mesh(occ: np.ndarray, origin: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """Mesh of the clay surface -> (vertices (V, 3) float64 [m], faces (F, 3) int64).

    Faces on the stage (the bottom of the grid) are removed.
    """
    occupied = np.argwhere(occ > 0.02)
    if len(occupied) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
    lo = np.maximum(occupied.min(axis=0) - 1, 0)
    hi = occupied.max(axis=0) + 2
    block = occ[lo[0] : hi[0], lo[1] : hi[1], lo[2] : hi[2]]
    # Pad with empty cells so the surface is closed; below the stage too (removed afterwards).
    padded = np.pad(block, 1, mode="constant")
    verts, faces, _, _ = marching_cubes(padded, level=0.5, allow_degenerate=False)
    verts = origin + (verts - 1 + lo + 0.5) * h
    stage_z = origin[2]
    tri_z = verts[faces][:, :, 2]
    keep = ~np.all(tri_z < stage_z + 0.25 * h, axis=1)
    return verts.astype(np.float64), faces[keep].astype(np.int64)


def sample_mesh(verts: np.ndarray, faces: np.ndarray, n_points: int, rng: np.random.Generator) -> np.ndarray:
    """``n_points`` points uniformly on the mesh surface (area-weighted) -> (n, 3) float32."""
    if len(faces) == 0:
        raise ValueError("the clay has no visible surface to sample (all clay is gone)")
    tri = verts[faces]
    area = 0.5 * np.linalg.norm(np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]), axis=1)
    idx = rng.choice(len(faces), size=n_points, p=area / area.sum())
    u, v = rng.random(n_points), rng.random(n_points)
    flip = u + v > 1.0
    u[flip], v[flip] = 1.0 - u[flip], 1.0 - v[flip]
    t = tri[idx]
    pts = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    return pts.astype(np.float32)
