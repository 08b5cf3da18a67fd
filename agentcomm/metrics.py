"""Benchmark metrics: summary statistics, degradation scores and rank stability.

Everything here is a pure function of its arguments (no I/O, no global state) so the same numbers
come out of the benchmark, the report and the tests.  The Student t quantile is implemented
locally (scipy is not a dependency): exact closed forms for df = 1, 2 and a safeguarded Newton
iteration on the regularized incomplete beta function (continued fraction, Numerical Recipes
``betacf``) otherwise; the same tail gives the p-values of the paired t-tests behind the
statistical ranks (:func:`stat_ranks`).
"""

from __future__ import annotations

import functools
import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

__all__ = [
    "RankStability",
    "Summary",
    "aurc",
    "kendall_tau",
    "npd",
    "npd_ci",
    "paired_p_value",
    "rank_stability",
    "ranks",
    "stat_rank_stability",
    "stat_ranks",
    "summarize",
    "t_quantile",
]


# --------------------------------------------------------------------------------------------
# Student t quantile
# --------------------------------------------------------------------------------------------

_CF_EPS = 1e-15
_CF_TINY = 1e-300
_CF_MAX_ITER = 100_000


def _betacf(a: float, b: float, x: float) -> float:
    """Continued fraction for the incomplete beta function (modified Lentz, NR ``betacf``)."""
    qab = a + b
    qap = a + 1.0
    qam = a - 1.0
    c = 1.0
    d = 1.0 - qab * x / qap
    if abs(d) < _CF_TINY:
        d = _CF_TINY
    d = 1.0 / d
    h = d
    for m in range(1, _CF_MAX_ITER + 1):
        m2 = 2 * m
        aa = m * (b - m) * x / ((qam + m2) * (a + m2))
        d = 1.0 + aa * d
        if abs(d) < _CF_TINY:
            d = _CF_TINY
        c = 1.0 + aa / c
        if abs(c) < _CF_TINY:
            c = _CF_TINY
        d = 1.0 / d
        h *= d * c
        aa = -(a + m) * (qab + m) * x / ((a + m2) * (qap + m2))
        d = 1.0 + aa * d
        if abs(d) < _CF_TINY:
            d = _CF_TINY
        c = 1.0 + aa / c
        if abs(c) < _CF_TINY:
            c = _CF_TINY
        d = 1.0 / d
        delta = d * c
        h *= delta
        if abs(delta - 1.0) < _CF_EPS:
            return h
    raise ArithmeticError(f"betacf did not converge for a={a}, b={b}, x={x}")


def _betai(a: float, b: float, x: float, xc: float) -> float:
    """Regularized incomplete beta I_x(a, b); ``xc`` = 1 - x, passed in to avoid cancellation."""
    if x <= 0.0:
        return 0.0
    if xc <= 0.0:
        return 1.0
    log_front = (
        math.lgamma(a + b) - math.lgamma(a) - math.lgamma(b) + a * math.log(x) + b * math.log(xc)
    )
    front = math.exp(log_front)
    if x < (a + 1.0) / (a + b + 2.0):
        return front * _betacf(a, b, x) / a
    return 1.0 - front * _betacf(b, a, xc) / b


def _t_upper_tail(t: float, df: float) -> float:
    """P(T > t) for t >= 0, computed directly (no 1 - CDF cancellation)."""
    t2 = t * t
    x = df / (df + t2)
    xc = t2 / (df + t2)
    return 0.5 * _betai(0.5 * df, 0.5, x, xc)


def _t_log_pdf(t: float, df: float) -> float:
    """Log density of Student t with ``df`` degrees of freedom."""
    return (
        math.lgamma(0.5 * (df + 1.0))
        - math.lgamma(0.5 * df)
        - 0.5 * math.log(df * math.pi)
        - 0.5 * (df + 1.0) * math.log1p(t * t / df)
    )


