"""Confidence bounds for deployment by target: exact binomial (Clopper-Pearson) and empirical Bernstein."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.bounds import (binomial_tail_at_least, mean_upper_bound, success_lower_bound,
                                        success_upper_bound)


@pytest.mark.parametrize("n", [1, 10, 400])
@pytest.mark.parametrize("confidence", [0.9, 0.95])
def test_closed_forms_at_the_edges(n, confidence):
    alpha = 1 - confidence
    assert success_lower_bound(n, n, confidence) == pytest.approx(alpha ** (1 / n), abs=1e-9)  # all succeeded
    assert success_upper_bound(0, n, confidence) == pytest.approx(1 - alpha ** (1 / n), abs=1e-9)
    assert success_lower_bound(0, n, confidence) == 0.0 and success_upper_bound(n, n, confidence) == 1.0


def test_published_clopper_pearson_values():
    # the two-sided 95% interval of 5 / 10 is (0.1871, 0.8129): one-sided bounds at 97.5%
    assert success_lower_bound(5, 10, 0.975) == pytest.approx(0.18709, abs=1e-4)
    assert success_upper_bound(5, 10, 0.975) == pytest.approx(0.81291, abs=1e-4)
    # 95 / 100 at 95% one-sided: 0.8975 (exact binomial)
    assert success_lower_bound(95, 100, 0.95) == pytest.approx(0.8975, abs=5e-4)


@pytest.mark.parametrize("p", [0.6, 0.9, 0.97])
def test_the_lower_bound_misses_at_most_one_minus_confidence(p):
    """Exact coverage: the probability over k ~ Binomial(n, p) that the bound lies above p."""
    n, confidence = 200, 0.9
    miss = sum(math.comb(n, k) * p**k * (1 - p) ** (n - k)
               for k in range(n + 1) if success_lower_bound(k, n, confidence) > p)
    assert miss <= 1 - confidence + 1e-12
    assert miss > 0.02  # and it is not vacuous: it comes close to the allowed rate


def test_tail_matches_a_direct_sum():
    n, p = 30, 0.37
    for k in (0, 1, 11, 30):
        direct = sum(math.comb(n, i) * p**i * (1 - p) ** (n - i) for i in range(k, n + 1))
        assert binomial_tail_at_least(k, n, p) == pytest.approx(direct, rel=1e-12)


def test_empirical_bernstein_covers_the_mean_of_bounded_values():
    rng = np.random.default_rng(0)
    true_mean, n, confidence, trials = 0.05, 300, 0.9, 2000
    misses = 0
    for _ in range(trials):  # most episodes ask nothing, some ask a lot: values in [0, 1]
        x = np.where(rng.random(n) < 0.1, rng.random(n), 0.0)
        x = x * (true_mean / 0.05)
        misses += mean_upper_bound(float(x.mean()), float(x.var(ddof=1)), n, confidence) < true_mean
    assert misses / trials <= 1 - confidence
    # tighter than Hoeffding for such values
    x = np.where(rng.random(n) < 0.1, rng.random(n), 0.0)
    hoeffding = x.mean() + math.sqrt(math.log(1 / 0.1) / (2 * n))
    assert mean_upper_bound(float(x.mean()), float(x.var(ddof=1)), n, 0.9) < hoeffding


def test_bad_inputs_are_refused():
    with pytest.raises(Ask4HelpError, match="confidence"):
        success_lower_bound(3, 10, 1.0)
    with pytest.raises(Ask4HelpError, match="successes"):
        success_lower_bound(11, 10)
