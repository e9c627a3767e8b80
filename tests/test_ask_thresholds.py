"""Operating points at an ask threshold: the policy asks exactly when its P(expert) > t. Labels,
the helper's decisions, the dial's direction on the shipped policy, calibration rows, selection by
target among them (and without them for the human page), the resampled check, the sweep's points
and the report, and the CLI's one-line errors."""

from __future__ import annotations

import json
import shutil

import numpy as np
import pytest
import torch

from ask4help.config import CalibrationPlan
from ask4help.errors import Ask4HelpError
from ask4help.evaluation import helpers as H
from ask4help.evaluation.calibration import (
    calibrate,
    calibration_episodes,
    check_extendable,
    frontier_points,
    load_calibration,
)
from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.evaluate import run_helper
from ask4help.evaluation.metrics import aggregate
from ask4help.evaluation.operating_points import DEFAULT_THRESHOLDS, describe, parse_point, point_label, sort_key
from ask4help.evaluation.selection import pick_max_help, select_for_success
from ask4help.help.train import make_help_env
from ask4help.shipped import shipped_checkpoint
from ask4help.tasks import get_task

from toy_envs import problem


def test_labels_round_trip_and_refuse_what_is_not_one():
    assert point_label(13) == 13 and parse_point(13) == (13, None)
    assert point_label(13, 0.88) == "13@0.88" and parse_point("13@0.88") == (13, 0.88)
    assert describe("13@0.88") == "configuration 13 at ask threshold 0.88" and describe(4) == "configuration 4"
    assert sorted([3, "2@0.5", 2, "2@0.1"], key=sort_key) == [2, "2@0.1", "2@0.5", 3]
    for bad, words in (
        ("13@1.5", "strictly between 0 and 1"),
        ("x@0.5", "'i@t'"),
        ("-1", ">= 0"),
        ("3@0", "strictly between"),
    ):
        with pytest.raises(Ask4HelpError, match=words):
            parse_point(bad)
    with pytest.raises(Ask4HelpError, match="strictly between"):
        point_label(0, 1.0)


def test_the_helper_asks_exactly_where_p_expert_is_above_the_threshold(shipped_objectnav):
    agent, policy, setup = shipped_objectnav
    loop = make_help_env(
        problem(setup, agent),
        "train-ask",
        6,
        fixed_reward_config=13,
        episodes=calibration_episodes(get_task("objectnav"), 12, 0, "train-ask"),
        engine="batched",
    )
    helper = H.Ask4HelpHelper(policy, 13, ask_threshold=0.05)
    probe = H.Ask4HelpHelper(policy, 13)  # the same policy state, for P(expert)
    helper.reset(6, 0)
    probe.reset(6, 0)
    obs, _ = loop.reset(seed=0)
    start = np.ones(6, dtype=bool)
    seen = set()
    for _ in range(150):
        tensors = {k: torch.as_tensor(v) for k, v in obs.items()}
        _, p_expert, probe.state = policy.decide(tensors, probe.state, torch.as_tensor(start))
        ask = helper.decide(H.HelperInputs.of(loop), obs, start)
        assert np.array_equal(ask, (p_expert > 0.05).numpy().astype(np.int64))
        seen |= set(ask.tolist())
        obs, _, start, _, _ = loop.step(ask)
    assert seen == {0, 1}


def test_lowering_the_threshold_asks_more_and_succeeds_more(shipped_objectnav):
    """The dial's direction on the shipped policy (train-ask): configuration 13 at 0.98, 0.5, 0.02."""
    agent, policy, setup = shipped_objectnav
    episodes = calibration_episodes(get_task("objectnav"), 60, 0, "train-ask")
    got = [
        aggregate(
            run_helper(
                problem(setup, agent),
                H.Ask4HelpHelper(policy, 13, ask_threshold=t),
                episodes,
                "train-ask",
            )
        )
        for t in (0.98, 0.5, 0.02)
    ]
    help_, success = [g["expert_proportion"] for g in got], [g["success"] for g in got]
    assert help_[0] < help_[1] < help_[2] and success[0] < success[2]
    assert help_[2] > 2 * help_[0]


