"""The 3D ObjectNav frozen agent: the tiny 3D task learns in CI time by imitation of the expert
(`train-agent --algo dagger`), and `--init-from` continues training from an agent checkpoint."""

from __future__ import annotations

import json
import shutil

import pytest
from safetensors.torch import load_file

from ask4help.checkpoint import read_checkpoint_meta

pytestmark = pytest.mark.slow


def _success(run_cli, agent) -> float:
    code, out, err = run_cli(
        "evaluate",
        "--task",
        "objectnav3d-tiny",
        "--helper",
        "none",
        "--split",
        "train-agent",
        "--episodes",
        "50",
        "--agent",
        str(agent),
        "--json",
    )
    assert code == 0, err
    return json.loads(out)["success"]


@pytest.fixture(scope="module")
def tiny_agent(tmp_path_factory):
    """One DAgger run on objectnav3d-tiny with the task's defaults (the run the test below measures)."""
    from ask4help.cli.app import main

    out = tmp_path_factory.mktemp("o3d") / "dagger"
    try:
        main(["train-agent", "--task", "objectnav3d-tiny", "--algo", "dagger", "--out", str(out), "--no-progress"])
    except SystemExit as e:
        assert not e.code, e.code
    return out


def test_tiny_3d_task_learns_in_ci_time(run_cli, tiny_agent):
    """DAgger with the tiny task's defaults (16,384 env steps, under a minute on one busy core) makes
    an agent whose success on 50 of its training split's episodes is far above an untrained one's.
    Measured on one core with these commands, seeds 0-4: 100%, 100%, 100%, 100%, 50%; an untrained
    agent (its actor starts near uniform) 4%. The bar, 25%, is half the worst seed and 6x untrained."""
    meta = read_checkpoint_meta(tiny_agent / "model.safetensors")
    assert meta["task"] == "objectnav3d-tiny" and meta["extra"]["algo"] == "dagger"
    assert meta["extra"]["dagger_config"]["num_minibatches"] == 4
    assert _success(run_cli, tiny_agent / "model.safetensors") >= 0.25


def test_init_from_continues_from_the_agent_weights(run_cli, tiny_agent, tmp_path):
    """--init-from starts DAgger, or PPO, from the checkpoint's weights (one rollout of training
    later they have moved a little from there, not to a new initialisation), and the run records
    where it started; --teacher-forcing-steps is DAgger's only."""
    start = tiny_agent / "model.safetensors"
    a = load_file(str(start))
    for algo in ("dagger", "ppo"):
        out = tmp_path / algo
        extra = ["--teacher-forcing-steps", "0"] if algo == "dagger" else []
        code, _, err = run_cli(
            "train-agent",
            "--task",
            "objectnav3d-tiny",
            "--algo",
            algo,
            "--init-from",
            str(start),
            "--steps",
            "256",
            "--envs",
            "4",
            "--checkpoint-every",
            "0",
            "--out",
            str(out),
            "--no-progress",
            *extra,
        )
        assert code == 0, err
        meta = read_checkpoint_meta(out / "model.safetensors")
        if algo == "dagger":
            assert meta["extra"]["init_from"] == str(start)
            assert meta["extra"]["dagger_config"]["teacher_forcing_steps"] == 0
        else:
            assert meta["extra"]["run"]["init_from"] == str(start)
        b = load_file(str(out / "model.safetensors"))
        moved = max(float((a[k] - b[k]).abs().max()) for k in a if k in b and not k.startswith("critic"))
        assert 0 < moved < 0.1, (algo, moved)  # some Adam steps from the start, not a fresh agent
    code, _, err = run_cli(
        "train-agent",
        "--task",
        "objectnav3d-tiny",
        "--teacher-forcing-steps",
        "0",
        "--out",
        str(tmp_path / "x"),
        "--no-progress",
    )
    assert code != 0 and "--algo dagger" in err


