"""``--max-help F`` as a cap (issue 40): by default the configuration with the most calibrated help
whose mean expert proportion has an upper confidence bound <= F (empirical Bernstein, or Hoeffding
for a calibration without variances), ``--max-help-rule estimate`` the point-estimate pick; and the
cap met on val and test by every shipped policy, checked on the committed sweeps' rows."""

from __future__ import annotations

import json
import math
from functools import cache
from pathlib import Path

import numpy as np
import pytest

from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.evaluation.bounds import hoeffding_upper_bound, mean_upper_bound
from ask4help.evaluation.calibration import load_calibration
from ask4help.evaluation.selection import (
    DEFAULT_CONFIDENCE,
    help_upper_bound,
    pick_max_help,
    resolve_max_help_rule,
)
from ask4help.help.loading import default_policy_path
from ask4help.shipped import record_path, shipped_dir
from ask4help.tasks import builtin_task_names, get_task

ROOT = Path(__file__).parents[1]
CAPS = (0.05, 0.1, 0.2, 0.3)  # the caps
SPLITS = ("val", "test")


def _cal(rows, n=400):
    """A calibration of configurations ``(i, mean help, sample variance or None)``."""
    return {
        "episodes": n,
        "configs": [
            {
                "reward_config": i,
                "expert_proportion": m,
                "success": 0.5,
                **({} if v is None else {"expert_proportion_var": v}),
            }
            for i, m, v in rows
        ],
    }


def _eb(mean, var, n, confidence):
    log_term = math.log(2 / (1 - confidence))
    return mean + math.sqrt(2 * var * log_term / n) + 7 * log_term / (3 * (n - 1))


# ---------------------------------------------------------------------------------------------- the rule


def test_the_bound_rule_takes_the_most_calibrated_help_whose_upper_bound_clears_the_cap():
    # 2 measures 0.095 (<= 0.1, the point estimate's pick) but its bound is 0.095 + 0.029 > 0.1
    cal = _cal([(0, 0.02, 0.001), (1, 0.06, 0.01), (2, 0.095, 0.02), (3, 0.07, 0.003), (4, 0.3, 0.05)])
    assert pick_max_help(cal, 0.1, rule="estimate").label == 2
    pick = pick_max_help(cal, 0.1)
    assert pick.label == 3 and pick.confidence == DEFAULT_CONFIDENCE == 0.9  # 0.07 + 0.022 <= 0.1
    assert pick.upper == pytest.approx(_eb(0.07, 0.003, 400, 0.9), abs=1e-12) and pick.upper <= 0.1
    assert pick.help == 0.07 and pick.bound == "empirical Bernstein" and pick.episodes == 400
    # it ranks the allowed ones (0, 1, 3) by calibrated help, as the estimate rule does: 3 (0.07) over 1
    assert _eb(0.06, 0.01, 400, 0.9) <= 0.1 and _eb(0.02, 0.001, 400, 0.9) <= 0.1
    # a higher confidence costs help: at 0.99 only 0 clears 0.1 (1's bound is 0.107, 3's 0.110) ...
    assert pick_max_help(cal, 0.1, confidence=0.99).label == 0
    # ... and the bound for 0.3 itself is above 0.3, so the most help allowed is 2
    assert pick_max_help(cal, 0.3, rule="estimate").label == 4 and pick_max_help(cal, 0.3).label == 2
    assert pick.describe() == (
        f"help <= 0.1 at 90%: configuration 3, calibrated help 0.0700 (upper bound {pick.upper:.4f}: "
        "empirical Bernstein over 400 calibration episodes)"
    )
    assert pick_max_help(cal, 0.1, rule="estimate").describe() == (
        "help <= 0.1 by the point estimate (--max-help-rule estimate): configuration 2, calibrated help 0.0950"
    )


def test_a_calibration_without_variances_gets_hoeffding():
    cal = _cal([(0, 0.01, None), (1, 0.04, None), (2, 0.09, None)], n=150)
    slack = math.sqrt(math.log(1 / 0.1) / (2 * 150))  # 0.0876
    assert help_upper_bound(cal, cal["configs"][1], 0.9) == pytest.approx(0.04 + slack)
    pick = pick_max_help(cal, 0.15)
    assert pick.label == 1 and pick.bound == "Hoeffding" and pick.upper == pytest.approx(0.04 + slack)
    assert pick_max_help(cal, 0.15, rule="estimate").label == 2
    assert hoeffding_upper_bound(0.99, 10, 0.9) == 1.0  # capped at 1


