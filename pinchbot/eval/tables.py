"""Result tables (markdown + CSV) built only from episode files on disk.

Every cell reads ``mean ± std (n)``: the mean and the sample standard deviation (ddof 1) over the
n finished episode JSONs of one evaluation folder (``<eval_dir>/episodes/*.json``, written by
:mod:`pinchbot.eval.runner`); the CSV lists n and which folder each cell came from. Under each table,
the comparisons the paper makes (rows that differ in one label: encoder vs encoder for the same
variant, a variant vs its group's reference) get a paired test on the episodes the two rows share
(same goal and run, hence the same initial height and seeds): the mean difference and the p-value of
the two-sided Wilcoxon signed-rank test (:mod:`pinchbot.eval.stats` says why that test), and under
each comparison the smallest difference the test could detect at that n with 80 % power at p < 0.05
(from the observed spread of the paired differences; the method is :mod:`pinchbot.eval.stats`').
Rows of trained policies say where their training stopped and whether the loss reached its plateau
(:func:`pinchbot.utils.training.training_status`).
The sampling-floor note of :mod:`pinchbot.metrics` is printed beside every table.

Metrics (final state vs goal): ``cd`` CD [mm], ``emd`` EMD [mm], ``mse`` squared diameter error
[cm^2] (the paper's "MSE"), ``diam_err`` absolute diameter error [mm], ``n_actions`` executed actions,
``wasted`` the share [%] of executed actions that changed the shape by less than the CD sampling floor
(``pinchbot.control.rollout.wasted_share``; empty for episode files that predate the record).
"""

from __future__ import annotations

import csv
import io
from dataclasses import dataclass, field
from pathlib import Path

from pinchbot.control.rollout import wasted_share
from pinchbot.eval.eval_dir import final_metrics, load_episodes
from pinchbot.eval.stats import ALPHA, POWER, TEST_NAME, PairedTest, mean_std_n, paired_test
from pinchbot.metrics import SAMPLING_FLOOR_NOTE
from pinchbot.utils.io import atomic_write_text
from pinchbot.utils.training import TrainingStatus, training_status

METRICS = {
    "cd": ("CD [mm]", lambda r: final_metrics(r)["cd_mm"], 1),
    "emd": ("EMD [mm]", lambda r: final_metrics(r)["emd_mm"], 1),
    "mse": ("MSE [cm²]", lambda r: final_metrics(r)["diameter_sq_err_cm2"], 2),
    "diam_err": ("Diam. err. [mm]", lambda r: final_metrics(r)["diameter_abs_err_mm"], 1),
    "n_actions": ("# Actions", lambda r: r["n_actions"], 1),
    "wasted": ("Wasted [%]", lambda r: _percent(wasted_share(r["steps"])), 0),
}


def _percent(share: float | None) -> float | None:
    return None if share is None else 100.0 * share


LOWER_IS_BETTER = {"cd", "emd", "mse", "diam_err"}


def pair_key(record: dict) -> tuple:
    """What pairs an episode with its counterpart in another row: goal, run, initial height, goal seed."""
    return (
        round(float(record["goal_cm"]), 6),
        int(record["run"]),
        round(float(record.get("height_m", 0.0)), 6),
        record.get("goal_seed"),
    )


@dataclass
class Cell:
    """mean / sample std (ddof 1) over ``n`` episodes of one metric; ``files`` are the episode JSONs
    used; ``values`` maps each episode's :func:`pair_key` to its value (for the paired tests)."""

    mean: float | None
    std: float | None
    n: int
    files: list = field(default_factory=list)
    values: dict = field(default_factory=dict)

    @classmethod
    def of(cls, records: list[dict], metric: str) -> Cell:
        used = [(r, METRICS[metric][1](r)) for r in records]
        used = [(r, float(v)) for r, v in used if v is not None]
        mean, std, n = mean_std_n(v for _, v in used)
        return cls(mean, std, n, [r["_file"] for r, _ in used], {pair_key(r): v for r, v in used})

    def text(self, digits: int) -> str:
        """``mean ± std (n)``; the std reads ``—`` for a single episode, the cell ``—`` for none."""
        if self.mean is None:
            return "—"
        std = "—" if self.std is None else f"{self.std:.{digits}f}"
        return f"{self.mean:.{digits}f} ± {std} ({self.n})"