def _row(label, success, ep, n=400):
    i, t = parse_point(label)
    return {
        "reward_config": i,
        **({} if t is None else {"ask_threshold": t}),
        "expert_proportion": ep,
        "success": success,
        "successes": round(success * n),
        "expert_proportion_var": 0.001,
    }


def test_selection_picks_among_thresholded_points_and_the_page_gets_configurations_only():
    cal = {
        "episodes": 400,
        "configs": [
            _row(0, 0.55, 0.02),
            _row(1, 0.70, 0.05),
            _row(2, 0.94, 0.08),
            _row("1@0.88", 0.80, 0.045),
            _row("2@0.5", 0.95, 0.075),
            _row("2@0.12", 0.98, 0.09),
        ],
    }
    # one bound per candidate (held out, the default among thresholded points: test_held_out_selection.py)
    assert (
        select_for_success(cal, 0.9, thresholds=True, selection="bound") == "2@0.5"
    )  # less help than 2, more success
    assert select_for_success(cal, 0.9) == 2  # the default: configurations only
    assert pick_max_help(cal, 0.05, thresholds=True, selection="bound", rule="estimate").label == 1
    assert pick_max_help(cal, 0.046, thresholds=True, selection="bound", rule="estimate").label == "1@0.88"
    assert pick_max_help(cal, 0.046, rule="estimate").label == 0
    assert frontier_points(cal) == ["1@0.88", "2@0.5", "2@0.12"]
    assert frontier_points(cal, 2) == ["1@0.88", "2@0.12"]
    with pytest.raises(Ask4HelpError, match="configuration 2 at ask threshold 0.12"):
        select_for_success(cal, 0.999, thresholds=True, selection="bound")


def test_the_resampled_check_names_operating_points():
    from ask4help.evaluation.coverage import target_misses

    n, rng = 300, np.random.default_rng(0)
    rows = []
    for label, p, h in ((0, 0.8, 0.02), ("0@0.3", 0.95, 0.04), (1, 0.97, 0.1)):
        wins = rng.permutation(np.arange(n) < round(p * n))
        rows.append(
            {
                **_row(label, wins.mean(), h, n),
                "outcomes": "".join("1" if w else "0" for w in wins),
                "proportions": [h] * n,
            }
        )
    got = target_misses(
        {"episodes": n, "configs": rows},
        0.9,
        0.9,
        measured={0: 0.8, "0@0.3": 0.85, 1: 0.96},
        resamples=300,
        thresholds=True,
        selection="bound",
    )
    # the usual pick is "0@0.3" (below the target on the split); now and then configuration 1 (above)
    assert got["abstained"] == 0.0 and got["missed_on_pool"] == 0.0 and got["missed_on_split"] > 0.9
    assert got["measured_configs"] == 2
    # picking among the configurations only, as deployment does by default: configuration 1, no miss
    plain = target_misses({"episodes": n, "configs": rows}, 0.9, 0.9, measured={0: 0.8, 1: 0.96}, resamples=300)
    assert plain["missed_on_split"] == 0.0 and plain["measured_configs"] == 1