@functools.lru_cache(maxsize=1024)
def t_quantile(p: float, df: int) -> float:
    """Quantile of Student's t distribution: the t with P(T <= t) = p, for ``df`` >= 1.

    Needed for confidence intervals on a handful of seeds, where the normal 1.96 is too small.
    Accurate to well below 1e-6 (tested for p in (0.5, 0.9999)); p < 0.5 uses symmetry.
    """
    if not (0.0 < p < 1.0):
        raise ValueError(f"t_quantile: p must be in (0, 1), got {p!r}")
    if not (df >= 1):
        raise ValueError(f"t_quantile: df must be >= 1, got {df!r}")
    if p == 0.5:
        return 0.0
    if p < 0.5:
        return -t_quantile(1.0 - p, df)
    if df == 1:
        return math.tan(math.pi * (p - 0.5))
    if df == 2:
        return (2.0 * p - 1.0) * math.sqrt(2.0 / (4.0 * p * (1.0 - p)))

    v = float(df)
    q = 1.0 - p  # target upper-tail probability, in (0, 0.5)
    # Bracket the root: the tail is decreasing in t.
    lo, hi = 0.0, 1.0
    while _t_upper_tail(hi, v) > q:
        lo, hi = hi, 2.0 * hi
    t = 0.5 * (lo + hi)
    for _ in range(200):
        f = _t_upper_tail(t, v) - q
        if f > 0.0:
            lo = t
        else:
            hi = t
        # Newton step (f' = -pdf); fall back to bisection when it leaves the bracket.
        step = f / math.exp(_t_log_pdf(t, v))
        t_new = t + step
        if not (lo < t_new < hi):
            t_new = 0.5 * (lo + hi)
        if abs(t_new - t) <= 1e-14 * max(1.0, abs(t)) or hi - lo <= 1e-14 * max(1.0, hi):
            return t_new
        t = t_new
    return t


# --------------------------------------------------------------------------------------------
# Summary statistics
# --------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class Summary:
    """Mean, sample std (ddof=1) and 95% t-interval half-width of ``n`` values."""

    n: int
    mean: float
    std: float
    ci95: float


def summarize(values: Sequence[float] | np.ndarray) -> Summary:
    """Summarize repeated measurements (e.g. per-seed scores) with a Student t 95% CI.

    ``std`` and ``ci95`` are 0.0 for a single value (no spread can be estimated). Empty input,
    NaN or infinite values raise ``ValueError``: a silent NaN mean would hide a broken run.
    """
    arr = np.asarray(values, dtype=float)
    if arr.ndim != 1:
        raise ValueError(f"summarize: expected a 1-D sequence, got shape {arr.shape}")
    n = int(arr.size)
    if n == 0:
        raise ValueError("summarize: empty input")
    if np.isnan(arr).any():
        raise ValueError("summarize: input contains NaN")
    if np.isinf(arr).any():
        raise ValueError("summarize: input contains an infinite value")
    mean = float(arr.mean())
    if n < 2:
        return Summary(n=n, mean=mean, std=0.0, ci95=0.0)
    std = float(arr.std(ddof=1))
    ci95 = t_quantile(0.975, n - 1) * std / math.sqrt(n)
    return Summary(n=n, mean=mean, std=std, ci95=ci95)


# --------------------------------------------------------------------------------------------
# Degradation scores
# --------------------------------------------------------------------------------------------


def npd(p0: float, p: float) -> float:
    """Normalized performance drop in percent: (P(0) - P(sigma)) / P(0) * 100.

    Returns NaN when ``p0 == 0``: a drop relative to zero clean performance is undefined (the
    method never worked, so there is nothing to degrade), and any number would be misleading.
    """
    if p0 == 0:
        return math.nan
    return (p0 - p) / p0 * 100.0


def aurc(severity: Sequence[float], perf: Sequence[float]) -> float:
    """Area under the robustness curve, in percent of the clean performance.

    Severity is normalized to [0, 1] by its maximum, so the score does not depend on the units
    of the impairment; the trapezoidal area of ``perf`` is divided by ``perf[0] * 1.0``.  A flat
    curve scores 100, a linear decline to zero scores 50.  NaN when ``perf[0] == 0`` (undefined,
    as for :func:`npd`). ``severity`` must start at 0 and be strictly increasing.
    """
    sev = np.asarray(severity, dtype=float)
    pf = np.asarray(perf, dtype=float)
    if sev.ndim != 1 or pf.ndim != 1:
        raise ValueError("aurc: severity and perf must be 1-D sequences")
    if sev.size != pf.size:
        raise ValueError(f"aurc: severity has {sev.size} levels but perf has {pf.size}")
    if sev.size < 2:
        raise ValueError(f"aurc: need at least 2 severity levels, got {sev.size}")
    if not np.isfinite(sev).all():
        raise ValueError("aurc: severity contains NaN or infinite values")
    if not np.isfinite(pf).all():
        raise ValueError("aurc: perf contains NaN or infinite values")
    if sev[0] != 0.0:
        raise ValueError(f"aurc: severity must start at 0, got {sev[0]!r}")
    if not (np.diff(sev) > 0).all():
        raise ValueError("aurc: severity must be strictly increasing")
    if pf[0] == 0:
        return math.nan
    x = sev / sev[-1]
    area = float(np.sum(np.diff(x) * (pf[1:] + pf[:-1]) * 0.5))
    return 100.0 * area / float(pf[0])


