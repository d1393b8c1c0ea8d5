"""``pinchbot dataset show``: one PNG with an episode's clouds (top and side views) and its actions."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pinchbot.data.episode import Episode
from pinchbot.frames import ACTION_NAMES, STAGE_CENTER_XY_M
from pinchbot.utils.io import atomic_write_bytes


def plot_episode(ep: Episode, out_png: str | Path, title: str = "", n_clouds: int = 4) -> Path:
    """Write a PNG: ``n_clouds`` states (first ... final) from above and from the side, in mm
    relative to the stage centre, and the 7 action dimensions over the pinch index."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    picks = np.unique(np.linspace(0, len(ep.clouds) - 1, max(2, n_clouds)).round().astype(int))
    fig = plt.figure(figsize=(3.2 * len(picks), 10))
    grid = fig.add_gridspec(4, len(picks), height_ratios=[1, 0.7, 0.6, 0.6])
    cx, cy = STAGE_CENTER_XY_M
    for col, j in enumerate(picks):
        p = ep.clouds[j]
        xy_mm = (p[:, :2] - np.array([cx, cy])) * 1000
        ax = fig.add_subplot(grid[0, col])
        ax.scatter(xy_mm[:, 0], xy_mm[:, 1], s=0.5, c=p[:, 2], cmap="viridis")
        ax.set_aspect("equal")
        ax.set_title(f"state {j}" + (" (final)" if j == len(ep.clouds) - 1 else ""))
        ax.set_xlabel("x - stage [mm]")
        if col == 0:
            ax.set_ylabel("y - stage [mm]")
        if j < ep.length:  # where the next pinch goes
            a = ep.actions[j]
            ax.plot((a[0] - cx) * 1000, (a[1] - cy) * 1000, "r+", ms=10)
        ax2 = fig.add_subplot(grid[1, col])
        ax2.scatter(xy_mm[:, 0], p[:, 2] * 1000, s=0.5, c="k")
        ax2.set_aspect("equal")
        ax2.set_xlabel("x - stage [mm]")
        if col == 0:
            ax2.set_ylabel("z [mm]")
    t = np.arange(ep.length)
    ax = fig.add_subplot(grid[2, :])
    for k, scale, name in (
        (0, 1000, "x [mm]"),
        (1, 1000, "y [mm]"),
        (2, 1000, "z [mm]"),
        (6, 1000, "d [mm]"),
    ):
        ax.plot(
            t,
            ep.actions[:, k] * scale - (np.array(STAGE_CENTER_XY_M[k]) * 1000 if k < 2 else 0),
            label=name + (" - stage" if k < 2 else ""),
        )
    ax.legend(ncol=4, fontsize=8)
    ax.set_ylabel("mm")
    ax = fig.add_subplot(grid[3, :])
    for k in (3, 4, 5):
        ax.plot(t, ep.actions[:, k], label=ACTION_NAMES[k])
    ax.legend(ncol=3, fontsize=8)
    ax.set_ylabel("deg")
    ax.set_xlabel("pinch index t")
    fig.suptitle(
        title
        or f"{ep.length} pinches, goal diameter {ep.goal_diameter_m * 100:.1f} cm, "
        f"height {ep.initial_height_m * 100:.1f} cm, source {ep.source}"
    )
    fig.tight_layout()
    import io

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=90)
    plt.close(fig)
    atomic_write_bytes(out_png, buf.getvalue())
    return Path(out_png)
