"""Shape metrics between point clouds, and the one bowl-diameter measure used everywhere.

All inputs are clouds (N, 3) in metres; the ``*_mm`` functions return millimetres.

* Chamfer distance (CD): the SUM of the two directional mean nearest-neighbour distances,
  Euclidean (not squared): ``mean_x min_y |x-y| + mean_y min_x |x-y|``.
* Earth mover's distance (EMD): the mean Euclidean distance under the exact optimal one-to-one
  matching (scipy's ``linear_sum_assignment``) of two clouds of equal size, at most
  ``EMD_MAX_POINTS`` (10 000) points each: the dense cost matrix grows as N^2 (20 000 points took
  24 s and 3.2 GB), so larger clouds are refused with a message (subsample them first).
* Bowl diameter: twice the radius of the circle about the bowl's vertical axis that contains
  ``fraction`` (default 95 %) of the xy-projected points. The axis is the mean of the
  xy-projected points (the clouds are samples of the clay's visible surface, so for a bowl the mean
  lies on its axis). The collision projection uses the same circle.

Sampling floor: two independent 2048-point samplings of one and the same clay surface already differ
by about ``SAMPLING_FLOOR_MM`` in CD and EMD; differences below that are noise.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from scipy.spatial.distance import cdist

from pinchbot.utils.io import validate_cloud

DIAMETER_FRACTION = 0.95
EMD_MAX_POINTS = 10_000
# Measured with benchmarks/bench_sim.py: two 2048-point samplings of demonstrator bowls of 8-12 cm.
SAMPLING_FLOOR_MM = {"cd": 4.2, "emd": 4.0}
SAMPLING_FLOOR_NOTE = (
    "Sampling floor: two independent 2048-point samplings of one surface differ by about "
    f"{SAMPLING_FLOOR_MM['cd']:.1f} mm CD and {SAMPLING_FLOOR_MM['emd']:.1f} mm EMD."
)


def chamfer_distance(a, b) -> float:
    """Chamfer distance [m] between clouds (N, 3) and (M, 3): sum of both directional means."""
    a = validate_cloud(a, "cloud a")
    b = validate_cloud(b, "cloud b")
    d_ab, _ = cKDTree(b).query(a, k=1)
    d_ba, _ = cKDTree(a).query(b, k=1)
    return float(d_ab.mean() + d_ba.mean())


def earth_movers_distance(a, b) -> float:
    """Exact EMD [m]: mean distance under the optimal one-to-one matching of equal-size clouds."""
    a = validate_cloud(a, "cloud a")
    b = validate_cloud(b, "cloud b")
    if len(a) != len(b):
        raise ValueError(f"EMD needs clouds of equal size, got {len(a)} and {len(b)} points")
    if len(a) > EMD_MAX_POINTS:
        gb = len(a) ** 2 * 8 / 1e9
        raise ValueError(
            f"EMD of {len(a)}-point clouds needs a {gb:.1f} GB cost matrix; the limit is {EMD_MAX_POINTS} "
            "points per cloud: subsample both clouds (e.g. to 2048 points) first"
        )
    cost = cdist(a, b)
    rows, cols = linear_sum_assignment(cost)
    return float(cost[rows, cols].mean())


def bowl_axis_xy(points) -> np.ndarray:
    """The bowl's vertical axis (x, y) [m]: the mean of the xy-projected points."""
    p = validate_cloud(points, "cloud")
    return p[:, :2].mean(axis=0)


def bowl_radius(points, fraction: float = DIAMETER_FRACTION, axis_xy=None) -> float:
    """Radius [m] of the circle about the axis that contains ``fraction`` of the xy points."""
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    p = validate_cloud(points, "cloud")
    centre = bowl_axis_xy(p) if axis_xy is None else np.asarray(axis_xy, dtype=np.float64)
    r = np.linalg.norm(p[:, :2] - centre, axis=1)
    return float(np.quantile(r, fraction))


def bowl_diameter(points, fraction: float = DIAMETER_FRACTION) -> float:
    """Bowl diameter [m] (see the module docstring)."""
    return 2.0 * bowl_radius(points, fraction)


def chamfer_mm(a, b) -> float:
    return 1000.0 * chamfer_distance(a, b)


def emd_mm(a, b) -> float:
    return 1000.0 * earth_movers_distance(a, b)


def bowl_diameter_mm(points) -> float:
    return 1000.0 * bowl_diameter(points)


def compare_clouds(a, b, with_emd: bool = True) -> dict:
    """All shape metrics of cloud ``a`` against cloud ``b`` (e.g. final state vs goal), in mm."""
    out = {"cd_mm": chamfer_mm(a, b)}
    if with_emd:
        out["emd_mm"] = emd_mm(a, b)
    da, db = bowl_diameter_mm(a), bowl_diameter_mm(b)
    out.update(
        diameter_a_mm=da,
        diameter_b_mm=db,
        diameter_abs_err_mm=abs(da - db),
        # The paper's "MSE": squared difference of the diameters, reported in cm^2 like its tables.
        diameter_sq_err_cm2=((da - db) / 10.0) ** 2,
    )
    return out