def test_refusals_are_one_line_and_name_the_way_out():
    cal = _cal([(0, 0.03, 0.002), (1, 0.1, 0.01)])
    with pytest.raises(Ask4HelpError, match=r"0.9-confidence upper bound of at most 0.030 help \(the least is 0.05"):
        pick_max_help(cal, 0.03)
    try:
        pick_max_help(cal, 0.03)
    except Ask4HelpError as e:
        assert "\n" not in str(e) and "--max-help-rule estimate" in str(e) and "lower --confidence" in str(e)
    assert pick_max_help(cal, 0.03, rule="estimate").label == 0
    with pytest.raises(UnknownChoiceError, match="--max-help-rule 'median'.*bound, estimate"):
        pick_max_help(cal, 0.1, rule="median")
    with pytest.raises(Ask4HelpError, match="--confidence goes with --max-help-rule bound"):
        pick_max_help(cal, 0.1, confidence=0.9, rule="estimate")
    assert resolve_max_help_rule("bound", None) == 0.9 and resolve_max_help_rule("bound", 0.95) == 0.95
    assert resolve_max_help_rule("estimate", None) is None


def test_the_bounds_hold_at_their_confidence_on_iid_episodes():
    """The guarantee's assumption made true: episodes drawn i.i.d. from one distribution (most ask for
    nothing, the rest a Beta share). Over 2000 draws of 400 episodes, each bound is below the true
    mean in at most 10% of them (measured: far fewer, both are conservative)."""
    rng = np.random.default_rng(0)
    p_ask, a, b = 0.4, 2.0, 8.0
    true_mean = p_ask * a / (a + b)  # 0.08
    draws = (rng.random((2000, 400)) < p_ask) * rng.beta(a, b, (2000, 400))
    eb = [mean_upper_bound(d.mean(), d.var(ddof=1), 400, 0.9) for d in draws]
    hoeffding = [hoeffding_upper_bound(d.mean(), 400, 0.9) for d in draws]
    point = draws.mean(axis=1)
    assert np.mean(np.array(eb) < true_mean) <= 0.1 and np.mean(np.array(hoeffding) < true_mean) <= 0.1
    assert np.mean(point < true_mean) > 0.3  # the point estimate is below the truth about half the time
    assert np.mean(eb) < np.mean(hoeffding)  # the variance makes empirical Bernstein the tighter here


def test_every_shipped_calibration_file_is_read_by_the_bound_rule():
    """Every shipped calibration stores variances (empirical Bernstein); a file written before they were
    stored (the same file without them) gets Hoeffding; each pick's bound clears the cap."""
    files = sorted(shipped_dir().glob("*.calibration.json"))
    assert files
    names = set()
    for path in files:
        cal = json.loads(path.read_text())
        for cap in CAPS:
            try:
                pick = pick_max_help(cal, cap)
            except Ask4HelpError as e:
                assert "upper bound" in str(e) and "\n" not in str(e)
                continue
            assert pick.upper <= cap and pick.help <= pick.upper
            names.add(pick.bound)
            has_var = all("expert_proportion_var" in r for r in cal["configs"])
            assert pick.bound == ("empirical Bernstein" if has_var else "Hoeffding"), path.name
    assert names == {"empirical Bernstein"}  # every shipped file is regenerated with variances
    old = json.loads((shipped_dir() / "ask4help_objectnav.calibration.json").read_text())
    for row in old["configs"]:
        row.pop("expert_proportion_var")
    for cap in (0.1, 0.2, 0.3):
        pick = pick_max_help(old, cap)
        assert pick.bound == "Hoeffding" and pick.help <= pick.upper <= cap


# ------------------------------------------------------------------------------- the shipped policies


def _shipped_tasks() -> list[str]:
    return [n for n in builtin_task_names() if (p := default_policy_path(get_task(n))) is not None and p.is_file()]


@cache
def _committed(task: str) -> dict:
    """The committed sweep (``docs/results*/results.json``) of ``task``'s shipped policy."""
    policy = record_path(default_policy_path(get_task(task)))
    found = []
    for path in sorted((ROOT / "docs").glob("results*/results.json")):
        data = json.loads(path.read_text())
        if data.get("task") == task and data.get("policy") == policy:
            found.append(data)
    assert len(found) == 1, f"{task}: expected one committed sweep of {policy} under docs/, found {len(found)}"
    return found[0]