def test_ask4help_on_the_3d_agents_beliefs_end_to_end(run_cli, tiny_agent, tmp_path):
    """Every command runs on the pixel task through the Task interface alone: Ask4Help trained on
    the CNN + GRU agent's beliefs, calibrated, every helper evaluated, a sweep with its report, and
    a replay. (Sizes for CI; what a policy learns on objectnav3d is in the README.)"""
    agent = str(tiny_agent / "model.safetensors")
    policy = tmp_path / "policy"
    code, _, err = run_cli(
        "train",
        "--task",
        "objectnav3d-tiny",
        "--agent",
        agent,
        "--steps",
        "512",
        "--envs",
        "4",
        "--out",
        str(policy),
        "--no-progress",
    )
    assert code == 0, err
    meta = read_checkpoint_meta(policy / "model.safetensors")
    assert meta["task"] == "objectnav3d-tiny"
    p = str(policy / "model.safetensors")
    code, _, err = run_cli(
        "calibrate", "--task", "objectnav3d-tiny", "--agent", agent, "--policy", p, "--episodes", "4"
    )
    assert code == 0, err
    calibration = json.loads((policy / "model.calibration.json").read_text())
    assert len(calibration["configs"]) == 30
    # the configurations measured in forked processes (each renders its own frames): the same file
    copy = tmp_path / "copy" / "model.safetensors"
    copy.parent.mkdir()
    shutil.copy(p, copy)
    code, _, err = run_cli(
        "calibrate",
        "--task",
        "objectnav3d-tiny",
        "--agent",
        agent,
        "--policy",
        str(copy),
        "--episodes",
        "4",
        "--workers",
        "2",
    )
    assert code == 0, err
    assert json.loads((copy.parent / "model.calibration.json").read_text()) == calibration
    results = {}
    for helper in (
        ["none"],
        ["expert"],
        ["ask4help", "--reward-config", "0"],
        ["ask4help", "--max-help", "1.0"],
        ["nh", "--p", "0.2"],
        ["mc", "--eps", "0.2"],
        ["mn", "--m", "2", "--n", "2"],
    ):
        code, out, err = run_cli(
            "evaluate",
            "--task",
            "objectnav3d-tiny",
            "--agent",
            agent,
            "--policy",
            p,
            "--helper",
            *helper,
            "--episodes",
            "4",
            "--json",
        )
        assert code == 0, (helper, err)
        results[" ".join(helper)] = json.loads(out)
    assert results["none"]["expert_proportion"] == 0.0 and results["expert"]["expert_proportion"] == 1.0
    assert results["expert"]["success"] == 1.0
    for r in results.values():  # success is each episode's 0 or 1: a share of the 4 episodes
        assert r["episodes"] == 4 and r["success"] in (0.0, 0.25, 0.5, 0.75, 1.0) and "interruptions" in r
    code, _, err = run_cli(
        "sweep",
        "--task",
        "objectnav3d-tiny",
        "--agent",
        agent,
        "--policy",
        p,
        "--grid",
        "reduced",
        "--episodes",
        "2",
        "--repeats",
        "1",
        "--out",
        str(tmp_path / "sweep"),
    )
    assert code == 0, err
    sweep = json.loads((tmp_path / "sweep" / "results.json").read_text())
    assert {"ask4help", "nh", "mc", "none", "expert", "oracle"} <= {pt["method"] for pt in sweep["points"]}
    assert (tmp_path / "sweep" / "report.md").exists() and (tmp_path / "sweep" / "success_vs_help.png").exists()
    code, _, err = run_cli(
        "replay",
        "--task",
        "objectnav3d-tiny",
        "--agent",
        agent,
        "--policy",
        p,
        "--reward-config",
        "0",
        "--episodes",
        "1",
        "--out",
        str(tmp_path / "replay"),
    )
    assert code == 0, err
    assert (tmp_path / "replay" / "episode_000.gif").stat().st_size > 0


