"""One-sided confidence bounds for deployment by target (``--target-success``, ``--max-help``).

- **Success** of a configuration is a Bernoulli rate over calibration episodes, so its lower bound
  is the exact binomial (Clopper-Pearson) one: the smallest ``p`` that a test at level
  ``1 - confidence`` would not reject after ``k`` successes in ``n`` episodes. It is valid for every
  ``n`` (no normal approximation) and conservative: whatever the true rate, the bound exceeds it
  with probability at most ``1 - confidence``. (A conformal argument gives the same guarantee for
  exchangeable episodes, but needs a per-episode score; success is already a count.)
- **Expert proportion** is a mean of per-episode values in [0, 1], not a count, so its upper bound
  is the empirical Bernstein bound of Maurer & Pontil (2009, Theorem 4): with probability
  ``1 - delta``, ``mean <= m + sqrt(2 V ln(2/delta) / n) + 7 ln(2/delta) / (3 (n - 1))`` with ``V``
  the sample variance. It is tighter than Hoeffding when the values vary little (most episodes ask
  for nothing or a little). A calibration that stored no variance (written before bounds existed)
  gets Hoeffding's bound, ``mean <= m + sqrt(ln(1/delta) / (2 n))``, which needs only the mean.

Both need only the calibration's counts: ``successes`` and ``episodes``, and the proportion's
mean and sample variance. The binomial quantiles are computed here by bisection on the exact
binomial tail (log-space sums) rather than with SciPy's beta quantile: 30 lines instead of a
40 MB dependency, checked against closed forms in ``tests/test_bounds.py``.
"""

from __future__ import annotations

import math
from functools import lru_cache

import numpy as np

from ask4help.errors import Ask4HelpError


def _check(k: int, n: int, confidence: float) -> None:
    if n < 1 or not 0 <= k <= n:
        raise Ask4HelpError(f"a binomial bound needs 0 <= successes <= episodes and episodes >= 1, got {k} of {n}")
    if not 0.0 < confidence < 1.0:
        raise Ask4HelpError(f"--confidence must be in (0, 1), got {confidence}")


@lru_cache(maxsize=64)
def _log_choose(n: int) -> np.ndarray:
    """log C(n, i) for i = 0..n."""
    lg = np.array([math.lgamma(i + 1) for i in range(n + 1)])
    return lg[n] - lg - lg[::-1]


def binomial_tail_at_least(k: int, n: int, p: float) -> float:
    """P(X >= k) for X ~ Binomial(n, p) (the pmf summed in log space, largest term factored out)."""
    if k <= 0:
        return 1.0
    if p <= 0.0:
        return 0.0
    if p >= 1.0:
        return 1.0
    i = np.arange(k, n + 1)
    logs = _log_choose(n)[k:] + i * math.log(p) + (n - i) * math.log1p(-p)
    top = logs.max()
    return min(1.0, float(math.exp(top) * np.exp(logs - top).sum()))


def _bisect(f, lo: float, hi: float) -> float:
    """The root of an increasing ``f`` on [lo, hi] (60 halvings: below 1e-17 of width)."""
    for _ in range(60):
        mid = (lo + hi) / 2
        if f(mid) < 0:
            lo = mid
        else:
            hi = mid
    return (lo + hi) / 2


def success_lower_bound(successes: int, episodes: int, confidence: float = 0.9) -> float:
    """Clopper-Pearson one-sided lower bound: the ``p`` with P(X >= k | p) = 1 - confidence (0 when k = 0)."""
    _check(successes, episodes, confidence)
    if successes == 0:
        return 0.0
    delta = 1.0 - confidence
    return _bisect(lambda p: binomial_tail_at_least(successes, episodes, p) - delta, 0.0, 1.0)


def success_upper_bound(successes: int, episodes: int, confidence: float = 0.9) -> float:
    """Clopper-Pearson one-sided upper bound (1 when k = n)."""
    _check(successes, episodes, confidence)
    return 1.0 - success_lower_bound(episodes - successes, episodes, confidence)


def mean_upper_bound(mean: float, variance: float, n: int, confidence: float = 0.9) -> float:
    """Empirical Bernstein upper bound on the mean of i.i.d. values in [0, 1] (Maurer & Pontil 2009),
    from the sample mean, the sample variance (n - 1 denominator) and the count; at most 1."""
    if not 0.0 < confidence < 1.0:
        raise Ask4HelpError(f"--confidence must be in (0, 1), got {confidence}")
    if n < 2:
        return 1.0
    log_term = math.log(2.0 / (1.0 - confidence))
    bound = mean + math.sqrt(2.0 * max(variance, 0.0) * log_term / n) + 7.0 * log_term / (3.0 * (n - 1))
    return min(1.0, bound)


def hoeffding_upper_bound(mean: float, n: int, confidence: float = 0.9) -> float:
    """Hoeffding's upper bound on the mean of i.i.d. values in [0, 1] from the sample mean and the
    count alone (for calibrations that stored no variance); at most 1."""
    if not 0.0 < confidence < 1.0:
        raise Ask4HelpError(f"--confidence must be in (0, 1), got {confidence}")
    if n < 1:
        return 1.0
    return min(1.0, mean + math.sqrt(math.log(1.0 / (1.0 - confidence)) / (2.0 * n)))


__all__ = [
    "binomial_tail_at_least",
    "hoeffding_upper_bound",
    "mean_upper_bound",
    "success_lower_bound",
    "success_upper_bound",
]
