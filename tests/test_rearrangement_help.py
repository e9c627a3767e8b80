"""Ask4Help on rearrangement through the commands a user runs: every helper of ``evaluate`` with the
task's metrics in its JSON, deployment by calibrated target on the shipped policy, and a sweep whose
report plots success and Fixed Strict against help (issue 12)."""

from __future__ import annotations

import json

import pytest

from ask4help.evaluation.calibration import load_calibration
from ask4help.shipped import shipped_checkpoint

TASK_KEYS = ("fixed_strict", "misplaced", "energy")
HELPERS = (
    ("--helper", "none"),
    ("--helper", "expert"),
    ("--helper", "nh", "--p", "0.3"),
    ("--helper", "mc", "--eps", "0.5"),
    ("--helper", "mn", "--m", "20", "--n", "60"),
    ("--helper", "ask4help", "--reward-config", "9"),
    ("--helper", "ask4help", "--reward-config", "9", "--budget", "10"),
    ("--helper", "ask4help", "--reward-config", "9", "--expert", "corrupted", "--expert-eps", "0.4"),
    ("--helper", "ask4help", "--max-help", "0.3"),
    ("--helper", "ask4help", "--target-success", "0.9"),
)


@pytest.mark.parametrize("args", HELPERS, ids=lambda a: " ".join(a[1:]))
def test_every_helper_evaluates_rearrangement_with_its_metrics(args, run_cli):
    code, out, err = run_cli(
        "evaluate", "--task", "rearrangement", *args, "--episodes", "3", "--repeats", "2", "--envs", "3", "--json"
    )
    assert code == 0, err
    data = json.loads(out)
    assert data["episodes"] == 3 and all(f"{key}_std" in data for key in ("success", "expert_proportion", *TASK_KEYS))
    # success is each episode's 0 or 1 (a share of the 3 episodes x 2 repeats); an episode succeeds
    # when it ends with no energy left: then every object is fixed and none is misplaced
    assert data["success"] * 6 == pytest.approx(round(data["success"] * 6)), data["success"]
    assert data["success"] <= data["fixed_strict"]
    solved = data["success"] == 1.0
    assert (data["energy"] == 0.0) == solved and (data["misplaced"] == 0.0) == solved
    if args[1] == "nh":  # asks at each step with probability 0.3 (measured: 0.274)
        assert abs(data["expert_proportion"] - 0.3) < 0.15, data["expert_proportion"]
    if "--budget" in args:  # at most 10 expert steps an episode (measured: 7.67)
        assert 0.0 < data["expert_actions"] <= 10.0, data["expert_actions"]
    if args[1] == "expert":  # the expert alone fixes the room: no energy left, every object in place
        assert data["success"] == 1.0 and data["fixed_strict"] == 1.0 and data["energy"] == 0.0
        assert data["expert_proportion"] == 1.0
    if args[1] == "none":
        assert data["expert_proportion"] == 0.0


def test_the_shipped_policy_is_calibrated_for_deployment_by_target():
    """The shipped calibration holds the counts the bounds need (400 episodes of the unseen calib
    houses), and a 0.9 target picks a configuration whose calibrated success clears it."""
    from ask4help.evaluation.bounds import success_lower_bound
    from ask4help.evaluation.selection import select_for_success

    cal = load_calibration(shipped_checkpoint("ask4help_rearrangement.safetensors"), 30)
    assert cal["split"] == "calib" and cal["episodes"] == 400
    assert all(len(c["outcomes"]) == 400 for c in cal["configs"])
    base = [c for c in cal["configs"] if "ask_threshold" not in c]  # the sampled configurations, in order
    assert [c["reward_config"] for c in base] == list(range(30))
    assert len(cal["configs"]) == 30 * 10  # and each at the nine thresholds of --thresholds
    chosen = base[select_for_success(cal, 0.9, 0.9)]
    assert success_lower_bound(chosen["successes"], 400, 0.9) >= 0.9 and chosen["expert_proportion"] <= 0.30
    cleared = [c for c in base if success_lower_bound(c["successes"], 400, 0.9) >= 0.9]
    assert chosen["expert_proportion"] == min(c["expert_proportion"] for c in cleared)


def test_sweep_report_plots_success_and_fixed_strict(tmp_path, run_cli):
    out = tmp_path / "sweep"
    code, stdout, err = run_cli(
        "sweep", "--task", "rearrangement", "--out", str(out), "--grid", "reduced", "--episodes", "2", "--repeats", "1"
    )
    assert code == 0, err
    results = json.loads((out / "results.json").read_text())
    assert results["plot_metrics"] == ["fixed_strict"]
    assert {"ask4help", "nh", "mc", "none", "expert", "oracle"} == {p["method"] for p in results["points"]}
    assert all("fixed_strict" in p for p in results["points"])
    for name in ("success_vs_help.png", "fixed_strict_vs_help.png"):
        assert (out / name).stat().st_size > 1000, name
    assert not (out / "spl_vs_help.png").exists()
    report = (out / "report.md").read_text()
    assert "fixed strict (%)" in report and "![fixed strict vs help](fixed_strict_vs_help.png)" in report
    assert "fixed strict %" in stdout
    # `ask4help report` re-renders it from results.json alone, with the same plots
    (out / "fixed_strict_vs_help.png").unlink()
    code, _, err = run_cli("report", str(out))
    assert code == 0, err
    assert (out / "fixed_strict_vs_help.png").stat().st_size > 1000