def test_shipped_3d_agent_is_the_default_and_not_inert(run_cli):
    """Without --agent the task's shipped agent acts (recorded by its package name, not a path). On
    40 val episodes (two houses) it scored 37.5, 40, 20, 32.5 and 30% for seeds 0-4 (all 300 val
    episodes: 36.3%, checkpoints' README); the bar, 10%, is half the worst seed."""
    code, out, err = run_cli("evaluate", "--task", "objectnav3d", "--helper", "none", "--episodes", "40", "--json")
    assert code == 0, err
    data = json.loads(out)
    assert data["agent"] == "shipped:agent_objectnav3d.safetensors"
    assert 0.1 <= data["success"] < 1.0
    from ask4help.shipped import shipped_checkpoint

    meta = read_checkpoint_meta(shipped_checkpoint("agent_objectnav3d.safetensors"))
    assert meta["task"] == "objectnav3d" and meta["extra"]["teacher"] == "search"
    assert "/work/" not in json.dumps(meta) and meta["command"].startswith("ask4help train-agent --task objectnav3d")


def test_shipped_3d_policy_is_calibrated_and_rescues_the_agent(run_cli):
    """The shipped Ask4Help policy on the 3D agent's beliefs is the task's default, its calibration
    (400 calib episodes) holds the counts the bounds need, and at --target-success 0.9 it
    turns the agent's ~36% into far more on val. On 20 val episodes that deployment (configuration
    18 of the per-step policy shipped since 2026-12-18) scored 100, 100, 95, 95 and 100% for seeds
    0-4 at 8.7-12.8% expert proportion (the agent alone about 36%); the bar, 70%, is far inside them
    and far above the agent."""
    from ask4help.evaluation.bounds import success_lower_bound
    from ask4help.evaluation.calibration import load_calibration
    from ask4help.evaluation.selection import select_for_success
    from ask4help.shipped import shipped_checkpoint

    cal = load_calibration(shipped_checkpoint("ask4help_objectnav3d.safetensors"), 30)
    assert cal["split"] == "calib" and cal["episodes"] == 400 and "oracle" in cal
    chosen = select_for_success(cal, 0.9, 0.9)
    assert success_lower_bound(cal["configs"][chosen]["successes"], 400, 0.9) >= 0.9
    code, out, err = run_cli(
        "evaluate",
        "--task",
        "objectnav3d",
        "--helper",
        "ask4help",
        "--target-success",
        "0.9",
        "--episodes",
        "20",
        "--json",
    )
    assert code == 0, err
    data = json.loads(out)
    assert data["policy"] == "shipped:ask4help_objectnav3d.safetensors" and data["reward_config"] == chosen
    assert data["success"] >= 0.7 and 0.0 < data["expert_proportion"] < 1.0


def test_dagger_looks_observations_up_and_trains_the_weights_of_rendering(run_cli, tmp_path, monkeypatch):
    """DAgger's rollouts run under the envs' ``lookup_observations()``: no env renders a frame, and
    the weights are those of envs that render every one."""
    from contextlib import nullcontext

    from ask4help.agents import dagger
    from ask4help.envs.objectnav3d.env import ObjectNav3DEnv

    args = ("train-agent", "--task", "objectnav3d-tiny", "--algo", "dagger", "--steps", "256", "--envs", "4")
    rendered = []
    real = ObjectNav3DEnv.render_frame
    monkeypatch.setattr(ObjectNav3DEnv, "render_frame", lambda self: rendered.append(1) or real(self))
    code, _, err = run_cli(*args, "--out", str(tmp_path / "looked_up"), "--no-progress")
    assert code == 0 and not rendered, err
    monkeypatch.setattr(dagger, "all_envs", lambda envs, name: nullcontext())
    code, _, err = run_cli(*args, "--out", str(tmp_path / "rendered"), "--no-progress")
    assert code == 0 and rendered, err
    a, b = (load_file(str(tmp_path / d / "model.safetensors")) for d in ("looked_up", "rendered"))
    assert a.keys() == b.keys() and all(bool((a[k] == b[k]).all()) for k in a)