@cache
def _calibration(task: str) -> dict:
    cal = load_calibration(default_policy_path(get_task(task)))
    assert cal is not None, f"{task}: its shipped policy has no calibration"
    return cal


def _sweep_pick(task: str, cap: float):
    """The operating point the default rule picks for ``cap``, as the committed sweep picks (its
    confidence, thresholds and selection); None when no point's bound clears the cap."""
    sweep = _committed(task)["run"]["sweep"]
    try:
        return pick_max_help(
            _calibration(task),
            cap,
            float(sweep.get("confidence", DEFAULT_CONFIDENCE)),
            bool(sweep.get("deploy_thresholds", False)),
            sweep.get("deploy_selection", "auto"),
        )
    except Ask4HelpError as e:
        assert "upper bound" in str(e)
        return None


def _split_row(results: dict, label, split: str) -> dict | None:
    """The committed row of the Ask4Help operating point ``label`` on ``split`` (the sweep's own split:
    its points or deployment rows; another split: the rows measured there by ``sweep --deploy-on``)."""
    if results["split"] == split:
        rows = [p for p in results["points"] if p["method"] == "ask4help" and p["param"] == label]
        rows += [r for r in results.get("deploy", []) if r["param"] == label]
    else:
        rows = [r for r in results.get("deploy_other", []) if r.get("split") == split and r["param"] == label]
    return rows[0] if rows else None


@pytest.mark.parametrize("split", SPLITS)
@pytest.mark.parametrize("cap", CAPS)
@pytest.mark.parametrize("task", _shipped_tasks())
def test_the_cap_is_met_on_the_committed_rows(task, cap, split):
    """The default rule's pick from the shipped calibration, on the committed sweep's rows of that
    operating point: its help on val and on test is at most the cap. Rows a sweep made with the bound
    rule must be there; an older sweep may lack the pick's row on a split (then the test skips)."""
    results = _committed(task)
    pick = _sweep_pick(task, cap)
    if pick is None:
        return  # no operating point is allowed: nothing is deployed, so nothing exceeds the cap
    row = _split_row(results, pick.label, split)
    sweep = results["run"]["sweep"]
    measured = (
        sweep.get("max_help_rule") == "bound"
        and cap in sweep["max_help_targets"]
        and split in (results["split"], *sweep.get("deploy_splits", ()))
    )
    if row is None:
        assert not measured, f"{task}: the sweep made with the bound rule has no {split} row of {pick.label}"
        pytest.skip(
            f"{task}: the committed sweep ({sweep.get('max_help_rule', 'estimate')} rule, deploy splits "
            f"{sweep.get('deploy_splits')}) has no {split} row of {pick.describe()}"
        )
    assert row["expert_proportion"] <= cap, f"{task} {split}: {pick.describe()}; measured {row['expert_proportion']}"
    if measured:  # the sweep's own --max-help row is this pick
        rows = [r for r in results["deploy"] if r["method"] == f"--max-help {cap}"]
        assert [r["param"] for r in rows] == [pick.label], f"{task}: the sweep's --max-help {cap} row"


def _resampled_means(cal: dict, rng, resamples: int):
    """Each configuration's per-episode proportions, resampled with replacement: (resamples, configs) means
    and sample variances, and the pool's means (the configurations with sampled decisions)."""
    rows = [r for r in cal["configs"] if "ask_threshold" not in r]
    props = np.array([r["proportions"] for r in rows])  # (configs, n)
    n = props.shape[1]
    idx = rng.integers(0, n, (resamples, n))
    drawn = props[:, idx]  # (configs, resamples, n)
    return rows, drawn.mean(axis=2).T, drawn.var(axis=2, ddof=1).T, props.mean(axis=1)


def _misses(task: str, cap: float, rule: str, resamples: int = 200) -> tuple[float, float]:
    """Over bootstrap resamples of the shipped calibration's episodes (the pool), how often the pick's
    help on the whole pool is above the cap, and how often the rule abstains."""
    cal = _calibration(task)
    rows, means, variances, pool = _resampled_means(cal, np.random.default_rng(0), resamples)
    misses = abstained = 0
    for m, v in zip(means, variances):
        drawn = {
            "episodes": cal["episodes"],
            "configs": [
                {
                    "reward_config": r["reward_config"],
                    "expert_proportion": float(mk),
                    "expert_proportion_var": float(vk),
                }
                for r, mk, vk in zip(rows, m, v)
            ],
        }
        try:
            label = pick_max_help(drawn, cap, rule=rule).label
        except Ask4HelpError:
            abstained += 1
            continue
        k = next(k for k, r in enumerate(rows) if r["reward_config"] == label)
        misses += bool(pool[k] > cap)
    return misses / resamples, abstained / resamples


