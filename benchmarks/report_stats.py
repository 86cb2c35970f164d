"""The statistics of REPORT.md: mean ± sample σ over seeds, Welch's comparison of two runs,
the Brown–Forsythe test of equal spread, and the claims' verdict rule.

Every function leaves NaNs (a seed without a value) out.
"""

import numpy as np
from scipy import stats


def mean_std(x: np.ndarray, fmt: str = ".0f") -> str:
    """`mean ± σ` of `x` [seeds], σ the sample standard deviation (ddof = 1); the mean alone
    where fewer than two seeds have a value."""
    x = np.asarray(x, dtype=float)
    x = x[np.isfinite(x)]
    if x.size < 2:
        return f"{x.mean() if x.size else np.nan:{fmt}}"
    return f"{x.mean():{fmt}} ± {x.std(ddof=1):{fmt}}"


def sample_std(x: np.ndarray) -> float:
    """The sample standard deviation (ddof = 1) of `x` [seeds]."""
    x = np.asarray(x, dtype=float)
    return float(np.std(x[np.isfinite(x)], ddof=1))


def welch(a: np.ndarray, b: np.ndarray) -> tuple[float, float, float, float]:
    """mean(a) − mean(b), its 95 % confidence interval (Welch–Satterthwaite) and Welch's
    two-sided p-value. -> (difference, low, high, p)."""
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    va, vb = a.var(ddof=1) / a.size, b.var(ddof=1) / b.size
    diff = a.mean() - b.mean()
    df = (va + vb) ** 2 / (va**2 / (a.size - 1) + vb**2 / (b.size - 1))
    half = stats.t.ppf(0.975, df) * np.sqrt(va + vb)
    p = stats.ttest_ind(a, b, equal_var=False).pvalue
    return float(diff), float(diff - half), float(diff + half), float(p)


def brown_forsythe(a: np.ndarray, b: np.ndarray) -> float:
    """The p-value of the Brown–Forsythe test that a and b have the same variance (Levene's test
    on the absolute deviations from each group's median; robust to a few outlying seeds)."""
    a, b = a[np.isfinite(a)], b[np.isfinite(b)]
    return float(stats.levene(a, b, center="median").pvalue)


def verdict(wins: int, total: int) -> str:
    """supported (better than every other run), partly (than some), not supported (than none)."""
    return "supported" if wins == total else "partly" if wins else "not supported"