def comparison_pairs(rows: list, within: str = "reference") -> list[tuple[int, int]]:
    """Row index pairs (a, b) the paper compares: rows whose labels differ only in the first label
    (encoder vs encoder for the same variant), and rows sharing the first label (the same encoder):
    ``within="reference"`` pairs the group's first row with each other one (Table III: pre-training
    vs none, projection vs none, diffusion vs regression), ``"all"`` every pair of the group (Table I:
    binary vs progress vs sub-goal). Rows with fewer than two labels are not compared."""
    if within not in ("reference", "all"):
        raise ValueError(f"within must be 'reference' or 'all', got {within!r}")
    idx = [i for i, r in enumerate(rows) if len(r.labels) >= 2]
    out, across = [], []
    for a_pos, a in enumerate(idx):
        for b in idx[a_pos + 1 :]:
            la, lb = tuple(rows[a].labels), tuple(rows[b].labels)
            if la[0] != lb[0] and la[1:] == lb[1:]:
                across.append((a, b))
            elif la[0] == lb[0] and la[1:] != lb[1:]:
                first = min(i for i in idx if rows[i].labels[0] == la[0])
                if within == "all" or a == first:
                    out.append((a, b))
    return out + across


def _mde_text(test: PairedTest, digits: int) -> str:
    return "—" if test.mde is None else f"{test.mde:.{digits}f}"


def comparison_label(a: tuple, b: tuple) -> str:
    """``Binary Pred. vs Sub-Goal (PointBERT)``: the labels two rows differ in, then those they share."""
    diff = [k for k in range(len(a)) if a[k] != b[k]]
    same = [a[k] for k in range(len(a)) if k not in diff]
    what = " vs ".join([" ".join(a[k] for k in diff), " ".join(b[k] for k in diff)])
    return f"{what} ({', '.join(same)})" if same else what


