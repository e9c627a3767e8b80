"""The 3D ObjectNav frozen agent: the tiny 3D task learns in CI time by imitation of the expert
(`train-agent --algo dagger`), and `--init-from` continues training from an agent checkpoint."""

from __future__ import annotations

import json

import pytest
from safetensors.torch import load_file

from ask4help.checkpoint import read_checkpoint_meta

TINY_STEPS = "TODO"


def _success(run_cli, agent) -> float:
    code, out, err = run_cli("evaluate", "--task", "objectnav3d-tiny", "--helper", "none", "--split", "train-ask",
                             "--episodes", "50", "--agent", str(agent), "--json")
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
    """DAgger with the tiny task's defaults reaches a success rate on unseen (train-ask) episodes far
    above an untrained agent's. Measured on one core, seeds 0-4: BAR_DOC."""
    meta = read_checkpoint_meta(tiny_agent / "model.safetensors")
    assert meta["task"] == "objectnav3d-tiny" and meta["extra"]["algo"] == "dagger"
    assert meta["extra"]["dagger_config"]["num_minibatches"] == 4
    assert _success(run_cli, tiny_agent / "model.safetensors") >= BAR


def test_init_from_continues_from_the_agent_weights(run_cli, tiny_agent, tmp_path):
    """--init-from starts DAgger from the checkpoint's weights (one rollout of training later they
    have moved from there, not from a fresh agent), and records where it started; PPO refuses it."""
    start = tiny_agent / "model.safetensors"
    out = tmp_path / "cont"
    code, _, err = run_cli("train-agent", "--task", "objectnav3d-tiny", "--algo", "dagger", "--init-from", str(start),
                           "--steps", "256", "--envs", "4", "--teacher-forcing-steps", "0", "--out", str(out),
                           "--no-progress")
    assert code == 0, err
    meta = read_checkpoint_meta(out / "model.safetensors")
    assert meta["extra"]["init_from"] == str(start) and meta["extra"]["dagger_config"]["teacher_forcing_steps"] == 0
    a, b = load_file(str(start)), load_file(str(out / "model.safetensors"))
    moved = max(float((a[k] - b[k]).abs().max()) for k in a)
    assert 0 < moved < 0.1  # a few Adam steps of lr 1e-3 from the start, not a new initialisation
    code, _, err = run_cli("train-agent", "--task", "objectnav3d-tiny", "--init-from", str(start), "--out",
                           str(tmp_path / "ppo"), "--no-progress")
    assert code != 0 and "--algo dagger" in err
