"""The paper's claims against this package's evaluations, one table: ``claims.md`` and ``claims.json``.

Each claim is one comparison the paper's Tables I-III make (the rows :func:`pinchbot.eval.tables.
comparison_pairs` pairs: PointBERT vs PointNet per variant; binary vs progress vs sub-goal guidance per
encoder; pre-training, collision projection and diffusion vs their ablations; PointNet's extra
pinches in Table II), with the paper's two numbers beside it, this package's paired difference over
the episodes both rows ran (its Wilcoxon p and the smallest difference the test could detect at
that n) and a verdict (:func:`pinchbot.eval.stats.verdict`): reproduced, contradicted or
undetermined. Every number on the right is read from the episode files; the paper's are the
constants below, copied from its tables (real-robot results, mean ± std over 3 runs per variant, so
they are the claims to test, never results of this package).
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

from pinchbot.eval.eval_dir import load_episodes
from pinchbot.eval.stats import ALPHA, POWER, TEST_NAME, VERDICTS, PairedTest, paired_test, verdict
from pinchbot.eval.tables import METRICS, Cell, TableRow, comparison_label, comparison_pairs
from pinchbot.utils.io import atomic_write_text
from pinchbot.utils.training import TrainingStatus

_PB, _PN = "PointBERT", "DP3 PointNet"
_BIN, _CONT, _SUB = "Binary Pred.", "Cont. Guid.", "Sub-Goal"


def _cells(cd, emd, mse) -> dict:
    return {"cd": cd, "emd": emd, "mse": mse}


# The paper's Table I ("Pinch Pottery Quantitative Results"): (encoder, variant) -> goal [cm] ->
# metric -> (mean, std). CD and EMD in mm; "mse" is the paper's MSE column as printed (this package
# reads it as the squared diameter error, cm², see pinchbot.eval.tables.METRICS).
PAPER_TABLE1 = {
    (_PB, _BIN): {
        8.0: _cells((9.1, 0.5), (7.8, 0.6), (0.02, 0.02)),
        10.0: _cells((7.1, 0.2), (6.3, 0.5), (0.05, 0.02)),
        12.0: _cells((7.9, 0.0), (7.2, 0.2), (0.87, 0.18)),
    },
    (_PB, _CONT): {
        8.0: _cells((9.9, 0.5), (9.2, 0.5), (0.02, 0.01)),
        10.0: _cells((7.3, 0.2), (6.5, 0.4), (0.36, 0.06)),
        12.0: _cells((8.2, 0.3), (7.2, 0.4), (1.29, 0.68)),
    },
    (_PB, _SUB): {
        8.0: _cells((8.2, 0.3), (6.9, 0.5), (0.04, 0.04)),
        10.0: _cells((9.5, 0.6), (8.7, 1.0), (0.73, 0.07)),
        12.0: _cells((9.9, 0.8), (9.5, 0.6), (3.48, 0.62)),
    },
    (_PN, _BIN): {
        8.0: _cells((9.2, 0.6), (8.6, 0.7), (0.18, 0.09)),
        10.0: _cells((7.2, 0.3), (6.5, 0.4), (0.10, 0.10)),
        12.0: _cells((9.9, 0.4), (9.3, 0.7), (1.38, 0.54)),
    },
    (_PN, _CONT): {
        8.0: _cells((8.5, 0.9), (8.6, 1.1), (0.62, 0.48)),
        10.0: _cells((7.0, 0.2), (6.5, 0.4), (0.39, 0.13)),
        12.0: _cells((9.2, 0.2), (8.7, 0.1), (1.32, 0.11)),
    },
    (_PN, _SUB): {
        8.0: _cells((9.1, 1.1), (7.9, 0.8), (0.06, 0.05)),
        10.0: _cells((9.6, 0.3), (9.1, 0.5), (1.11, 0.31)),
        12.0: _cells((10.2, 0.3), (9.9, 0.6), (3.88, 0.85)),
    },
}
# The paper's Table II ("Mean Actions for Each Method", across goal diameters): (mean, std).
PAPER_TABLE2 = {
    (_PB, _BIN): (28.4, 2.6),
    (_PB, _CONT): (33.3, 10.7),
    (_PB, _SUB): (34.8, 5.3),
    (_PN, _BIN): (51.3, 18.5),
    (_PN, _CONT): (57.4, 17.5),
    (_PN, _SUB): (35.4, 4.2),
}
# The paper's Table III ("Ablation Study", binary prediction models on the 10 cm goal).
PAPER_TABLE3_GOAL_CM = 10.0
PAPER_TABLE3 = {
    (_PB, "Pretraining"): _cells((7.1, 0.2), (6.3, 0.5), (0.05, 0.02)),
    (_PB, "No pretraining"): _cells((7.4, 0.2), (6.6, 0.3), (0.78, 0.05)),
    (_PB, "No col. proj."): _cells((7.7, 0.3), (7.9, 0.1), (1.02, 0.25)),
    (_PB, "Regression"): _cells((18.9, 1.9), (17.7, 1.7), (7.75, 2.26)),
    (_PN, "Pretraining"): _cells((7.2, 0.3), (6.5, 0.4), (0.10, 0.10)),
    (_PN, "No pretraining"): _cells((8.3, 0.5), (7.7, 0.7), (0.80, 0.91)),
    (_PN, "No col. proj."): _cells((7.5, 0.1), (7.1, 0.2), (0.64, 0.09)),
    (_PN, "Regression"): _cells((20.7, 0.4), (20.9, 0.1), (9.86, 0.28)),
}
# What each comparison asks, by the labels the two rows differ in.
FINDINGS = {
    (_PB, _PN): "PointBERT vs PointNet",
    (_BIN, _CONT): "binary vs progress guidance",
    (_BIN, _SUB): "binary vs sub-goal conditioning",
    (_CONT, _SUB): "progress guidance vs sub-goal conditioning",
    ("Pretraining", "No pretraining"): "pre-training",
    ("Pretraining", "No col. proj."): "collision projection",
    ("Pretraining", "Regression"): "diffusion vs regression",
    ("No pretraining", "No col. proj."): "no pre-training vs no projection",
    ("No pretraining", "Regression"): "no pre-training vs regression",
    ("No col. proj.", "Regression"): "no projection vs regression",
}


@dataclass(frozen=True)
class Claim:
    """One comparison of the paper: rows ``a`` and ``b`` (labels) of Table ``table`` on ``metric``
    (a :data:`pinchbot.eval.tables.METRICS` key) at goal ``goal_cm`` (None: all goals), and the
    paper's two means (Δ = a - b)."""

    table: str
    a: tuple
    b: tuple
    goal_cm: float | None
    metric: str
    paper_a: float
    paper_b: float

    @property
    def paper_diff(self) -> float:
        return round(self.paper_a - self.paper_b, 6)

    @property
    def finding(self) -> str:
        diff = tuple(x for x, y in zip(self.a, self.b) if x != y) + tuple(
            y for x, y in zip(self.a, self.b) if x != y
        )
        name = FINDINGS.get(diff, comparison_label(self.a, self.b).split(" (")[0])
        return "PointNet's extra pinches" if self.table == "II" and diff == (_PB, _PN) else name