@pytest.mark.parametrize("task", _shipped_tasks())
def test_on_the_calibration_pool_the_cap_is_missed_at_most_1_minus_confidence(task):
    """What the bound promises, measured: over 200 bootstrap resamples of the calibration episodes,
    the pick's help on the whole pool exceeds the cap in at most 10% of them, at every cap."""
    for cap in CAPS:
        miss, abstained = _misses(task, cap, "bound")
        assert miss <= 1 - DEFAULT_CONFIDENCE, (
            f"{task} --max-help {cap}: missed in {miss:.1%} ({abstained:.1%} abstained)"
        )


def test_the_point_estimate_pick_misses_the_cap_more_often_than_the_bound_allows():
    """The resampled check can tell the rules apart: the point-estimate pick exceeds some shipped
    policy's cap in more than 10% of the resamples (measured on the calibrations of 2026-12-23: 15.5%
    for objectnav at 0.05, 30% for rearrangement and 42% for objectnav3d at 0.2)."""
    worst = max((_misses(task, cap, "estimate")[0], task, cap) for task in _shipped_tasks() for cap in CAPS)
    assert worst[0] > 1 - DEFAULT_CONFIDENCE, worst


# ------------------------------------------------------------------------------------------ the commands


@pytest.mark.slow
def test_evaluate_says_what_it_picked_and_the_bound(run_cli):
    cal = _calibration("objectnav")
    for extra, rule in (((), "bound"), (("--max-help-rule", "estimate"), "estimate")):
        args = ("evaluate", "--helper", "ask4help", "--max-help", "0.1", *extra, "--episodes", "2", "--json")
        code, out, err = run_cli(*args)
        assert code == 0, err
        data = json.loads(out)
        pick = pick_max_help(cal, 0.1, rule=rule)
        assert data["reward_config"] == pick.label and data["deployment"] == pick.describe()
    assert "upper bound" in pick_max_help(cal, 0.1).describe()
    code, out, err = run_cli("evaluate", "--helper", "ask4help", "--max-help", "0.1", "--episodes", "2")
    assert code == 0 and out.splitlines()[0] == pick_max_help(cal, 0.1).describe(), err


@pytest.mark.slow
def test_human_serve_prints_the_pick_and_its_bound(tmp_path, run_cli, monkeypatch):
    import uvicorn

    served = {}
    monkeypatch.setattr(uvicorn, "run", lambda app, **kw: served.update(app=app, **kw))
    code, out, err = run_cli(
        "human", "serve", "--db", str(tmp_path / "t.sqlite"), "--max-help", "0.2", "--episodes", "1"
    )
    assert code == 0, err
    pick = pick_max_help(_calibration("objectnav"), 0.2)
    lines = out.splitlines()
    assert lines[1] == (
        "deployment rule: --max-help 0.2 (its upper confidence bound, at confidence 0.9): "
        f"reward configuration {pick.label}"
    )
    assert lines[2] == f"  {pick.describe()}"
    assert served["app"].state.server.study.reward_config == pick.label


def test_a_sweep_recorded_before_the_rule_migrates_to_the_estimate(tmp_path, run_cli):
    """Its --max-help rows were picked by the point estimate: migrate records that, not the new default."""
    data = json.loads((ROOT / "docs" / "results" / "results.json").read_text())
    del data["run"]["sweep"]["max_help_rule"]
    (tmp_path / "results.json").write_text(json.dumps(data, indent=1) + "\n")
    code, _, err = run_cli("report", str(tmp_path))
    assert code == 2 and "run.sweep.max_help_rule" in err and "ask4help migrate" in err, err
    code, out, err = run_cli("migrate", str(tmp_path))
    assert code == 0 and "lacking run.sweep.max_help_rule" in out, err
    assert json.loads((tmp_path / "results.json").read_text())["run"]["sweep"]["max_help_rule"] == "estimate"
    code, _, err = run_cli("report", str(tmp_path))
    assert code == 0, err
    assert "--max-help by the calibration's point estimate" in (tmp_path / "report.md").read_text()