@dataclass
class TableRow:
    """One table row: its labels (e.g. ("PointBERT", "Binary Pred.")), the evaluation folder and, for
    a trained policy, its training run folder (where the table reads when training stopped)."""

    labels: tuple
    eval_dir: Path
    run_dir: Path | None = None

    def training(self) -> TrainingStatus | None:
        return None if self.run_dir is None else training_status(self.run_dir)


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
    compare: list = field(default_factory=list)  # [(row a, row b)] for the paired tests
    training: dict = field(default_factory=dict)  # row index -> TrainingStatus (trained rows only)

    def tests(self) -> dict:
        """(row a, row b, group label, metric) -> :class:`PairedTest` of a - b over the paired episodes."""
        return {
            (a, b, g, m): paired_test(self.cells[(a, g, m)].values, self.cells[(b, g, m)].values)
            for a, b in self.compare
            for g, _ in self.groups
            for m in self.metrics
        }

    def tests_markdown(self) -> str:
        """The paired comparisons as a second table (empty without comparisons)."""
        if not self.compare:
            return ""
        cols = [(g, m) for g, _ in self.groups for m in self.metrics]
        head = ["Comparison (Δ = first − second)"] + [(f"{g} " if g else "") + METRICS[m][0] for g, m in cols]
        lines = ["| " + " | ".join(head) + " |", "|" + "---|" * len(head)]
        tests = self.tests()
        for a, b in self.compare:
            vals = []
            for g, m in cols:
                t: PairedTest = tests[(a, b, g, m)]
                text = t.text(METRICS[m][2])
                vals.append(f"**{text}**" if t.p_value is not None and t.p_value < 0.05 else text)
            label = comparison_label(tuple(self.rows[a].labels), tuple(self.rows[b].labels))
            lines.append("| " + " | ".join([label, *vals]) + " |")
            mdes = [_mde_text(tests[(a, b, g, m)], METRICS[m][2]) for g, m in cols]
            lines.append("| " + " | ".join(["↳ detectable Δ", *mdes]) + " |")
        lines += [
            "",
            f"_Paired tests ({TEST_NAME}) on the episodes both rows ran (same goal, run, initial height"
            " and seeds): Δ the mean per-pair difference, p its p-value, (n) the pairs; bold: p < 0.05."
            " With fewer than 6 pairs no difference can reach p < 0.05._",
            "",
            f"_↳ detectable Δ: the smallest mean difference the test finds at p < {ALPHA:g} with"
            f" {100 * POWER:.0f} % power at this n, from the observed spread of the paired differences"
            " (pinchbot.eval.stats.detectable_difference; — below 7 pairs)._",
            "",
        ]
        return "\n".join(lines)

    def markdown(self) -> str:
        cols = [(g, m) for g, _ in self.groups for m in self.metrics]
        head = list(self.row_header) + [(f"{g} " if g else "") + METRICS[m][0] for g, m in cols]
        trained = bool(self.training)
        head += ["Training stopped at [step]"] if trained else []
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
            if trained:
                vals.append(self.training[i].text() if i in self.training else "—")
            lines.append("| " + " | ".join(labels + vals) + " |")
        lines += [
            "",
            f"_{SAMPLING_FLOOR_NOTE}_",
            "",
            "_Mean ± sample std (ddof 1) (n episodes) over the episode files of each row;"
            " bold: best of its group._",
            "",
        ]
        if trained:
            t = next(iter(self.training.values()))
            lines += [
                f"_Training stopped at: the policy's last step; plateau: the first logged step at which the"
                f" mean loss of the last {t.window} steps was within {100 * t.rel_tol:g} % of the"
                f" {t.window} before (pinchbot.utils.training.plateau_step); otherwise the last"
                f" {t.window} steps' change._",
                "",
            ]
        tests = self.tests_markdown()
        return "\n".join(lines) + ("\n" + tests if tests else "")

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
            + ["eval_dir", "run_dir", "stopped_step", "total_steps", "plateau_step"]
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
            t = self.training.get(i)
            train = ["", "", ""] if t is None else [t.step, t.total_steps or "", t.plateau or ""]
            w.writerow(list(row.labels) + vals + [str(row.eval_dir), row.run_dir or "", *train])
        return buf.getvalue()

    def tests_csv(self) -> str:
        """One line per (comparison, group, metric): labels, n pairs, mean difference, p-value."""
        buf = io.StringIO()
        w = csv.writer(buf)
        w.writerow(["a", "b", "group", "metric", "n_pairs", "mean_diff", "p_value", "sd_diff", "mde", "test"])
        for (a, b, g, m), t in self.tests().items():
            w.writerow(
                [
                    " / ".join(self.rows[a].labels),
                    " / ".join(self.rows[b].labels),
                    g,
                    m,
                    t.n_pairs,
                    "" if t.mean_diff is None else f"{t.mean_diff:.6g}",
                    "" if t.p_value is None else f"{t.p_value:.6g}",
                    "" if t.sd_diff is None else f"{t.sd_diff:.6g}",
                    "" if t.mde is None else f"{t.mde:.6g}",
                    t.method,
                ]
            )
        return buf.getvalue()

    def write(self, out_dir: str | Path) -> tuple[Path, Path]:
        """Write ``<name>.md`` and ``<name>.csv`` atomically into ``out_dir`` (and, when the table
        has comparisons, ``<name>_tests.csv``); returns the first two."""
        out_dir = Path(out_dir)
        md, cs = out_dir / f"{self.name}.md", out_dir / f"{self.name}.csv"
        atomic_write_text(md, self.markdown())
        atomic_write_text(cs, self.csv())
        if self.compare:
            atomic_write_text(out_dir / f"{self.name}_tests.csv", self.tests_csv())
        return md, cs


def build_table(
    name: str,
    caption: str,
    row_header: tuple,
    rows: list[TableRow],
    groups: list,
    metrics: list[str],
    within: str = "reference",
) -> Table:
    """Read the episode files of every row and fill each (row, group, metric) cell; the paired tests
    compare the rows :func:`comparison_pairs` (``within``) picks."""
    for m in metrics:
        if m not in METRICS:
            raise ValueError(f"unknown table metric {m!r}; known: {sorted(METRICS)}")
    cells = {}
    for i, row in enumerate(rows):
        for label, goal_cm in groups:
            recs = load_episodes(row.eval_dir, goal_cm)
            for m in metrics:
                cells[(i, label, m)] = Cell.of(recs, m)
    rows = list(rows)
    compare = comparison_pairs(rows, within)
    training = {i: t for i, t in enumerate(r.training() for r in rows) if t is not None}
    return Table(
        name, caption, tuple(row_header), rows, list(groups), list(metrics), cells, compare, training
    )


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
        within="all",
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
        within="all",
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
    """Per-goal summary of one evaluation folder (mean ± sample std (n)), including # actions."""
    recs = load_episodes(eval_dir)
    goals = sorted({float(r["goal_cm"]) for r in recs})
    rows = [TableRow((f"{g:g} cm",), Path(eval_dir)) for g in goals]
    cells = {}
    metrics = ["cd", "emd", "mse", "diam_err", "n_actions", "wasted"]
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
