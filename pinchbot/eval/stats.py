"""Statistics of the result tables: per-cell mean ± sample std (n) and paired comparisons of two rows.

A table cell summarises one metric over the episodes of one evaluation folder: the mean, the sample
standard deviation (ddof 1, as the paper reports) and the number of episodes.

Two rows of a table ran the same held-out goals from the same cylinders with the same seeds, so
their episodes pair up by (goal, run): the comparison is a paired test on the per-pair differences.
The test is the two-sided Wilcoxon signed-rank test (``scipy.stats.wilcoxon``), chosen over a paired
bootstrap because a cell holds about 9 pairs: the signed-rank test is exact at that size (no
resampling noise, no seed, no anti-conservative small-sample bootstrap interval) and makes no
normality assumption, which matters because one failed episode (the policy stopping early) is an
outlier of several millimetres. With ties or zero differences scipy falls back to the normal
approximation. With n pairs the smallest attainable p-value is 2 / 2**n (0.0625 at n = 5, 0.0039 at
n = 9), so fewer than 6 pairs can never reach p < 0.05.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np

TEST_NAME = "Wilcoxon signed-rank, two-sided"


def _finite(values: Iterable) -> list[float]:
    out = []
    for v in values:
        if v is None:
            continue
        v = float(v)
        if math.isfinite(v):
            out.append(v)
    return out


def mean_std_n(values: Iterable) -> tuple[float | None, float | None, int]:
    """(mean, sample standard deviation with ddof 1, n) of the finite values (None and NaN dropped).

    The mean is None without values; the std is None with fewer than two (undefined, not 0).
    """
    vals = _finite(values)
    n = len(vals)
    if n == 0:
        return None, None, 0
    mean = float(np.mean(vals))
    std = float(np.std(vals, ddof=1)) if n >= 2 else None
    return mean, std, n


@dataclass(frozen=True)
class PairedTest:
    """A paired comparison of A against B on their common keys.

    n_pairs: keys present (with a finite value) in both. mean_diff: mean of A - B over the pairs (the
    metric's unit; negative = A lower). p_value: two-sided Wilcoxon signed-rank p, None with fewer
    than 2 pairs. method: the test's name.
    """

    n_pairs: int
    mean_diff: float | None
    p_value: float | None
    method: str = TEST_NAME

    def text(self, digits: int) -> str:
        """``Δ -1.2, p 0.004 (9)``; ``—`` without pairs."""
        if self.mean_diff is None:
            return "—"
        p = (
            "—"
            if self.p_value is None
            else (f"{self.p_value:.2g}" if self.p_value < 0.01 else f"{self.p_value:.2f}")
        )
        return f"Δ {self.mean_diff:+.{digits}f}, p {p} ({self.n_pairs})"


def paired_test(a: Mapping[Hashable, float], b: Mapping[Hashable, float]) -> PairedTest:
    """Wilcoxon signed-rank test of A - B over the keys both hold (e.g. (goal_cm, run, seed)).

    a, b: key -> metric value of one episode; keys in only one of them, and None / NaN values, are
    left out. All differences zero gives p = 1.
    """
    keys = [k for k in a if k in b]
    pairs = [(a[k], b[k]) for k in keys if _finite([a[k]]) and _finite([b[k]])]
    n = len(pairs)
    if n == 0:
        return PairedTest(0, None, None)
    diff = np.array([float(x) - float(y) for x, y in pairs])
    mean_diff = float(diff.mean())
    if n < 2:
        return PairedTest(n, mean_diff, None)
    if np.all(diff == 0):
        return PairedTest(n, mean_diff, 1.0)
    from scipy.stats import wilcoxon

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        p = float(wilcoxon(diff, alternative="two-sided").pvalue)
    return PairedTest(n, mean_diff, p if math.isfinite(p) else None)
