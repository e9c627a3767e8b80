"""Deployment by target with ``--selection held-out``: one half of the calibration episodes orders
the candidates (its frontier), the other tests them in that order and the walk stops at the first
failure (fixed-sequence testing). On constructed calibrations: the pick, the stop rule, the
max-help walk, and that the promise holds over many flattered candidates where one bound per
candidate breaks it."""

from __future__ import annotations

import numpy as np
import pytest

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.coverage import target_misses
from ask4help.evaluation.operating_points import parse_point
from ask4help.evaluation.selection import held_out_halves, pick_max_help, resolve_selection, select_for_success

from toy_envs import problem

N = 400  # calibration episodes: the even positions order, the odd ones test


def _halves(first: float, second: float, n: int = N, rng=None) -> np.ndarray:
    """Per-episode values: ``first`` on the ordering half's share of ones, ``second`` on the tested half's."""
    out = np.zeros(n)
    for half, p in zip(held_out_halves(n), (first, second)):
        ones = np.arange(len(half)) < round(p * len(half))
        out[half] = rng.permutation(ones) if rng is not None else ones
    return out


def _row(label, success: tuple[float, float], help_: tuple[float, float], n: int = N, rng=None) -> dict:
    i, t = parse_point(label)
    wins = _halves(*success, n=n, rng=rng)
    props = np.zeros(n)
    a, b = held_out_halves(n)
    props[a], props[b] = help_
    return {
        "reward_config": i,
        **({} if t is None else {"ask_threshold": t}),
        "success": float(wins.mean()),
        "successes": int(wins.sum()),
        "expert_proportion": float(props.mean()),
        "expert_proportion_var": float(props.var(ddof=1)),
        "outcomes": "".join("1" if w else "0" for w in wins),
        "proportions": [float(x) for x in props],
    }


@pytest.fixture
def flattered():
    """``0@0.5`` looks best on the ordering half (99%) and is 86% on the other: over all 400 episodes
    (92.5%) its single bound clears 0.9. ``1@0.8`` would pass the tested half but comes after it."""
    return {
        "episodes": N,
        "seed": 0,
        "split": "train-ask",
        "configs": [
            _row(0, (0.80, 0.80), (0.02, 0.02)),
            _row(1, (0.995, 0.97), (0.10, 0.10)),
            _row("1@0.8", (0.85, 0.95), (0.03, 0.03)),
            _row("0@0.5", (0.99, 0.86), (0.04, 0.07)),
        ],
    }


def test_the_held_out_walk_stops_at_the_first_failure(flattered):
    # one bound per candidate picks the flattered point (the least help whose bound clears)
    assert select_for_success(flattered, 0.9, thresholds=True, selection="bound") == "0@0.5"
    # held out: the ordering half's frontier from the most help down is 1, 0@0.5, 1@0.8, 0; configuration
    # 1 passes on the tested half, 0@0.5 fails there and the walk stops, so 1@0.8 is never tested
    assert select_for_success(flattered, 0.9, thresholds=True, selection="held-out") == 1
    assert select_for_success(flattered, 0.9, thresholds=True) == 1  # auto: held-out among thresholded points
    assert select_for_success(flattered, 0.9) == 1  # configurations only (auto: one bound each)
    # the first tested fails: a one-line refusal that names it
    with pytest.raises(Ask4HelpError, match="held-out half of the calibration \\(200 episodes\\).*configuration 1,"):
        select_for_success(flattered, 0.99, thresholds=True)


def test_the_held_out_max_help_walks_from_the_least_help_up(flattered):
    # by the point estimate (--max-help-rule estimate): over all 400 episodes 0@0.5 asks 5.5% (<= 6%),
    # but 7% on the tested half: held out, the walk 0, 1@0.8, 0@0.5 stops there and keeps 1@0.8
    assert pick_max_help(flattered, 0.06, thresholds=True, selection="bound", rule="estimate").label == "0@0.5"
    assert pick_max_help(flattered, 0.06, thresholds=True, rule="estimate").label == "1@0.8"
    assert pick_max_help(flattered, 0.2, thresholds=True).label == 1  # every point passes: the last (most help)
    # the default rule: an empirical-Bernstein bound on 200 episodes instead of the mean (for a
    # constant proportion it adds 7 ln(20) / (3 * 199) = 0.035): 0 passes (0.055), 1@0.8 does not (0.065)
    assert (
        pick_max_help(flattered, 0.06, thresholds=True).label
        == 0
        == pick_max_help(flattered, 0.06, 0.9, thresholds=True).label
    )
    with pytest.raises(Ask4HelpError, match="held-out half.*configuration 0, gives 0.020"):
        pick_max_help(flattered, 0.01, thresholds=True, rule="estimate")
    with pytest.raises(Ask4HelpError, match="held-out half.*configuration 0, gives 0.055.*--max-help-rule estimate"):
        pick_max_help(flattered, 0.05, thresholds=True)


