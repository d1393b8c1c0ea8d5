"""A steering run's episode log (``log.csv``) and its learning curve (``learning_curve.png``)."""

from __future__ import annotations

import csv
import io
from pathlib import Path

import numpy as np

from pinchbot.utils.io import atomic_save_figure, atomic_write_text

LOG = "log.csv"
CURVE = "learning_curve.png"
COLUMNS = ("episode", "step", "pinches", "return", "final_cd_mm", "n_actions", "stopped", "torn", "wall_s")


def write_log(run_dir: str | Path, rows: list[dict]) -> None:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=COLUMNS)
    w.writeheader()
    w.writerows({k: r[k] for k in COLUMNS} for r in rows)
    atomic_write_text(Path(run_dir) / LOG, buf.getvalue())


def read_log(run_dir: str | Path) -> list[dict]:
    """The logged episodes (numbers as floats / ints); [] without a log."""
    path = Path(run_dir) / LOG
    if not path.exists():
        return []
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    ints = {"episode", "step", "pinches", "n_actions", "stopped", "torn"}
    return [{k: (int(v) if k in ints else float(v)) for k, v in r.items()} for r in rows]


def _smooth(y: np.ndarray, k: int) -> np.ndarray:
    if len(y) < k or k < 2:
        return y
    c = np.cumsum(np.insert(y, 0, 0.0))
    head = [y[: i + 1].mean() for i in range(k - 1)]
    return np.concatenate([head, (c[k:] - c[:-k]) / k])


def plot_learning_curve(run_dir: str | Path, reference: dict | None = None) -> Path | None:
    """Final CD [mm] and return per episode against simulator pinches (moving mean of 10 episodes).

    reference: optional ``{"label": cd_mm}`` horizontal lines (e.g. the base policy's mean)."""
    rows = read_log(run_dir)
    if not rows:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    x = np.array([r["pinches"] for r in rows], float)
    fig, axes = plt.subplots(1, 2, figsize=(9, 3.4))
    for ax, key, label in (
        (axes[0], "final_cd_mm", "final CD to the goal [mm]"),
        (axes[1], "return", "episode return [mm]"),
    ):
        y = np.array([r[key] for r in rows], float)
        ax.plot(x, y, ".", alpha=0.3, color="tab:blue", label="episode")
        ax.plot(x, _smooth(y, 10), "-", color="tab:blue", label="mean of 10")
        ax.set_xlabel("simulator pinches")
        ax.set_ylabel(label)
        ax.grid(alpha=0.3)
    for name, value in (reference or {}).items():
        axes[0].axhline(value, ls="--", color="gray", label=name)
    axes[0].legend(fontsize=8)
    fig.suptitle(f"latent-noise steering: {len(rows)} episodes, {int(x[-1])} pinches")
    fig.tight_layout()
    return atomic_save_figure(fig, Path(run_dir) / CURVE)
