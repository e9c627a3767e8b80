"""Confidence bounds for deployment by target: exact binomial (Clopper-Pearson) and empirical Bernstein."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.bounds import (
    binomial_tail_at_least,
    mean_upper_bound,
    success_lower_bound,
    success_upper_bound,
)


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
    miss = sum(
        math.comb(n, k) * p**k * (1 - p) ** (n - k) for k in range(n + 1) if success_lower_bound(k, n, confidence) > p
    )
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


def _calibration(rates_and_help, n=300, seed=0):
    rng = np.random.default_rng(seed)
    rows = []
    for i, (p, h) in enumerate(rates_and_help):
        wins = np.zeros(n, dtype=bool)
        wins[rng.permutation(n)[: round(p * n)]] = True
        rows.append(
            {
                "reward_config": i,
                "expert_proportion": h,
                "success": wins.mean(),
                "successes": int(wins.sum()),
                "expert_proportion_var": 0.0,
                "outcomes": "".join("1" if w else "0" for w in wins),
                "proportions": [h] * n,
            }
        )
    return {"episodes": n, "configs": rows}


def test_resampled_target_checks_count_misses_on_the_pool_and_on_a_split():
    from ask4help.evaluation.coverage import target_misses

    # configuration 1 has a pool rate just under the target: picking it is a miss
    cal = _calibration([(0.80, 0.01), (0.89, 0.03), (0.95, 0.08), (0.99, 0.2)])
    got = target_misses(cal, 0.9, 0.9, measured={0: 0.8, 1: 0.9, 2: 0.87, 3: 0.99}, resamples=2000)
    assert got["abstained"] == 0.0
    assert 0.0 < got["missed_on_pool"] <= got["allowed"] == pytest.approx(0.1)  # the promise, measured
    # on the split, configuration 2 (the usual pick) is below the target: the bound says nothing there
    assert got["missed_on_split"] > 0.5
    # a target nothing can reach with that confidence abstains every time
    assert target_misses(cal, 0.999, 0.9, resamples=50)["abstained"] == 1.0
    with pytest.raises(Ask4HelpError, match="recalibrate"):
        target_misses({"episodes": 3, "configs": [{"reward_config": 0, "success": 1.0}]}, 0.9)


def test_the_report_shows_how_often_each_success_target_is_missed(tmp_path):
    from ask4help.evaluation.report import target_checks, write_report
    from ask4help.help.terms import HELP_METRICS

    def row(method, param, success, ep):
        r = {k: 0.0 for k in HELP_METRICS} | {f"{k}_std": 0.0 for k in HELP_METRICS}
        return r | {"method": method, "param": param, "success": success, "expert_proportion": ep, "episodes": 10}

    cal = _calibration([(0.80, 0.01), (0.89, 0.03), (0.95, 0.08), (0.99, 0.2)])
    points = [
        row("ask4help", i, s, h) for i, s, h in ((0, 0.8, 0.01), (1, 0.9, 0.03), (2, 0.87, 0.08), (3, 0.99, 0.2))
    ]
    results = {
        "points": points + [row("nh", 0.1, 0.5, 0.1)],
        "deploy": [row("--target-success 0.9", 2, 0.87, 0.08), row("--max-help 0.05", 1, 0.9, 0.03)],
    }
    checks = target_checks(results, cal)
    assert [c["target"] for c in checks] == [0.9] and checks[0]["chosen"] == 2
    assert checks[0]["missed_on_split"] > 0.5 and checks[0]["missed_on_pool"] <= 0.1
    write_report(tmp_path, results, {"task": "t", "split": "val"}, [], cal)
    text = (tmp_path / "report.md").read_text()
    assert "how often the target is missed" in text and "| 0.9 | 0.9 | 2 | 87.0% |" in text
    assert target_checks(results, None) == []  # no calibration: no section