def test_calibrate_with_thresholds_then_evaluate_and_sweep_use_them(tmp_path, run_cli, shipped_objectnav):
    agent, policy, setup = shipped_objectnav
    # the CLI: a thresholded calibration beside a copy of the policy
    pol = tmp_path / "policy.safetensors"
    shutil.copy(shipped_checkpoint("ask4help_objectnav.safetensors"), pol)
    code, out, err = run_cli("calibrate", "--policy", str(pol), "--episodes", "3", "--thresholds", "--workers", "2")
    assert code == 0, err
    written = load_calibration(pol, 30)
    labels = [(r["reward_config"], r.get("ask_threshold")) for r in written["configs"]]
    assert len(labels) == 30 * (1 + len(DEFAULT_THRESHOLDS)) and labels[:30] == [(i, None) for i in range(30)]
    assert labels[30 : 30 + len(DEFAULT_THRESHOLDS)] == [(0, t) for t in DEFAULT_THRESHOLDS]
    # the command shows what it measured: each configuration's success and help, then the file
    assert "calibrated configurations on 3 calib episodes" in out
    row13 = written["configs"][13]
    cells = [[c.strip() for c in line.split("│")[1:-1]] for line in out.splitlines() if line.count("│") == 4]
    assert ["13", f"{100 * row13['success']:.1f}", f"{100 * row13['expert_proportion']:.1f}"] in cells
    assert f"and {30 * len(DEFAULT_THRESHOLDS)} operating points at an ask threshold" in out
    # its sampled rows are what a calibration without thresholds measures
    plain = calibrate(problem(setup, agent), policy, CalibrationPlan(episodes=3))
    assert written["configs"][:30] == plain["configs"]
    code, out, err = run_cli(
        "evaluate",
        "--helper",
        "ask4help",
        "--policy",
        str(pol),
        "--reward-config",
        "13",
        "--ask-threshold",
        "0.5",
        "--episodes",
        "8",
        "--split",
        "train-ask",
        "--json",
    )
    assert code == 0, err
    data = json.loads(out)
    assert data["reward_config"] == 13 and data["ask_threshold"] == 0.5
    direct = aggregate(
        run_helper(
            problem(setup, agent),
            H.Ask4HelpHelper(policy, 13, ask_threshold=0.5),
            select_episodes(get_task("objectnav"), "train-ask", limit=8),
            "train-ask",
        )
    )
    assert data["success"] == direct["success"] and data["expert_proportion"] == direct["expert_proportion"]
    # --max-help picks among the configurations unless --pick-thresholds lets it pick thresholded points
    picks = {}
    for extra in ((), ("--pick-thresholds",)):
        code, out, err = run_cli(
            "evaluate",
            "--helper",
            "ask4help",
            "--policy",
            str(pol),
            "--max-help",
            "0.05",
            "--max-help-rule",
            "estimate",  # the calibration's few episodes bound no point's help below 0.05
            "--episodes",
            "2",
            "--json",
            *extra,
        )
        assert code == 0, err
        picks[extra] = json.loads(out)
    assert picks[()]["ask_threshold"] is None
    chosen = pick_max_help(written, 0.05, thresholds=True, rule="estimate").label
    assert (
        picks[("--pick-thresholds",)]["reward_config"],
        picks[("--pick-thresholds",)]["ask_threshold"],
    ) == parse_point(chosen)
    # a sweep adds the calibration's thresholded frontier points to the configurations it sweeps
    from ask4help.config import DEMO_SWEEP
    from ask4help.evaluation.sweep import SweepInputs, plan

    inputs = SweepInputs(problem=problem(setup, agent), policy=policy, episodes=[], split="val", calibration=written)
    labels = [pt.param for pt in plan(inputs, DEMO_SWEEP) if pt.table == "points" and pt.method == "ask4help"]
    wanted = frontier_points(written, DEMO_SWEEP.threshold_points)
    assert wanted and labels == [*DEMO_SWEEP.reward_configs, *wanted]
    assert all(isinstance(x, str) and "@" in x for x in wanted)
    for args, words in (
        (("--ask-threshold", "1.5", "--reward-config", "13"), ("--ask-threshold", "between 0 and 1")),
        (("--ask-threshold", "0.5", "--max-help", "0.1"), ("--ask-threshold", "--reward-config")),
        (("--helper", "nh", "--p", "0.1", "--ask-threshold", "0.5"), ("--ask-threshold", "--helper ask4help")),
    ):
        full = (
            ("evaluate", "--helper", "ask4help", "--policy", str(pol), *args)
            if args[0] != "--helper"
            else ("evaluate", *args)
        )
        code, _, err = run_cli(*full)
        assert code == 2 and len(err.strip().splitlines()) == 1 and all(w in err for w in words), (args, err)


def test_the_report_draws_thresholded_points_as_their_own_curve(tmp_path):
    from ask4help.evaluation.report import help_needed, write_report
    from ask4help.help.terms import HELP_METRICS

    def row(method, param, success, ep):
        r = {"method": method, "param": param, "episodes": 10}
        for k in HELP_METRICS:
            r[k] = r[k + "_std"] = 0.0
        return {**r, "success": success, "expert_proportion": ep}

    points = [
        row("ask4help", 12, 0.7, 0.05),
        row("ask4help", 13, 0.91, 0.08),
        row("ask4help", "13@0.88", 0.8, 0.05),
        row("nh", 0.1, 0.6, 0.1),
        row("mc", 0.3, 0.6, 0.2),
        row("none", None, 0.4, 0.0),
    ]
    path = write_report(tmp_path, {"points": points}, {"task": "objectnav", "split": "val"})
    text = path.read_text()
    assert "| ask4help | 13@0.88 |" in text and (tmp_path / "success_vs_help.png").stat().st_size > 1000
    assert help_needed(points, "ask4help", 0.8) == 0.05  # the thresholded point is on Ask4Help's curve