# --------------------------------------------------------------------------------------------
# Ranking
# --------------------------------------------------------------------------------------------


def ranks(scores: Mapping[str, float]) -> dict[str, float]:
    """Rank methods by score, 1 = best (highest).

    Ties share the *minimum* rank of their group (standard competition ranking, "1224"): a
    method's rank is 1 + the number of methods with a strictly higher score.  The result keeps
    the input order of keys.  NaN scores raise ``ValueError`` (they cannot be ordered).
    """
    vals = {k: float(v) for k, v in scores.items()}
    bad = [k for k, v in vals.items() if math.isnan(v)]
    if bad:
        raise ValueError(f"ranks: NaN score for {bad}")
    return {k: float(1 + sum(1 for w in vals.values() if w > v)) for k, v in vals.items()}


def kendall_tau(a: Sequence[float], b: Sequence[float]) -> float:
    """Kendall's tau-b rank correlation with tie correction.

    tau_b = (n_c - n_d) / sqrt((n0 - n1) (n0 - n2)), n0 = n(n-1)/2, n1, n2 = pairs tied in a, b.
    Returns NaN when either side is constant (or has fewer than 2 items): there is no ordering to
    agree with, so the denominator is zero and the correlation is undefined.
    """
    x = np.asarray(a, dtype=float)
    y = np.asarray(b, dtype=float)
    if x.ndim != 1 or y.ndim != 1:
        raise ValueError("kendall_tau: a and b must be 1-D sequences")
    if x.size != y.size:
        raise ValueError(f"kendall_tau: length mismatch ({x.size} vs {y.size})")
    if np.isnan(x).any() or np.isnan(y).any():
        raise ValueError("kendall_tau: input contains NaN")
    iu = np.triu_indices(x.size, k=1)
    sx = np.sign(x[:, None] - x[None, :])[iu]
    sy = np.sign(y[:, None] - y[None, :])[iu]
    untied_x = int(np.count_nonzero(sx))
    untied_y = int(np.count_nonzero(sy))
    if untied_x == 0 or untied_y == 0:
        return math.nan
    return float(np.sum(sx * sy)) / math.sqrt(untied_x * untied_y)


@dataclass(frozen=True)
class RankStability:
    """How method rankings move as the impairment severity grows.

    ``ranks[k][m]`` is the rank of ``methods[m]`` at ``severities[k]``; ``tau_clean_vs_max`` is
    Kendall tau-b between the clean (first) and harshest (last) rank vectors; ``rank_changes``
    counts (method, consecutive severity pair) where the method's rank changed.
    """

    methods: tuple[str, ...]
    severities: tuple[float, ...]
    ranks: tuple[tuple[float, ...], ...]
    tau_clean_vs_max: float
    rank_changes: int


def rank_stability(
    perf: Mapping[str, Sequence[float]],
    severities: Sequence[float] | None = None,
) -> RankStability:
    """Rank stability of methods across severity levels.

    ``perf[method]`` holds the mean performance per severity level (first = clean); all methods
    need the same number (>= 2) of levels and there must be >= 2 methods.  ``severities`` only
    labels the levels (defaults to 0, 1, 2, ...).  Invalid input raises ``ValueError``.
    """
    methods = tuple(perf.keys())
    if len(methods) < 2:
        raise ValueError(f"rank_stability: need at least 2 methods, got {len(methods)}")
    curves = {m: [float(v) for v in perf[m]] for m in methods}
    lengths = {m: len(c) for m, c in curves.items()}
    n_levels = lengths[methods[0]]
    if len(set(lengths.values())) != 1:
        raise ValueError(f"rank_stability: methods have different numbers of levels: {lengths}")
    if n_levels < 2:
        raise ValueError(f"rank_stability: need at least 2 severity levels, got {n_levels}")
    if severities is None:
        sev = tuple(float(k) for k in range(n_levels))
    else:
        sev = tuple(float(s) for s in severities)
        if len(sev) != n_levels:
            raise ValueError(
                f"rank_stability: {len(sev)} severities given for {n_levels} levels per method"
            )
    table = [tuple(ranks({m: curves[m][k] for m in methods})[m] for m in methods)
             for k in range(n_levels)]
    return _stability(methods, sev, table)


