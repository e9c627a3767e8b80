"""The drift alarm's confidence sequences (``ask4help.evaluation.drift``): their level on unshifted
data over many simulated sequences, the streaming form equal to the vectorised one, the alarm's
power, the promise a calibration makes, and an evaluation stopped by the alarm giving the rows of
the run it cut short."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.drift import (
    ConfidenceSequence,
    DriftMonitor,
    Promise,
    confidence_sequence,
    drift_report,
    first_rejection,
)

RUNS, HORIZON = 4000, 1000


def _slack(rate: float, runs: int) -> float:
    """Four binomial standard deviations of an estimated rate ``rate`` over ``runs`` repeats."""
    return 4 * math.sqrt(rate * (1 - rate) / runs)


@pytest.mark.parametrize("target", [0.5, 0.9, 0.95])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_on_unshifted_episodes_the_success_alarm_fires_at_most_alpha_over_2(target, seed):
    """Bernoulli episodes at exactly the promised success: over 4000 sequences of 1000 episodes the
    alarm (checked after every episode) fires in at most alpha / 2 of them (measured: 1.0-1.9%
    against 2.5%), and the two-sided sequence misses the true mean somewhere in at most alpha
    (measured: 2.2-3.9% against 5%); the slack is 4 binomial standard deviations."""
    rng = np.random.default_rng(seed)
    x = (rng.random((RUNS, HORIZON)) < target).astype(np.float64)
    below, above = first_rejection(x, target, 0.05), first_rejection(x, target, 0.05, side="above")
    assert (below > 0).mean() <= 0.025 + _slack(0.025, RUNS)
    assert ((below > 0) | (above > 0)).mean() <= 0.05 + _slack(0.05, RUNS)


@pytest.mark.parametrize("seed", [0, 1])
def test_on_unshifted_help_proportions_the_help_alarm_fires_at_most_alpha_over_2(seed):
    """Per-episode expert proportions in [0, 1] (a Beta with mean 0.06, ObjectNav's help) against
    the true mean as the promised bound (measured: 0.6-0.8% against 2.5%)."""
    rng = np.random.default_rng(seed)
    x = rng.beta(0.6, 9.4, size=(RUNS, HORIZON))
    assert (first_rejection(x, 0.06, 0.05, side="above") > 0).mean() <= 0.025 + _slack(0.025, RUNS)


def test_a_success_0_15_below_the_promise_is_caught_and_an_equal_one_is_not():
    """True success 0.75 against a promise of 0.9: the alarm fires in every one of 2000 runs of 1000
    episodes, in half of them within 80 episodes (measured: median 59, 80% by 119)."""
    rng = np.random.default_rng(5)
    fired = first_rejection((rng.random((2000, HORIZON)) < 0.75).astype(np.float64), 0.9)
    assert (fired > 0).all() and np.median(fired) <= 80 and np.quantile(fired, 0.8) <= 160


@pytest.mark.parametrize("kind", ["binary", "continuous"])
def test_the_streaming_sequence_equals_the_vectorised_one_bit_for_bit(kind):
    rng = np.random.default_rng(3)
    x = (rng.random(700) < 0.8).astype(float) if kind == "binary" else rng.beta(2, 5, 700)
    lower, upper = confidence_sequence(x, watch=(0.9,))
    cs = ConfidenceSequence(watch=(0.9,))
    streamed = np.array([cs.update(v).bounds for v in x])
    assert np.array_equal(streamed[:, 0], lower) and np.array_equal(streamed[:, 1], upper)
    # the running intersection: bounds only tighten, always hold the mean of the values seen
    assert (np.diff(lower) >= 0).all() and (np.diff(upper) <= 0).all()
    assert lower[-1] <= x.mean() <= upper[-1] and upper[-1] - lower[-1] < 0.15
    assert cs.n == 700 and cs.mean == pytest.approx(x.mean())
    # the alarm at a watched value is where the upper bound first reaches it
    t = int(first_rejection(x, 0.9))
    if t:
        assert upper[t - 1] <= 0.9 < upper[t - 2] if t > 1 else upper[0] <= 0.9


def test_monitor_reports_each_promise_and_the_episode_it_broke():
    rng = np.random.default_rng(0)
    success = (rng.random(400) < 0.7).astype(float)
    help_ = rng.beta(1, 9, 400)  # mean 0.1
    promise = Promise(0.9, 0.05, "--target-success 0.9", "calibrated upper bound")
    report = drift_report(success, help_, promise, 0.05)
    assert report["episodes"] == 400 and report["rejected"]
    assert report["success"]["rejected_at"] == int(first_rejection(success, 0.9, 0.05))
    assert report["help"]["rejected_at"] == int(first_rejection(help_, 0.05, 0.05, side="above"))
    assert report["rejected_at"] == min(report["success"]["rejected_at"], report["help"]["rejected_at"])
    assert report["success"]["upper"] <= 0.9 and report["help"]["lower"] >= 0.05
    held = drift_report(success, help_, Promise(0.5, 0.3), 0.05)
    assert not held["rejected"] and held["rejected_at"] is None
    assert held["success"]["lower"] <= success.mean() <= held["success"]["upper"]
    monitor = DriftMonitor(promise, 0.05)
    flags = [monitor.update(s, h) for s, h in zip(success, help_)]
    assert flags.index(True) + 1 == report["rejected_at"] and monitor.report() == report
    assert drift_report(success, help_, Promise(), 0.05)["rejected"] is False  # nothing promised


def test_values_outside_0_1_and_bad_levels_are_refused():
    with pytest.raises(Ask4HelpError, match=r"values in \[0, 1\]"):
        ConfidenceSequence().update(1.5)
    with pytest.raises(Ask4HelpError, match="alpha"):
        first_rejection(np.ones(3), 0.5, alpha=1.0)
    with pytest.raises(Ask4HelpError, match="outcomes but"):
        drift_report([1, 0], [0.1], Promise(0.9))


def test_the_promise_of_a_deployment_comes_from_its_calibration():
    """``--target-success S`` promises S and the point's calibrated help bound; ``--max-help F``
    promises F and the point's calibrated success bound."""
    from ask4help.evaluation.calibration import load_calibration
    from ask4help.evaluation.deploy import calibrated_promise
    from ask4help.evaluation.selection import help_upper_bound, select_for_success, success_bound
    from ask4help.shipped import shipped_checkpoint

    cal = load_calibration(shipped_checkpoint("ask4help_objectnav.safetensors"))
    label = select_for_success(cal, 0.9, 0.9)
    row = next(r for r in cal["configs"] if r["reward_config"] == label and "ask_threshold" not in r)
    by_success = calibrated_promise(cal, label, target_success=0.9, confidence=0.9)
    assert by_success.success == 0.9 and by_success.help == help_upper_bound(cal, row, 0.9) > row["expert_proportion"]
    assert "--target-success 0.9" in by_success.success_source and "upper bound" in by_success.help_source
    by_help = calibrated_promise(cal, label, max_help=0.1)
    assert by_help.help == 0.1 and by_help.success == success_bound(cal, row, 0.9) < row["success"]
    assert calibrated_promise(cal, "999").success is None  # a point the calibration lacks promises nothing


@pytest.mark.parametrize("noise", ["batch", "episode"])
def test_a_run_stopped_in_list_order_gives_the_rows_of_the_full_run(noise):
    """``on_episode`` sees the rows in list order; stopping after 11 gives the first 11 rows of the
    run without it, every metric equal (the alarm changes what is run, not what an episode gives)."""
    from ask4help.evaluation.episodes import select_episodes
    from ask4help.evaluation.evaluate import run_helper_who
    from ask4help.evaluation.helpers import NaiveHelper
    from ask4help.help.train import HelpSetup
    from ask4help.tasks import get_task

    from toy_envs import problem, untrained_agent

    episodes = select_episodes(get_task("objectnav-tiny"), "val", limit=30)
    prob = problem(HelpSetup(task="objectnav-tiny"), untrained_agent("objectnav-tiny"), agent_noise=noise)
    full, who = run_helper_who(prob, NaiveHelper(0.3), episodes, "val", num_envs=4, seed=2)
    seen = []
    cut, cut_who = run_helper_who(
        prob, NaiveHelper(0.3), episodes, "val", num_envs=4, seed=2, on_episode=lambda p, r: seen.append(p) or p == 10
    )
    assert seen == list(range(11)) and cut == full[:11] and cut_who == who[:11]