def _rows(labels) -> list[TableRow]:
    return [TableRow(tuple(lab), Path()) for lab in labels]


def paper_claims(metrics=("cd",)) -> list[Claim]:
    """Every comparison Tables I-III make (the same pairs the package's tables test), on ``metrics``
    for Tables I and III and on # actions for Table II (there only PointBERT vs PointNet, the finding
    the paper draws from it), each with the paper's numbers."""
    for m in metrics:
        if m not in ("cd", "emd", "mse"):
            raise ValueError(f"claims metrics must be among cd, emd, mse (the paper's), got {m!r}")
    out = []
    t1 = _rows(PAPER_TABLE1)
    for i, j in comparison_pairs(t1, "all"):
        a, b = t1[i].labels, t1[j].labels
        for goal in PAPER_TABLE1[a]:
            for m in metrics:
                pa, pb = PAPER_TABLE1[a][goal][m][0], PAPER_TABLE1[b][goal][m][0]
                out.append(Claim("I", a, b, goal, m, pa, pb))
    t2 = _rows(PAPER_TABLE2)
    for i, j in comparison_pairs(t2, "all"):
        a, b = t2[i].labels, t2[j].labels
        if a[0] != b[0]:
            out.append(Claim("II", a, b, None, "n_actions", PAPER_TABLE2[a][0], PAPER_TABLE2[b][0]))
    t3 = _rows(PAPER_TABLE3)
    for i, j in comparison_pairs(t3, "reference"):
        a, b = t3[i].labels, t3[j].labels
        for m in metrics:
            out.append(
                Claim("III", a, b, PAPER_TABLE3_GOAL_CM, m, PAPER_TABLE3[a][m][0], PAPER_TABLE3[b][m][0])
            )
    return out