def _stability(methods: tuple[str, ...], sev: tuple[float, ...],
               table: Sequence[tuple[float, ...]]) -> RankStability:
    """Rank changes between adjacent levels and Kendall tau-b clean vs harshest."""
    changes = sum(
        1
        for k in range(len(table) - 1)
        for i in range(len(methods))
        if table[k][i] != table[k + 1][i]
    )
    return RankStability(
        methods=methods,
        severities=sev,
        ranks=tuple(table),
        tau_clean_vs_max=kendall_tau(table[0], table[-1]),
        rank_changes=changes,
    )


# --------------------------------------------------------------------------------------------
# Statistical ranks: paired t-tests over the shared seeds, Holm-corrected
# --------------------------------------------------------------------------------------------

#: Significance level of the rank tests (two-sided, family-wise over one ranking's pairs).
RANK_ALPHA = 0.05


def paired_p_value(a: Mapping[int, float], b: Mapping[int, float]) -> float:
    """Two-sided p-value that ``a`` and ``b`` have the same mean.

    ``a`` and ``b`` map an episode's seed to its score.  Methods of one benchmark run the same
    seeds (the same scenes), so the test is paired over the seeds both hold: a paired t-test on
    the per-seed differences.  Differences that are all 0 give 1 (indistinguishable); a constant
    non-zero difference gives 0 (separated on every seed).  With fewer than 2 shared seeds it
    falls back to Welch's unpaired t-test; with fewer than 2 episodes a side it returns 1 (no
    spread can be estimated, so nothing can be separated).
    """
    return _paired_test(a, b)[0]


def _paired_test(a: Mapping[int, float], b: Mapping[int, float]) -> tuple[float, bool]:
    """(p-value, whether a test was needed): False when the answer is certain (every seed
    shows the same difference) or impossible (no spread), so it is no hypothesis test."""
    common = sorted(set(a) & set(b))
    if len(common) >= 2:
        d = np.array([float(a[s]) - float(b[s]) for s in common])
        mean, sd, n = float(d.mean()), float(d.std(ddof=1)), d.size
        if sd == 0.0:
            return (1.0 if mean == 0.0 else 0.0), False
        t = abs(mean) / (sd / math.sqrt(n))
        return min(1.0, 2.0 * _t_upper_tail(t, float(n - 1))), True
    x = np.array(list(a.values()), float)
    y = np.array(list(b.values()), float)
    if x.size < 2 or y.size < 2:
        return 1.0, False
    vx, vy = float(x.var(ddof=1)) / x.size, float(y.var(ddof=1)) / y.size
    diff = float(x.mean() - y.mean())
    if vx + vy == 0.0:
        return (1.0 if diff == 0.0 else 0.0), False
    df = (vx + vy) ** 2 / (vx**2 / (x.size - 1) + vy**2 / (y.size - 1))
    return min(1.0, 2.0 * _t_upper_tail(abs(diff) / math.sqrt(vx + vy), df)), True