def test_selection_names_and_old_files_get_one_line_errors(flattered):
    assert resolve_selection("auto", True) == "held-out" and resolve_selection("auto", False) == "bound"
    with pytest.raises(Ask4HelpError, match="--selection.*held-out"):
        resolve_selection("greedy", False)
    old = {
        **flattered,
        "configs": [
            {k: v for k, v in r.items() if k not in ("outcomes", "proportions")} for r in flattered["configs"]
        ],
    }
    assert select_for_success(old, 0.9) == 1  # one bound per configuration needs only the counts
    with pytest.raises(Ask4HelpError, match="held-out needs a calibration with per-episode outcomes"):
        select_for_success(old, 0.9, thresholds=True)


def test_the_held_out_promise_holds_over_many_flattered_candidates():
    """100 points whose true success (0.89) is below the target 0.9, cheaper than the one point that
    reaches it (0.97). One bound per candidate: some cheap point's 400 episodes nearly always clear
    the bound, a miss; held out, the misses stay within 1 - confidence (the pool rates play the
    true ones)."""
    rng = np.random.default_rng(0)
    rows = [_row(f"0@{0.01 + 0.009 * j:.3f}", (0.89, 0.89), (0.02 + 0.001 * j,) * 2, rng=rng) for j in range(100)]
    rows.append(_row(1, (0.97, 0.97), (0.2, 0.2), rng=rng))
    cal = {"episodes": N, "configs": rows}
    plain = target_misses(cal, 0.9, 0.9, resamples=300, thresholds=True, selection="bound")
    held = target_misses(cal, 0.9, 0.9, resamples=300, thresholds=True, selection="held-out")
    assert plain["selection"] == "bound" and held["selection"] == "held-out"
    assert plain["missed_on_pool"] > 0.5  # the winner's curse
    assert held["missed_on_pool"] <= held["allowed"]
    assert held["abstained"] < 0.5  # and it still picks, mostly the safe configuration


def test_gap_points_fill_the_widest_gaps_a_sweep_leaves():
    from dataclasses import replace

    from ask4help.config import DEMO_SWEEP
    from ask4help.evaluation.calibration import frontier_points, gap_points
    from ask4help.evaluation.sweep import SweepInputs, plan
    from ask4help.help.train import HelpSetup

    # configurations at 50%, 60% and 95% success; thresholded frontier points at 55, 70, 77, 81, 86%
    def row(label, success, help_):
        i, t = parse_point(label)
        return {
            "reward_config": i,
            **({} if t is None else {"ask_threshold": t}),
            "success": success,
            "expert_proportion": help_,
        }

    cal = {
        "episodes": 100,
        "configs": [
            row(0, 0.5, 0.01),
            row(1, 0.6, 0.02),
            row(2, 0.95, 0.1),
            row("1@0.9", 0.55, 0.015),
            row("1@0.5", 0.7, 0.03),
            row("2@0.9", 0.77, 0.04),
            row("2@0.7", 0.81, 0.05),
            row("2@0.5", 0.86, 0.06),
        ],
    }
    assert frontier_points(cal) == ["1@0.9", "1@0.5", "2@0.9", "2@0.7", "2@0.5"]
    assert frontier_points(cal, 2) == ["1@0.9", "2@0.5"]  # evenly spaced: the two ends
    # the widest gap (60-95) first, nearest its middle (77.5: 77), then 77-95 (86), then 60-77 (70)
    assert gap_points(cal, 1, around=(0, 1, 2)) == ["2@0.9"]
    assert gap_points(cal, 3, around=(0, 1, 2)) == ["1@0.5", "2@0.9", "2@0.5"]
    # the points already swept are not chosen again: around 0, 1, 2, 1@0.9 and 2@0.9 the widest gap
    # is 77-95 (86), then 60-77 (70)
    assert gap_points(cal, 2, around=(0, 1, 2, "1@0.9", "2@0.9")) == ["1@0.5", "2@0.5"]
    assert len(gap_points(cal, 10, around=(0, 1, 2))) == 5  # no more than the frontier has
    assert gap_points(cal, 0, around=(0, 1)) == []
    assert gap_points(cal, 1, around=(0, 1, 2, 7)) == ["2@0.9"]  # 7 is not calibrated: no level of its own
    # what a sweep plans: its configurations, the evenly spaced points, then the gap points
    inputs = SweepInputs(
        problem=problem(HelpSetup(task="objectnav"), None), policy=None, episodes=[], split="val", calibration=cal
    )
    cfg = replace(DEMO_SWEEP, reward_configs=(0, 1, 2), threshold_points=2, gap_points=2)
    assert [pt.param for pt in plan(inputs, cfg) if pt.table == "points" and pt.method == "ask4help"] == [
        0,
        1,
        2,
        "1@0.9",
        "2@0.5",
        "1@0.5",
        "2@0.9",
    ]  # 60-86 (73: 70), then 70-86 (78: 77)
