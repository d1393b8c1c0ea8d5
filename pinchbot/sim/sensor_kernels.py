"""Per-pixel kernels of the simulated D415 sensor (``pinchbot.sim.cameras.NoiseModel``), in numba.

The noise model touches every pixel of five 640x480 images per observation; written as numpy
expressions it was some 25 passes over each image (~45 % of the render time). These kernels do
the same arithmetic (float32, same order) in one or two passes. The random numbers come from the
caller (slices of pre-drawn banks and the edge draws), so the kernels are pure functions.
"""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def depth_edges(depth, jump_m):
    """Edge pixels of a clean depth image (H, W) float32 [m] (0 = no hit): a hit pixel with a
    4-neighbour more than ``jump_m`` nearer or farther (no hit counts as 10 m; the image border
    repeats itself). Returns (flat indices (E,) int64 of the edges in row-major order, the farthest
    4-neighbour's depth (E,) float32 at each, 10 where that neighbour is no hit)."""
    h, w = depth.shape
    far10 = np.float32(10.0)
    idx = np.empty(h * w, np.int64)
    nbr = np.empty(h * w, np.float32)
    n = 0
    for i in range(h):
        for j in range(w):
            d = depth[i, j]
            if not d > 0:
                continue
            hi, lo = np.float32(-np.inf), np.float32(np.inf)
            for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)):
                ii, jj = min(max(i + di, 0), h - 1), min(max(j + dj, 0), w - 1)
                v = depth[ii, jj]
                v = v if v > 0 else far10
                hi, lo = max(hi, v), min(lo, v)
            if max(hi - d, d - lo) > jump_m:
                idx[n], nbr[n] = i * w + j, hi
                n += 1
    return idx[:n].copy(), nbr[:n].copy()


@njit(cache=True)
def noisy_depth(
    depth, cos_inc, normal, uniform, k_sigma, c0, c1, p_min, unit, edge_idx, edge_depth, edge_drop
):
    """The noisy depth image (H, W) float32 [m], 0 = missing.

    depth, cos_inc (H, W) float32: clean depth (0 = no hit) and incidence cosine; normal, uniform
    (H*W,) float32: standard-normal and [0, 1) draws. Per pixel: axial noise ``normal * k_sigma *
    depth^2``; missing if ``uniform < clip((c0 - cos) / (c0 - c1), p_min, 1)`` (grazing + random
    dropout). Edge pixels ``edge_idx`` take ``edge_depth`` instead when it is > 0 (a flying pixel)
    and are missing where ``edge_drop``. Then quantised to ``unit`` (0: not).
    """
    h, w = depth.shape
    out = np.zeros((h, w), np.float32)
    one = np.float32(1.0)
    span = c0 - c1
    for i in range(h):
        for j in range(w):
            d = depth[i, j]
            if not d > 0:
                continue
            p = min(max((c0 - cos_inc[i, j]) / span, p_min), one)
            if uniform[i * w + j] < p:
                continue
            v = d + normal[i * w + j] * (d * d * k_sigma)
            if unit > 0:
                v = np.float32(np.rint(v / unit)) * unit
            out[i, j] = v
    for e in range(len(edge_idx)):
        i, j = edge_idx[e] // w, edge_idx[e] % w
        if edge_drop[e] or out[i, j] == 0:
            out[i, j] = 0
            continue
        if edge_depth[e] > 0:
            v = edge_depth[e]
            if unit > 0:
                v = np.float32(np.rint(v / unit)) * unit
            out[i, j] = v
    return out


@njit(cache=True)
def noisy_rgb(rgb, normal, sigma):
    """Shaded colours (N, 3) float32 [0-255] plus ``normal * sigma`` (normal (3N,) float32), rounded
    and clipped -> (N, 3) uint8."""
    flat = rgb.reshape(-1)
    out = np.empty(flat.size, np.uint8)
    half, lo, top = np.float32(0.5), np.float32(0.0), np.float32(255.0)
    for i in range(flat.size):
        out[i] = np.uint8(min(max(flat[i] + normal[i] * sigma + half, lo), top))
    return out.reshape(rgb.shape)