@dataclass(frozen=True)
class ClaimResult:
    """A claim, this package's paired test of it, the verdict and both rows' training status."""

    claim: Claim
    test: PairedTest
    verdict: str
    training_a: TrainingStatus | None = None
    training_b: TrainingStatus | None = None

    def as_dict(self) -> dict:
        c, t = self.claim, self.test
        return {
            "table": c.table,
            "finding": c.finding,
            "a": list(c.a),
            "b": list(c.b),
            "goal_cm": c.goal_cm,
            "metric": c.metric,
            "paper": {"a": c.paper_a, "b": c.paper_b, "diff": c.paper_diff},
            "here": {
                "n_pairs": t.n_pairs,
                "mean_diff": t.mean_diff,
                "p_value": t.p_value,
                "sd_diff": t.sd_diff,
                "detectable_diff": t.mde,
            },
            "verdict": self.verdict,
            "training": {
                "a": _training_dict(self.training_a),
                "b": _training_dict(self.training_b),
            },
        }


def _training_dict(t: TrainingStatus | None) -> dict | None:
    if t is None:
        return None
    return {"step": t.step, "total_steps": t.total_steps, "plateau_step": t.plateau, "finished": t.finished}


def _values(row: TableRow | None, goal_cm: float | None, metric: str) -> dict:
    if row is None:
        return {}
    return Cell.of(load_episodes(row.eval_dir, goal_cm), metric).values


def evaluate_claims(claims: list[Claim], rows: dict) -> list[ClaimResult]:
    """Test each claim on the episode files of its rows: ``rows[(table, labels)]`` is the
    :class:`TableRow` of that table's row (a missing row, or one without episodes, tests nothing)."""
    out = []
    for c in claims:
        ra, rb = rows.get((c.table, c.a)), rows.get((c.table, c.b))
        test = paired_test(_values(ra, c.goal_cm, c.metric), _values(rb, c.goal_cm, c.metric))
        out.append(
            ClaimResult(
                c,
                test,
                verdict(test, c.paper_diff),
                None if ra is None else ra.training(),
                None if rb is None else rb.training(),
            )
        )
    return out


