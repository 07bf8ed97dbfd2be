"""The statistics every part uses, written once (numpy only): Wilson bounds, the binomial tail,
AUROC and bootstrap intervals.

``wilson_upper`` is the one-sided 95 % bound the monitor's reference and the drift calibration set
their rates with; ``wilson`` the two-sided 95 % interval the evaluation reports follow rates with.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence

import numpy as np

Z_ONE_SIDED_95 = 1.6449  # one-sided 95 % normal quantile
Z_TWO_SIDED_95 = 1.96  # two-sided 95 % normal quantile
N_BOOT = 2000  # bootstrap resamples of the evaluation intervals


def wilson_upper(hits: int, n: int, z: float = Z_ONE_SIDED_95) -> float:
    """One-sided upper confidence bound of a binomial rate (Wilson score); 1 for n = 0."""
    if n == 0:
        return 1.0
    p = hits / n
    centre = p + z * z / (2 * n)
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n))
    return min(1.0, (centre + half) / (1 + z * z / n))


def wilson(k: int, n: int, z: float = Z_TWO_SIDED_95) -> tuple[float, float] | None:
    """Two-sided 95 % Wilson score interval of a proportion k / n (None for n = 0)."""
    if n == 0:
        return None
    p = k / n
    den = 1 + z * z / n
    mid = (p + z * z / (2 * n)) / den
    half = z * math.sqrt(p * (1 - p) / n + z * z / (4 * n * n)) / den
    return (max(0.0, min(p, mid - half)), min(1.0, max(p, mid + half)))  # rounding never puts p outside


def binom_tail(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p)."""
    return float(sum(math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(max(k, 0), n + 1)))


def alarm_count(window: int, rate: float, false_alarm: float) -> int | None:
    """Smallest c >= 2 with P(Binomial(window, rate) >= c) <= false_alarm; None when even a full
    window of flagged passages is that likely (the signal is normal: no alarm)."""
    for c in range(2, window + 1):
        if binom_tail(c, window, rate) <= false_alarm:
            return c
    return None


def auroc(pos: Sequence[float], neg: Sequence[float]) -> float | None:
    """P(score of a positive > score of a negative), ties counted one half (Mann-Whitney)."""
    if len(pos) == 0 or len(neg) == 0:
        return None
    p, n = np.asarray(pos, dtype=float)[:, None], np.asarray(neg, dtype=float)[None, :]
    return float(((p > n).sum() + 0.5 * (p == n).sum()) / (p.size * n.size))


def bootstrap_interval(
    statistic: Callable[..., float | None],
    groups: Sequence[Sequence[float]],
    *,
    n_boot: int = N_BOOT,
    seed: int = 0,
    level: float = 0.95,
) -> tuple[float, float] | None:
    """Percentile bootstrap interval of ``statistic(*groups)``, each group resampled with replacement
    on its own (stratified: a two-class AUROC keeps its class sizes); None when a group is empty."""
    if any(len(g) == 0 for g in groups):
        return None
    rng = np.random.default_rng(seed)
    arrays = [np.asarray(g, dtype=float) for g in groups]
    stats = []
    for _ in range(n_boot):
        v = statistic(*(a[rng.integers(0, len(a), len(a))] for a in arrays))
        if v is not None:
            stats.append(v)
    tail = (1 - level) / 2
    lo, hi = np.quantile(stats, [tail, 1 - tail])
    return float(lo), float(hi)


def auroc_interval(pos, neg, **kw) -> tuple[float, float] | None:
    """The AUROC's stratified bootstrap interval (positives and negatives resampled apart)."""
    return bootstrap_interval(auroc, [pos, neg], **kw)
