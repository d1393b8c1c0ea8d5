"""Alignment of the wrist camera's cloud to the fixed cameras' cloud: point-to-plane ICP.

The wrist camera's pose comes from the robot's end-effector pose and the hand-eye calibration, both
a few mm / a degree off; the fixed cameras are calibrated once and stay put. So the wrist cloud is
moved onto the fixed cameras' cloud, not the other way round (paper Sec. III-C).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class IcpResult:
    """A rigid correction of the wrist cloud, base frame: ``p_corrected = T[:3, :3] @ p + T[:3, 3]``.

    fitness: fraction of wrist points with a fixed-camera point within the finest distance;
    rmse_m: RMS residual of those [m]; shift_m / angle_deg: how far the correction moves the wrist
    cloud's centroid [m] and rotates it [deg].
    """

    T: np.ndarray
    fitness: float
    rmse_m: float
    shift_m: float
    angle_deg: float


def rotation_angle_deg(R: np.ndarray) -> float:
    """Angle [deg] of a 3x3 rotation."""
    return float(np.rad2deg(np.arccos(np.clip((np.trace(R[:3, :3]) - 1.0) / 2.0, -1.0, 1.0))))


def estimate_normals(points_m: np.ndarray, eye_m, radius_m: float = 0.006) -> np.ndarray:
    """Unit normals (N, 3) of a cloud (N, 3) [m] from its local neighbourhoods (Open3D), turned
    towards the camera at ``eye_m`` that saw it (so they point out of the clay's material)."""
    import open3d as o3d

    if len(points_m) < 3:
        return np.tile([0.0, 0.0, 1.0], (len(points_m), 1))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points_m, np.float64)))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius_m, max_nn=24))
    n = np.asarray(pcd.normals)
    flip = np.einsum("ij,ij->i", n, np.asarray(eye_m) - points_m) < 0
    n[flip] *= -1.0
    return n


def icp_align_wrist(
    wrist_m: np.ndarray,
    fixed_m: np.ndarray,
    wrist_normals: np.ndarray,
    fixed_normals: np.ndarray,
    max_corr_m=(0.03, 0.01, 0.004),
    max_normal_deg: float = 60.0,
    iterations: int = 5,
    max_points: int = 1500,
) -> IcpResult:
    """Point-to-plane ICP of the wrist cloud (N, 3) onto the fixed cameras' cloud (M, 3) [m], base frame.

    Coarse to fine over the correspondence distances ``max_corr_m``, with Huber weights, and a pair
    counts only when its normals (turned towards the cameras that saw them) agree within
    ``max_normal_deg``; at most ``max_points`` wrist points are used. The wrist camera sees the
    inside of the bowl, the side cameras the outside,
    and the two faces of a wall lie a wall's thickness apart with opposite normals, so without this
    check the inner wall would be pulled onto the outer one.
    """
    from scipy.spatial import cKDTree

    src, src_n = np.asarray(wrist_m, np.float64), np.asarray(wrist_normals, np.float64)
    if len(src) > max_points:  # an even subset: enough to fix 6 degrees of freedom, and much faster
        keep = np.linspace(0, len(src) - 1, max_points).astype(np.int64)
        src, src_n = src[keep], src_n[keep]
    dst, dst_n = np.asarray(fixed_m, np.float64), np.asarray(fixed_normals, np.float64)
    tree = cKDTree(dst)
    c = src.mean(axis=0)
    R, t = np.eye(3), np.zeros(3)
    cos_max = np.cos(np.deg2rad(max_normal_deg))
    fitness, rmse = 0.0, np.inf
    for dist in max_corr_m:
        for _ in range(iterations):
            p = (src - c) @ R.T + c + t
            d, j = tree.query(p, k=1, distance_upper_bound=dist)
            ok = np.isfinite(d)
            ok[ok] &= np.einsum("ij,ij->i", src_n[ok] @ R.T, dst_n[j[ok]]) > cos_max
            if ok.sum() < 6:
                break
            q, n = dst[j[ok]], dst_n[j[ok]]
            r = np.einsum("ij,ij->i", p[ok] - q, n)
            J = np.concatenate([np.cross(p[ok] - c - t, n), n], axis=1)
            huber = dist / 3.0
            w = np.where(np.abs(r) <= huber, 1.0, huber / np.maximum(np.abs(r), 1e-12))
            H = J.T @ (J * w[:, None])
            # A weak prior towards no correction (1e-3 of the mean curvature per axis): motions the
            # shape does not constrain (turning a round bowl about its axis) stay put instead of drifting.
            lam = 1e-3 * np.repeat([np.trace(H[:3, :3]) / 3, np.trace(H[3:, 3:]) / 3], 3) + 1e-12
            prior = np.concatenate([_matrix_rotvec(R), t])
            x = -np.linalg.solve(H + np.diag(lam), J.T @ (w * r) + lam * prior)
            dR = _rotvec_matrix(x[:3])
            R, t = dR @ R, dR @ t + x[3:]
            fitness, rmse = ok.mean(), float(np.sqrt(np.mean(r**2)))
            if np.linalg.norm(x[:3]) < 2e-5 and np.linalg.norm(x[3:]) < 2e-6:
                break
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, c + t - R @ c
    shift = float(np.linalg.norm(t))
    return IcpResult(T, float(fitness), rmse, shift, rotation_angle_deg(T))


def _matrix_rotvec(R: np.ndarray) -> np.ndarray:
    """Rotation vector of a 3x3 rotation (the small angles ICP corrects; exact below ~179 deg)."""
    angle = np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))
    axis = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if angle < 1e-9:
        return axis / 2.0
    return axis * (angle / (2.0 * np.sin(angle)))


def _rotvec_matrix(w: np.ndarray) -> np.ndarray:
    """Rotation matrix of a rotation vector (Rodrigues)."""
    a = np.linalg.norm(w)
    if a < 1e-12:
        return np.eye(3)
    k = w / a
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * K @ K