def stat_ranks(samples: Mapping[str, Mapping[int, float]],
               alpha: float = RANK_ALPHA) -> dict[str, float]:
    """Statistical ranks, 1 = best: 1 + the number of methods significantly better.

    ``samples[method]`` maps seed -> score.  Every pair of methods is compared with
    :func:`paired_p_value`; the p-values of the pairs of this ranking are Holm-corrected
    (family-wise error ``alpha``), and a method is "better" than another only if its mean is
    higher and the corrected test rejects.  Pairs decided without a test (the same difference
    on every seed, e.g. two methods that behave identically) are settled directly and do not
    count in the Holm family: they carry no chance of a false rejection.  Methods that cannot
    be separated therefore share a rank, and a difference within the noise never changes a
    rank.  Keeps the input key order.
    """
    if not 0.0 < alpha < 1.0:
        raise ValueError(f"stat_ranks: alpha must be in (0, 1), got {alpha!r}")
    methods = list(samples)
    empty = [m for m in methods if not samples[m]]
    if empty:
        raise ValueError(f"stat_ranks: no scores for {empty}")
    means = {m: float(np.mean(list(samples[m].values()))) for m in methods}
    if any(math.isnan(v) for v in means.values()):
        raise ValueError("stat_ranks: NaN score")
    pairs, pvals, separated = [], [], set()
    for i in range(len(methods)):
        for j in range(i + 1, len(methods)):
            p, tested = _paired_test(samples[methods[i]], samples[methods[j]])
            if tested:
                pairs.append((i, j))
                pvals.append(p)
            elif p == 0.0:
                separated.add((i, j))
    for k, idx in enumerate(sorted(range(len(pairs)), key=lambda q: pvals[q])):
        if pvals[idx] > alpha / (len(pairs) - k):   # Holm: stop at the first non-rejection
            break
        separated.add(pairs[idx])
    better = dict.fromkeys(methods, 0)
    for i, j in separated:
        a, b = methods[i], methods[j]
        if means[a] > means[b]:
            better[b] += 1
        elif means[b] > means[a]:
            better[a] += 1
    return {m: float(1 + better[m]) for m in methods}


def stat_rank_stability(
    samples: Mapping[str, Sequence[Mapping[int, float]]],
    severities: Sequence[float] | None = None,
    alpha: float = RANK_ALPHA,
) -> RankStability:
    """:func:`rank_stability` with :func:`stat_ranks` at every level (same validation):
    ``samples[method][k]`` maps seed -> score at level ``k``.  A rank change is then a change
    the tests can see, and Kendall tau compares statistical rankings."""
    methods = tuple(samples.keys())
    if len(methods) < 2:
        raise ValueError(f"rank_stability: need at least 2 methods, got {len(methods)}")
    lengths = {m: len(samples[m]) for m in methods}
    if len(set(lengths.values())) != 1:
        raise ValueError(f"rank_stability: methods have different numbers of levels: {lengths}")
    n_levels = lengths[methods[0]]
    if n_levels < 2:
        raise ValueError(f"rank_stability: need at least 2 severity levels, got {n_levels}")
    sev = (tuple(float(k) for k in range(n_levels)) if severities is None
           else tuple(float(s) for s in severities))
    if len(sev) != n_levels:
        raise ValueError(
            f"rank_stability: {len(sev)} severities given for {n_levels} levels per method")
    table = []
    for k in range(n_levels):
        r = stat_ranks({m: samples[m][k] for m in methods}, alpha)
        table.append(tuple(r[m] for m in methods))
    return _stability(methods, sev, table)


def npd_ci(clean: Mapping[int, float], impaired: Mapping[int, float]) -> tuple[float, float]:
    """NPD (%) of the mean scores and its 95 % CI half-width, paired over shared seeds.

    NPD = mean(d) / mean(P0) x 100 with d = P0 - P per seed, a ratio of means; its standard
    error is the ratio estimator's (delta method): sd(d_i - R P0_i) / (sqrt(n) mean(P0)), times
    the Student t quantile.  (NaN, NaN) when the clean mean is 0 (NPD undefined); the half-width
    is 0 with fewer than 2 shared seeds (no spread to estimate) or when every seed agrees.
    """
    common = sorted(set(clean) & set(impaired))
    p0 = np.array([float(clean[s]) for s in common])
    p = np.array([float(impaired[s]) for s in common])
    if not common:
        raise ValueError("npd_ci: no shared seeds")
    m0 = float(p0.mean())
    if m0 == 0.0:
        return math.nan, math.nan
    d = p0 - p
    r = float(d.mean()) / m0
    if len(common) < 2:
        return 100.0 * r, 0.0
    se = float(np.std(d - r * p0, ddof=1)) / (math.sqrt(len(common)) * abs(m0))
    return 100.0 * r, 100.0 * t_quantile(0.975, len(common) - 1) * se
