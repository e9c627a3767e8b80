"""The drift alarm through the commands: ``evaluate --target-success`` reports the confidence
sequences against the calibration it deployed, ``--alarm`` stops a shifted deployment (exit 3, one
line on stderr) within a measured number of episodes and leaves an unshifted one running to the
end, and ``human report`` checks the participants' trials the same way.

The shifts (``benchmarks/drift_alarm.py``, where the docs' numbers come from): the corrupted
expert CE-0.5 (CE-0.2 does not break ObjectNav's promise: measured 91.3% success and 5.5% help on
val against 0.9 and 6.2%), a weaker agent (the shipped one at temperature 2) and bigger houses
(19 x 19, up to 7 rooms). The bounds asserted are generous multiples of what 5 seeds measured."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import ask4help
from ask4help.human.db import TrialDB

ROOT = Path(__file__).resolve().parents[1]
DEPLOY = ("evaluate", "--task", "objectnav", "--helper", "ask4help", "--target-success", "0.9", "--split", "val")


def _cli(*args: str) -> tuple[int, str, str]:
    """The CLI in a fresh process from the repository root (``benchmarks.drift_alarm:...`` importable;
    the bigger-houses task is named ``objectnav``, which an in-process registry already holds)."""
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(ask4help.__file__).parents[1]), str(ROOT)])}
    done = subprocess.run(
        [sys.executable, "-m", "ask4help", *args], cwd=ROOT, env=env, capture_output=True, text=True, timeout=600
    )
    return done.returncode, done.stdout, done.stderr


def test_alarm_refusals(run_cli):
    code, _, err = run_cli("evaluate", "--helper", "nh", "--p", "0.2", "--alarm")
    assert code == 2 and "--alarm watches a deployment by target" in err
    code, _, err = run_cli("evaluate", "--helper", "ask4help", "--target-success", "0.9", "--alarm", "--repeats", "2")
    assert code == 2 and "--repeats 1" in err


@pytest.mark.slow
def test_unshifted_deployment_reports_the_sequences_and_runs_to_the_end(run_cli):
    code, out, err = run_cli(*DEPLOY, "--alarm", "--json")
    assert code == 0, err
    data = json.loads(out)
    drift = data["drift"]
    assert data["episodes"] == drift["episodes"] == 300 and not drift["rejected"]
    assert drift["success"]["promised"] == 0.9 and drift["success"]["lower"] <= data["success"] <= 1.0
    assert drift["help"]["lower"] <= data["expert_proportion"] <= drift["help"]["upper"] <= 1.0
    assert 0.0 < drift["help"]["promised"] < 0.2 and "upper bound" in drift["help"]["source"]
    code, out, _ = run_cli(*DEPLOY, "--episodes", "40")
    assert code == 0 and "drift (95% anytime-valid confidence sequences over 40 episodes)" in out
    assert "vs >= 0.900 (--target-success 0.9): holds" in out


# (shift flags, the alarm that fires, at most this many episodes: 5 seeds measured, docs/how-to/deploy.md)
SHIFTS = {
    "CE-0.5": (("--expert", "corrupted", "--expert-eps", "0.5"), "help", 150),  # measured 34-44
    "weaker agent": (("--agent", "benchmarks.drift_alarm:weaker_objectnav_agent"), "help", 60),  # 13-20
    "bigger houses": (("--task", "benchmarks.drift_alarm:bigger_houses"), None, 300),  # 23-151
}


@pytest.mark.slow
@pytest.mark.parametrize("name", list(SHIFTS))
def test_the_alarm_stops_a_shifted_deployment_within_its_measured_episodes(name):
    flags, what, bound = SHIFTS[name]
    args = [a for a in DEPLOY if a not in ("--task", "objectnav")] if "--task" in flags else list(DEPLOY)
    code, out, err = _cli(*args, *flags, "--seed", "0", "--alarm", "--json")
    assert code == 3, err
    drift = json.loads(out)["drift"]
    assert drift["rejected"] and drift["rejected_at"] == drift["episodes"] <= bound
    assert what is None or drift["rejected_what"] == what
    line = err.strip().splitlines()[-1]
    assert line.startswith(f"drift alarm: after {drift['episodes']} episodes the 95% confidence sequence")
    assert line.endswith("run stopped")
    assert json.loads(out)["episodes"] == drift["episodes"]  # the results are those of the episodes run


def _trials(db: TrialDB, outcomes: list[tuple[float, float]], policy: str) -> None:
    db.ensure_participant("p1")
    for k, (success, help_) in enumerate(outcomes):
        tid = db.start_trial(
            participant="p1",
            episode_index=k,
            task="objectnav",
            split="val",
            scene="val-0",
            episode_id=f"val-0/{k}",
            episode_ref={"list_index": k},
            seed=k,
            reward_config=13,
            policy=policy,
            policy_checksum="c",
            agent="shipped:agent_objectnav.safetensors",
            agent_checksum="c",
        )
        from ask4help.evaluation.stepper import StepRecord

        metrics = {"success": success, "spl": 0.5, "episode_length": 10.0, "expert_proportion": help_}
        db.record_step(tid, StepRecord(0, False, False, 0, metrics), "MoveAhead", None, None)


def test_human_report_checks_the_trials_against_the_deployed_calibration(tmp_path, run_cli):
    """Trials of the shipped ObjectNav policy at configuration 13 (the --target-success 0.9 pick):
    people who succeed in 16 of 40 trials and need help at 30% of the steps break both promises."""
    path = tmp_path / "trials.sqlite"
    db = TrialDB(path)
    _trials(db, [(float(k % 5 < 2), 0.3) for k in range(40)], "shipped:ask4help_objectnav.safetensors")
    db.close()
    code, out, err = run_cli("human", "report", "--db", str(path), "--target-success", "0.9", "--json")
    assert code == 0, err
    (entry,) = json.loads(out)["drift"]
    drift = entry["drift"]
    assert entry["reward_config"] == 13 and drift["episodes"] == 40 and drift["rejected"]
    assert drift["success"]["promised"] == 0.9 and drift["success"]["upper"] <= 0.9
    assert drift["success"]["rejected_at"] <= 40 and drift["help"]["rejected_at"] <= 40
    code, out, _ = run_cli("human", "report", "--db", str(path))
    line = next(x for x in out.splitlines() if x.startswith("configuration 13 of shipped:ask4help_objectnav"))
    assert "lower bound at confidence 0.9" in line and "REJECTED at episode" in line


def test_human_report_of_a_policy_without_calibration_says_so(tmp_path, run_cli):
    path = tmp_path / "trials.sqlite"
    db = TrialDB(path)
    _trials(db, [(1.0, 0.1)] * 3, str(tmp_path / "nowhere.safetensors"))
    db.close()
    code, out, _ = run_cli("human", "report", "--db", str(path), "--json")
    assert code == 0 and "no calibration beside the policy" in json.loads(out)["drift"][0]["note"]