@dataclass
class ClaimsTable:
    """The claims, tested: ``markdown()`` / ``as_dict()``, written by ``write()``."""

    results: list
    caption: str = "The paper's claims (Tables I-III) against this package's evaluations"

    def counts(self) -> dict:
        return {v: sum(r.verdict == v for r in self.results) for v in VERDICTS}

    def summary_markdown(self) -> str:
        """One row per finding (and metric): how many of its comparisons each verdict got, with the
        ranges of the paper's and this package's differences and of the detectable difference (the
        README's block; ``markdown()`` has every comparison)."""
        groups: dict = {}
        for r in self.results:
            groups.setdefault((r.claim.finding, r.claim.metric), []).append(r)
        lines = [
            f"{len(self.results)} comparisons of the paper's Tables I-III: {self._counts_text()}.",
            "",
            "| Finding | Metric | Comparisons | Paper Δ | Here Δ | Detectable Δ | Reproduced | Contradicted "
            "| Undetermined |",
            "|" + "---|" * 9,
        ]
        # The findings Table III asks first (the ablations), then Table I's and II's, by where each
        # finding is first asked.
        rank = {"III": 0, "I": 1, "II": 2}
        order = sorted(groups, key=lambda k: rank[groups[k][0].claim.table])
        for finding, metric in order:
            rs = groups[(finding, metric)]
            digits = METRICS[metric][2]
            tested = [r for r in rs if r.test.mean_diff is not None]
            mdes = [r.test.mde for r in tested if r.test.mde is not None]
            counts = [sum(r.verdict == v for r in rs) for v in VERDICTS]
            cells = [
                finding,
                METRICS[metric][0],
                f"{len(rs)} (Table {'/'.join(dict.fromkeys(r.claim.table for r in rs))})",
                _span([r.claim.paper_diff for r in rs], digits, signed=True),
                _span([r.test.mean_diff for r in tested], digits, signed=True),
                _span(mdes, digits, signed=False),
                *(str(n) for n in counts),
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines += [
            "",
            "_Δ = first − second of each comparison (e.g. pre-trained − not); ranges over the finding's"
            " comparisons (goals, encoders, variants). Verdicts as in the full table._",
            "",
        ]
        return "\n".join(lines)

    def _counts_text(self) -> str:
        return ", ".join(f"{n} {v}" for v, n in self.counts().items())

    def markdown(self) -> str:
        lines = [
            f"**{self.caption}**",
            "",
            self.summary_markdown(),
            "",
            f"{len(self.results)} comparisons: {self._counts_text()}.",
            "",
            "| Table | Finding | Comparison (Δ = first − second) | Goal | Metric | Paper: first, second (Δ) "
            "| Here: Δ, p (pairs) | Detectable Δ | Plateau reached (first / second) | Verdict |",
            "|" + "---|" * 10,
        ]
        for r in self.results:
            c, t = r.claim, r.test
            digits = METRICS[c.metric][2]
            paper = f"{c.paper_a:g}, {c.paper_b:g} ({c.paper_diff:+.{digits}f})"
            mde = "—" if t.mde is None else f"{t.mde:.{digits}f}"
            goal = "all" if c.goal_cm is None else f"{c.goal_cm:g} cm"
            plateau = f"{_plateau_text(r.training_a)} / {_plateau_text(r.training_b)}"
            cells = [
                c.table,
                c.finding,
                comparison_label(c.a, c.b),
                goal,
                METRICS[c.metric][0],
                paper,
                t.text(digits) if t.n_pairs else "not evaluated",
                mde,
                plateau,
                f"**{r.verdict}**" if r.verdict != "undetermined" else r.verdict,
            ]
            lines.append("| " + " | ".join(cells) + " |")
        lines += [
            "",
            "_Paper: the paper's own means (real robot, 3 runs per variant; Tables I-III). Here: the mean"
            f" per-pair difference over the episodes both rows ran in simulation (same goal, run, initial"
            f" height and seeds), its {TEST_NAME} p-value and the pairs; detectable Δ: the smallest mean"
            f" difference that test finds at p < {ALPHA:g} with {100 * POWER:.0f} % power at this n, from"
            " the observed spread of the paired differences (pinchbot.eval.stats.detectable_difference;"
            " — below 7 pairs). Verdict: reproduced = p < 0.05 with the paper's sign; contradicted ="
            " p < 0.05 with the other sign, or not significant although the detectable Δ is at most the"
            " paper's |Δ|; undetermined = not significant and the paper's |Δ| is below the detectable Δ."
            " Plateau: whether each row's training loss reached its plateau"
            " (pinchbot.utils.training.plateau_step) before training stopped._",
            "",
        ]
        return "\n".join(lines)

    def as_dict(self) -> dict:
        return {
            "format": "pinchbot-claims",
            "test": TEST_NAME,
            "alpha": ALPHA,
            "power": POWER,
            "counts": self.counts(),
            "claims": [r.as_dict() for r in self.results],
        }

    def write(self, out_dir: str | Path) -> tuple[Path, Path]:
        """Write ``claims.md`` and ``claims.json`` atomically into ``out_dir``; returns both."""
        out_dir = Path(out_dir)
        md, js = out_dir / "claims.md", out_dir / "claims.json"
        atomic_write_text(md, self.markdown())
        atomic_write_text(js, json.dumps(self.as_dict(), indent=1) + "\n")
        return md, js


def _span(values, digits: int, signed: bool) -> str:
    """``-8.4 to -7.5`` (or one value, or ``—``) for the values of a finding's comparisons."""
    if not values:
        return "—"
    fmt = f"{{:{'+' if signed else ''}.{digits}f}}"
    lo, hi = fmt.format(min(values)), fmt.format(max(values))
    return lo if lo == hi else f"{lo} to {hi}"


def _plateau_text(t: TrainingStatus | None) -> str:
    if t is None:
        return "—"
    return "yes" if t.reached else "no"


def claims_table(rows: dict, metrics=("cd",), caption: str | None = None) -> ClaimsTable:
    """The claims table of an experiment: ``rows[(table, labels)]`` its rows' :class:`TableRow`
    (Table "I" and "II" rows are Table I's evaluations; "III" Table III's)."""
    results = evaluate_claims(paper_claims(metrics), rows)
    return ClaimsTable(results) if caption is None else ClaimsTable(results, caption)
