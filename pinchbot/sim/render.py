"""Pictures of clay states: a few views of one cloud, and a filmstrip of an episode's pinches.

Clouds are (N, 3) [m] in the robot base frame; plots are centred on the stage and labelled in cm.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pinchbot.frames import STAGE_CENTER_XY_M, STAGE_TOP_Z_M
from pinchbot.utils.io import atomic_save_figure

VIEWS = {"side": (10, -90), "oblique": (35, -60), "top": (89, -90)}


def _figure():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _centred_cm(cloud: np.ndarray) -> np.ndarray:
    c = np.asarray(cloud, dtype=np.float64)
    return (c - [STAGE_CENTER_XY_M[0], STAGE_CENTER_XY_M[1], STAGE_TOP_Z_M]) * 100.0


def draw_cloud(
    ax,
    cloud: np.ndarray,
    view: str = "oblique",
    title: str | None = None,
    colour=None,
    size: float = 1.5,
    extent_cm: float = 7.5,
) -> None:
    """Scatter a cloud into a 3D axis, coloured by height unless ``colour`` is given."""
    p = _centred_cm(cloud)
    elev, azim = VIEWS[view]
    c = p[:, 2] if colour is None else colour
    ax.scatter(
        p[:, 0], p[:, 1], p[:, 2], c=c, cmap="copper" if colour is None else None, s=size, linewidths=0
    )
    ax.view_init(elev=elev, azim=azim)
    ax.set_xlim(-extent_cm, extent_cm)
    ax.set_ylim(-extent_cm, extent_cm)
    ax.set_zlim(0, 1.6 * extent_cm)
    ax.set_box_aspect((1, 1, 0.8))
    ax.set_xlabel("x [cm]", fontsize=7)
    ax.set_ylabel("y [cm]", fontsize=7)
    ax.tick_params(labelsize=6)
    if title:
        ax.set_title(title, fontsize=8)


def render_views(
    cloud: np.ndarray, path: str | Path, title: str = "", views=("side", "oblique", "top")
) -> Path:
    """One PNG with ``views`` of a cloud."""
    plt = _figure()
    fig = plt.figure(figsize=(4 * len(views), 4))
    for i, v in enumerate(views):
        draw_cloud(fig.add_subplot(1, len(views), i + 1, projection="3d"), cloud, v, f"{title} ({v})".strip())
    return _save(fig, path)


def render_filmstrip(
    clouds, path: str | Path, titles=None, max_frames: int = 12, view: str = "oblique", columns: int = 6
) -> Path:
    """A grid of frames (evenly spaced over the sequence, always the first and last) as one PNG."""
    plt = _figure()
    n = len(clouds)
    idx = np.unique(np.linspace(0, n - 1, min(max_frames, n)).round().astype(int))
    rows = int(np.ceil(len(idx) / columns))
    cols = min(columns, len(idx))
    fig = plt.figure(figsize=(2.6 * cols, 2.6 * rows))
    for f, i in enumerate(idx):
        ax = fig.add_subplot(rows, cols, f + 1, projection="3d")
        draw_cloud(ax, clouds[i], view, titles[i] if titles else f"state {i}", size=0.8)
    return _save(fig, path)


def render_comparison(
    cloud_a, cloud_b, path: str | Path, labels=("goal", "final"), view: str = "oblique", title: str = ""
) -> Path:
    """Two clouds side by side and overlaid (a in blue, b in orange)."""
    plt = _figure()
    fig = plt.figure(figsize=(12, 4))
    draw_cloud(fig.add_subplot(1, 3, 1, projection="3d"), cloud_a, view, labels[0])
    draw_cloud(fig.add_subplot(1, 3, 2, projection="3d"), cloud_b, view, labels[1])
    ax = fig.add_subplot(1, 3, 3, projection="3d")
    both = np.concatenate([cloud_a, cloud_b])
    colours = ["tab:blue"] * len(cloud_a) + ["tab:orange"] * len(cloud_b)
    draw_cloud(ax, both, "side", f"{labels[0]} (blue) vs {labels[1]} (orange)", colour=colours, size=0.8)
    if title:
        fig.suptitle(title)
    return _save(fig, path)


def _save(fig, path) -> Path:

    fig.tight_layout()
    return atomic_save_figure(fig, path)
