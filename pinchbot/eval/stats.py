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

Power: :func:`detectable_difference` is the smallest mean paired difference the test finds at
p < 0.05 with 80 % power, from the observed spread (the sample std of the per-pair differences) at n
pairs: the paired t-test's exact normal-theory power (noncentral t, ``scipy.stats.nct``) at the
signed-rank test's efficiency relative to it, 3/pi (so n pairs count as 3n/pi), and at the exact
signed-rank test's attained size (the largest p-value it can return below 0.05: 0.039 at n = 9,
0.048 at n = 18) instead of 0.05. Simulated normal paired samples at that difference are detected at
p < 0.05 in 80-81 % of them for 7 <= n <= 40 (tests/test_eval_stats.py checks n = 9 and 18); below 7
pairs the exact test's few attainable p-values make the approximation optimistic, so no detectable
difference is given. For heavy-tailed differences (a failed episode) the signed-rank test is more
efficient than 3/pi and the figure is conservative. :func:`verdict` reads a comparison against the
paper's difference with it.
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Hashable, Iterable, Mapping
from dataclasses import dataclass

import numpy as np

TEST_NAME = "Wilcoxon signed-rank, two-sided"
ALPHA = 0.05
POWER = 0.8
# Asymptotic relative efficiency of the signed-rank test to the paired t-test for normal differences.
WILCOXON_ARE = 3.0 / math.pi
MIN_PAIRS_FOR_POWER = 7
EXACT_MAX_PAIRS = 50  # scipy's wilcoxon is exact up to here (without ties), normal beyond
VERDICTS = ("reproduced", "contradicted", "undetermined")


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
    than 2 pairs. method: the test's name. sd_diff: sample std (ddof 1) of the per-pair differences;
    mde: :func:`detectable_difference` at this spread and n (None below 7 pairs).
    """

    n_pairs: int
    mean_diff: float | None
    p_value: float | None
    method: str = TEST_NAME
    sd_diff: float | None = None
    mde: float | None = None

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
    sd = float(diff.std(ddof=1))
    mde = detectable_difference(sd, n)
    if np.all(diff == 0):
        return PairedTest(n, mean_diff, 1.0, sd_diff=sd, mde=mde)
    from scipy.stats import wilcoxon

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        p = float(wilcoxon(diff, alternative="two-sided").pvalue)
    return PairedTest(n, mean_diff, p if math.isfinite(p) else None, sd_diff=sd, mde=mde)


def signed_rank_size(n: int, alpha: float = ALPHA) -> float:
    """The attained size of the exact two-sided signed-rank test at ``alpha`` with n pairs: the largest
    p-value it can return that is <= alpha (0 when none is: n < 6). Beyond ``EXACT_MAX_PAIRS`` pairs
    scipy tests with the normal approximation, whose size is alpha itself."""
    if n > EXACT_MAX_PAIRS:
        return alpha
    # Null distribution of the signed-rank statistic: the counts of subsets of 1..n by their sum.
    counts = np.array([1.0])
    for k in range(1, n + 1):
        counts = np.concatenate([counts, np.zeros(k)]) + np.concatenate([np.zeros(k), counts])
    p = np.minimum(1.0, 2.0 * np.cumsum(counts) / 2.0**n)
    attainable = p[p <= alpha * (1 + 1e-12)]
    return float(attainable.max()) if attainable.size else 0.0


def _t_power(delta: float, sd: float, n_eff: float, alpha: float) -> float:
    """Two-sided power of a one-sample t-test of n_eff (possibly fractional) normal differences."""
    from scipy.stats import nct, t

    df = n_eff - 1.0
    crit = float(t.ppf(1.0 - alpha / 2.0, df))
    nc = delta * math.sqrt(n_eff) / sd
    lower = float(nct.sf(crit, df, -nc))  # P(T < -crit) by symmetry; NaN far out in the tail
    return float(nct.sf(crit, df, nc)) + (0.0 if math.isnan(lower) else lower)


def detectable_difference(
    sd_diff: float | None, n: int, alpha: float = ALPHA, power: float = POWER
) -> float | None:
    """The smallest |mean paired difference| the two-sided signed-rank test detects at p < alpha with
    the given power, for n pairs whose differences spread with sample std ``sd_diff`` (the metric's
    unit); the method is the module docstring's. None below ``MIN_PAIRS_FOR_POWER`` pairs or without a
    spread; 0 for differences that do not spread at all."""
    if not 0.0 < alpha < 1.0 or not 0.0 < power < 1.0:
        raise ValueError(f"alpha and power must lie in (0, 1), got {alpha!r} and {power!r}")
    if sd_diff is None or not math.isfinite(sd_diff) or n < MIN_PAIRS_FOR_POWER:
        return None
    if sd_diff == 0.0:
        return 0.0
    from scipy.optimize import brentq

    n_eff, size = n * WILCOXON_ARE, signed_rank_size(n, alpha)
    hi = sd_diff / math.sqrt(n_eff)
    while _t_power(hi, sd_diff, n_eff, size) < power:
        hi *= 2.0
    return float(brentq(lambda d: _t_power(d, sd_diff, n_eff, size) - power, 0.0, hi, xtol=1e-9 * hi))


def verdict(test: PairedTest, paper_diff: float, alpha: float = ALPHA) -> str:
    """What a paired comparison says about the paper's difference (same sign convention, A - B):

    ``reproduced``: p < alpha with the paper's sign. ``contradicted``: p < alpha with the other sign,
    or not significant although the test could have seen the paper's difference (detectable
    difference <= |paper_diff|). ``undetermined``: not significant and the paper's difference is below
    what these pairs resolve (or no test or detectable difference: too few pairs). A paper difference
    of 0 (no effect claimed) is contradicted by any significant difference, else undetermined.
    """
    if not math.isfinite(paper_diff):
        raise ValueError(f"paper difference must be a finite number, got {paper_diff!r}")
    significant = test.p_value is not None and test.p_value < alpha and test.mean_diff is not None
    if significant:
        same_sign = paper_diff != 0 and math.copysign(1.0, test.mean_diff) == math.copysign(1.0, paper_diff)
        return "reproduced" if same_sign and test.mean_diff != 0 else "contradicted"
    if paper_diff != 0 and test.mde is not None and test.mde <= abs(paper_diff):
        return "contradicted"
    return "undetermined"
