"""The worked example (examples/minigrid_lavagap, README "Bring your own task") end to end at small
size: train its agent with its own script, then evaluate the baselines, train an Ask4Help policy,
calibrate, sweep and report, all through the real CLI by module:attribute."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

EXAMPLE = Path(__file__).parents[1] / "examples" / "minigrid_lavagap"


@pytest.fixture
def example(monkeypatch, tmp_path):
    monkeypatch.chdir(EXAMPLE)  # the README runs the commands from the example's folder
    monkeypatch.syspath_prepend(str(EXAMPLE))
    agent = tmp_path / "agent.safetensors"
    monkeypatch.setenv("LAVAGAP_AGENT", str(agent))
    yield tmp_path, agent
    for name in ("lavagap", "train_agent"):
        sys.modules.pop(name, None)


def test_the_expert_solves_every_episode_from_any_state():
    sys.path.insert(0, str(EXAMPLE))
    try:
        import numpy as np
        from lavagap import TASK, plan

        env = TASK.env("val")
        rng = np.random.default_rng(0)
        for seed in range(20):
            env.reset(seed=seed)
            for _ in range(int(rng.integers(0, 4))):  # wander first: the expert takes over mid-episode
                _, _, term, trunc, _ = env.step(int(rng.integers(0, 2)))  # turns only: never into lava
            shortest = len(plan(env))
            expert, done, info, steps = TASK.make_expert(), False, {}, 0
            while not done:
                _, _, term, trunc, info = env.step(expert.act(env))
                done, steps = term or trunc, steps + 1
            assert info["success"] and steps == shortest > 0  # reached, along a shortest path
    finally:
        sys.path.remove(str(EXAMPLE))
        sys.modules.pop("lavagap", None)


@pytest.mark.slow
def test_the_example_runs_end_to_end(example, run_cli, capsys):
    tmp, agent = example
    import train_agent

    out = train_agent.main(["--steps", "2048", "--envs", "4", "--out", str(agent)])
    assert out["steps"] == 2048 and agent.is_file()
    capsys.readouterr()  # the script's own line
    T = ("--task", "lavagap:TASK", "--agent", "lavagap:make_agent")

    def ok(*args):
        code, stdout, err = run_cli(*args)
        assert code == 0, (args, err)
        return stdout

    expert = json.loads(ok("evaluate", *T, "--helper", "expert", "--episodes", "20", "--json"))
    alone = json.loads(ok("evaluate", *T, "--helper", "none", "--episodes", "20", "--json"))
    assert expert["success"] == 1.0 and expert["spl"] == 1.0 and alone["success"] < 1.0
    run = tmp / "run"
    ok("train", *T, "--out", str(run), "--steps", "1024", "--envs", "4", "--no-progress")
    policy = ("--policy", str(run / "model.safetensors"))
    ok("calibrate", *T, *policy, "--episodes", "6")
    sweep = tmp / "sweep"
    ok("sweep", *T, *policy, "--grid", "reduced", "--episodes", "4", "--repeats", "1", "--out", str(sweep))
    ok("report", str(sweep))
    results = json.loads((sweep / "results.json").read_text())
    assert results["task"] == "lavagap" and (sweep / "success_vs_help.png").stat().st_size > 1000
    assert {"ask4help", "nh", "mc", "none", "expert"} <= {p["method"] for p in results["points"]}


@pytest.mark.slow
def test_improve_learns_from_the_help_on_a_users_task(monkeypatch, tmp_path, run_cli):
    """``ask4help improve`` on the example's task and agent, both by module:attribute: round 0 trains the
    asker (the example ships none), round 1 fine-tunes the user's agent, saved as a checkpoint that
    records its reference and loads back with ``--agent``."""
    monkeypatch.chdir(EXAMPLE)
    monkeypatch.syspath_prepend(str(EXAMPLE))
    try:
        out = tmp_path / "improve"
        small = ("--episodes-per-round", "16", "--asker-steps", "2048", "--calibration-episodes", "16")
        code, _, err = run_cli(
            "improve", "--task", "lavagap:TASK", "--agent", "lavagap:make_agent", *small, "--measure-episodes", "16",
            "--target-success", "0.5", "--no-thresholds", "--rounds", "1", "--out", str(out), "--no-progress",
        )  # fmt: skip
        assert code == 0, err
        rounds = json.loads((out / "rounds.json").read_text())
        assert [r["round"] for r in rounds] == [0, 1] and rounds[1]["labels"] > 0
        assert rounds[1]["oracle_help_at_95_test"] is None  # LavaGap's env cannot save its state: no oracle
        measured = json.loads((out / "round_01" / "measure.json").read_text())
        assert "get_state" in measured["test"]["oracle_unavailable"]
        from ask4help.checkpoint import read_checkpoint_meta

        assert (
            read_checkpoint_meta(out / "round_01" / "agent.safetensors")["extra"]["agent_ref"] == "lavagap:make_agent"
        )
        code, stdout, err = run_cli(
            "evaluate", "--task", "lavagap:TASK", "--agent", str(out / "round_01" / "agent.safetensors"),
            "--helper", "none", "--episodes", "4", "--json",
        )  # fmt: skip
        assert code == 0, err
    finally:
        for name in ("lavagap", "train_agent"):
            sys.modules.pop(name, None)
