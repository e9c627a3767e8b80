"""The rearrangement frozen agent: `train-agent --algo dagger` (imitation of the expert) makes a
loadable agent checkpoint, and the shipped agent is the task's default and is weak but not inert."""

from __future__ import annotations

import json

import pytest

from ask4help.checkpoint import read_checkpoint_meta
from ask4help.shipped import shipped_checkpoint


@pytest.mark.slow
def test_cli_dagger_tiny_makes_a_loadable_agent(run_cli, tmp_path):
    out = tmp_path / "dagger"
    code, _, err = run_cli(
        "train-agent",
        "--task",
        "rearrangement-tiny",
        "--algo",
        "dagger",
        "--steps",
        "512",
        "--envs",
        "4",
        "--checkpoint-every",
        "256",
        "--out",
        str(out),
        "--no-progress",
    )
    assert code == 0, err
    assert (out / "checkpoints" / "step_000000000256" / "model.safetensors").exists()
    meta = read_checkpoint_meta(out / "model.safetensors")
    assert meta["kind"] == "agent" and meta["task"] == "rearrangement-tiny" and meta["steps"] == 512
    assert meta["extra"]["algo"] == "dagger"  # one rollout = 4 envs x 64 steps
    code, out_json, err = run_cli(
        "evaluate",
        "--task",
        "rearrangement-tiny",
        "--helper",
        "none",
        "--episodes",
        "3",
        "--agent",
        str(out / "model.safetensors"),
        "--json",
    )
    assert code == 0, err
    assert json.loads(out_json)["episodes"] == 3
    code, _, err = run_cli("train-agent", "--algo", "dagger", "--resume", str(out))
    assert code != 0 and "not resumable" in err


def test_shipped_agent_is_the_default_and_weak(run_cli):
    path = shipped_checkpoint("agent_rearrangement.safetensors")
    assert path.stat().st_size < 5 * 2**20
    meta = read_checkpoint_meta(path)
    assert meta["task"] == "rearrangement" and "/work" not in json.dumps(meta) and "/tmp" not in json.dumps(meta)
    # no --agent: the task's shipped agent; 40 val episodes (two scenes), seed 0
    code, out, err = run_cli(
        "evaluate",
        "--task",
        "rearrangement",
        "--helper",
        "none",
        "--split",
        "val",
        "--episodes",
        "40",
        "--envs",
        "20",
        "--json",
    )
    assert code == 0, err
    r = json.loads(out)
    assert r["agent"] == "shipped:agent_rearrangement.safetensors"
    assert r["success"] <= 0.5 and r["fixed_strict"] >= r["success"] and r["fixed_strict"] > 0