def test_calibrate_measures_the_thresholds_it_is_given(tmp_path, run_cli):
    """``calibrate --threshold T`` (repeatable) measures those thresholds instead of the default nine."""
    pol = tmp_path / "policy.safetensors"
    shutil.copy(shipped_checkpoint("ask4help_objectnav.safetensors"), pol)
    code, out, err = run_cli(
        "calibrate",
        "--policy",
        str(pol),
        "--episodes",
        "2",
        "--threshold",
        "0.999",
        "--threshold",
        "0.5",
        "--workers",
        "2",
    )
    assert code == 0, err
    rows = load_calibration(pol, 30)["configs"]
    assert [(r["reward_config"], r.get("ask_threshold")) for r in rows] == [(i, None) for i in range(30)] + [
        (i, t) for i in range(30) for t in (0.999, 0.5)
    ]
    # --extend keeps those rows and measures only the new threshold's: the file of one run measuring all three
    code, _, err = run_cli(
        "calibrate", "--policy", str(pol), "--episodes", "2", "--threshold", "0.9", "--extend", "--workers", "2"
    )
    assert code == 0, err
    assert "30/30" in err  # only the 30 new operating points were measured
    fresh = tmp_path / "fresh" / "policy.safetensors"
    fresh.parent.mkdir()
    shutil.copy(pol, fresh)
    code, _, err = run_cli(
        "calibrate",
        "--policy",
        str(fresh),
        "--episodes",
        "2",
        "--threshold",
        "0.5",
        "--threshold",
        "0.999",
        "--threshold",
        "0.9",
        "--workers",
        "2",
    )
    assert code == 0, err
    extended = pol.with_name("policy.calibration.json").read_text()
    assert extended == fresh.with_name("policy.calibration.json").read_text()
    assert len(json.loads(extended)["policy_checksum"]) == 64
    # what it cannot extend: other episodes, another seed, other weights, no file
    for args, words in (
        (("--episodes", "3"), ["episodes 2", "3"]),
        (("--seed", "1"), ["seed 0", "1"]),
        (("--split", "train-ask"), ["split 'calib'", "'train-ask'"]),
    ):
        code, _, err = run_cli("calibrate", "--policy", str(pol), "--episodes", "2", *args, "--extend")
        assert code == 2 and len(err.strip().splitlines()) == 1 and all(w in err for w in words), err
    data = json.loads(extended)
    data["agent_checksum"] = "0" * 64
    pol.with_name("policy.calibration.json").write_text(json.dumps(data))
    code, _, err = run_cli("calibrate", "--policy", str(pol), "--episodes", "2", "--extend")
    assert code == 2 and "agent_checksum" in err and len(err.strip().splitlines()) == 1, err
    # a run with a success predictor does not extend rows measured without one
    mine = {k: data[k] for k in ("policy_checksum", "agent_checksum")}
    with pytest.raises(Ask4HelpError, match="success_predictor_checksum"):
        check_extendable(
            data,
            episodes=2,
            seed=0,
            engine=data["engine"],
            split="calib",
            checksums={**mine, "agent_checksum": "0" * 64, "success_predictor_checksum": "1" * 64},
        )
    check_extendable(
        data, episodes=2, seed=0, engine="reference", split="calib", checksums={**mine, "agent_checksum": "0" * 64}
    )
    other = tmp_path / "other.safetensors"
    shutil.copy(pol, other)
    code, _, err = run_cli("calibrate", "--policy", str(other), "--extend")
    assert code == 2 and "no calibration beside the policy" in err, err
    assert json.loads(pol.with_name("policy.calibration.json").read_text()) == data  # refused: the file is untouched
