"""Result tables (markdown + CSV) built only from episode files on disk.

Every number in a table is the mean / std (numpy's population std, ddof 0) over the finished
episode JSONs of one evaluation folder (``<eval_dir>/episodes/*.json``, written by
:mod:`pinchbot.eval.runner`); the CSV lists how many episodes and which folder each cell came from.
The sampling-floor note of :mod:`pinchbot.metrics` is printed beside every table.

Metrics (final state vs goal): ``cd`` CD [mm], ``emd`` EMD [mm], ``mse`` squared diameter error
[cm^2] (the paper's "MSE"), ``diam_err`` absolute diameter error [mm], ``n_actions`` executed actions.
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from pinchbot.eval.eval_dir import load_episodes
from pinchbot.metrics import SAMPLING_FLOOR_NOTE
from pinchbot.utils.io import atomic_write_text

METRICS = {
    "cd": ("CD [mm]", lambda r: r["final"]["cd_mm"], 1),
    "emd": ("EMD [mm]", lambda r: r["final"]["emd_mm"], 1),
    "mse": ("MSE [cm²]", lambda r: r["final"]["diameter_sq_err_cm2"], 2),
    "diam_err": ("Diam. err. [mm]", lambda r: r["final"]["diameter_abs_err_mm"], 1),
    "n_actions": ("# Actions", lambda r: r["n_actions"], 1),
}
LOWER_IS_BETTER = {"cd", "emd", "mse", "diam_err"}


@dataclass
class Cell:
    """mean / std over ``n`` episodes of one metric; ``files`` are the episode JSONs used."""

    mean: float | None
    std: float | None
    n: int
    files: list = field(default_factory=list)

    @classmethod
    def of(cls, records: list[dict], metric: str) -> Cell:
        values = [METRICS[metric][1](r) for r in records]
        values = [float(v) for v in values if v is not None]
        if not values:
            return cls(None, None, 0, [])
        return cls(float(np.mean(values)), float(np.std(values)), len(values), [r["_file"] for r in records])

    def text(self, digits: int) -> str:
        if self.mean is None:
            return "—"
        return f"{self.mean:.{digits}f} ± {self.std:.{digits}f}"


@dataclass
class TableRow:
    """One table row: its labels (e.g. ("PointBERT", "Binary Pred.")) and the evaluation folder."""

    labels: tuple
    eval_dir: Path


@dataclass
class Table:
    """A results table: rows x column groups (a goal, or all goals) x metrics."""

    name: str
    caption: str
    row_header: tuple
    rows: list
    groups: list  # [(label, goal_cm or None)]
    metrics: list
    cells: dict  # (row index, group label, metric) -> Cell

    def markdown(self) -> str:
        cols = [(g, m) for g, _ in self.groups for m in self.metrics]
        head = list(self.row_header) + [(f"{g} " if g else "") + METRICS[m][0] for g, m in cols]
        lines = [f"**{self.caption}**", "", "| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        best = self._best()
        prev_first = None
        for i, row in enumerate(self.rows):
            labels = list(row.labels)
            if labels and labels[0] == prev_first:
                labels[0] = ""
            else:
                prev_first = labels[0] if labels else None
                labels[0] = f"**{labels[0]}**" if labels else ""
            vals = []
            for g, m in cols:
                text = self.cells[(i, g, m)].text(METRICS[m][2])
                vals.append(f"**{text}**" if (i, g, m) in best else text)
            lines.append("| " + " | ".join(labels + vals) + " |")
        lines += [
            "",
            f"_{SAMPLING_FLOOR_NOTE}_",
            "",
            "_Mean ± std (ddof 0) over the episode files of each row; bold: best of its group._",
            "",
        ]
        return "\n".join(lines)

    def _best(self) -> set:
        """Best (lowest) cell per column within each group of rows sharing the first label."""
        best = set()
        groups: dict = {}
        for i, row in enumerate(self.rows):
            groups.setdefault(row.labels[0] if row.labels else "", []).append(i)
        for idx in groups.values():
            if len(idx) < 2:
                continue
            for g, _ in self.groups:
                for m in self.metrics:
                    if m not in LOWER_IS_BETTER:
                        continue
                    vals = [
                        (self.cells[(i, g, m)].mean, i) for i in idx if self.cells[(i, g, m)].mean is not None
                    ]
                    if vals:
                        best.add((min(vals)[1], g, m))
        return best

    def csv(self) -> str:
        buf = io.StringIO()
        w = csv.writer(buf)
        cols = [(g, m) for g, _ in self.groups for m in self.metrics]
        key = [(f"{g.replace(' ', '')}_" if g else "") + m for g, m in cols]
        w.writerow(
            [h.lower().replace(" ", "_") for h in self.row_header]
            + [f"{k}_{s}" for k in key for s in ("mean", "std", "n")]
            + ["eval_dir"]
        )
        for i, row in enumerate(self.rows):
            vals = []
            for g, m in cols:
                c = self.cells[(i, g, m)]
                vals += [
                    "" if c.mean is None else f"{c.mean:.6g}",
                    "" if c.std is None else f"{c.std:.6g}",
                    c.n,
                ]
            w.writerow(list(row.labels) + vals + [str(row.eval_dir)])
        return buf.getvalue()

    def write(self, out_dir: str | Path) -> tuple[Path, Path]:
        """Write ``<name>.md`` and ``<name>.csv`` atomically into ``out_dir``."""
        out_dir = Path(out_dir)
        md, cs = out_dir / f"{self.name}.md", out_dir / f"{self.name}.csv"
        atomic_write_text(md, self.markdown())
        atomic_write_text(cs, self.csv())
        return md, cs


def build_table(
    name: str, caption: str, row_header: tuple, rows: list[TableRow], groups: list, metrics: list[str]
) -> Table:
    """Read the episode files of every row and fill each (row, group, metric) cell."""
    for m in metrics:
        if m not in METRICS:
            raise ValueError(f"unknown table metric {m!r}; known: {sorted(METRICS)}")
    cells = {}
    for i, row in enumerate(rows):
        for label, goal_cm in groups:
            recs = load_episodes(row.eval_dir, goal_cm)
            for m in metrics:
                cells[(i, label, m)] = Cell.of(recs, m)
    return Table(name, caption, tuple(row_header), list(rows), list(groups), list(metrics), cells)


def goal_groups(goals_cm) -> list:
    return [(f"{g:g} cm", float(g)) for g in goals_cm]


def results_table(rows: list[TableRow], goals_cm=(8, 10, 12)) -> Table:
    """Table I: encoder x variant rows; per goal diameter CD, EMD and MSE."""
    return build_table(
        "table1",
        "Table I: Pinch pottery quantitative results (simulation).",
        ("Encoder", "Variant"),
        rows,
        goal_groups(goals_cm),
        ["cd", "emd", "mse", "diam_err"],
    )


def actions_table(rows: list[TableRow]) -> Table:
    """Table II: mean number of actions per method, across goal diameters."""
    return build_table(
        "table2",
        "Table II: Mean actions for each method, across goal diameters (simulation).",
        ("Encoder", "Variant"),
        rows,
        [("", None)],
        ["n_actions"],
    )


def ablation_table(rows: list[TableRow], goal_cm: float = 10.0) -> Table:
    """Table III: ablations of the binary-prediction models on one goal (10 cm)."""
    return build_table(
        "table3",
        f"Table III: Ablation study, binary prediction models on the {goal_cm:g} cm goal (simulation).",
        ("Encoder", "Variant"),
        rows,
        [("", float(goal_cm))],
        ["cd", "emd", "mse", "diam_err"],
    )


def eval_summary(eval_dir: str | Path) -> Table:
    """Per-goal summary of one evaluation folder (mean and std), including # actions."""
    recs = load_episodes(eval_dir)
    goals = sorted({float(r["goal_cm"]) for r in recs})
    rows = [TableRow((f"{g:g} cm",), Path(eval_dir)) for g in goals]
    cells = {}
    metrics = ["cd", "emd", "mse", "diam_err", "n_actions"]
    for i, g in enumerate(goals):
        sub = [r for r in recs if abs(float(r["goal_cm"]) - g) < 1e-6]
        for m in metrics:
            cells[(i, "", m)] = Cell.of(sub, m)
    return Table(
        "summary", f"Evaluation of {Path(eval_dir).name}", ("Goal",), rows, [("", None)], metrics, cells
    )


def write_eval_summary(eval_dir: str | Path) -> tuple[Path, Path] | None:
    """Rebuild ``summary.md`` / ``summary.csv`` of an evaluation folder from its episode files."""
    table = eval_summary(eval_dir)
    if not table.rows:
        return None
    recs = load_episodes(eval_dir)
    stopped = sum(r["stop_reason"] == "gamma" for r in recs)
    md, cs = table.write(eval_dir)
    atomic_write_text(md, md.read_text() + f"Stopped by gamma in {stopped} of {len(recs)} episodes.\n")
    return md, cs
