"""The rearrangement frozen agent: `train-agent --algo dagger` (imitation of the expert) makes a
loadable agent checkpoint."""

from __future__ import annotations

import json

from ask4help.checkpoint import read_checkpoint_meta


def test_cli_dagger_tiny_makes_a_loadable_agent(run_cli, tmp_path):
    out = tmp_path / "dagger"
    code, _, err = run_cli("train-agent", "--task", "rearrangement-tiny", "--algo", "dagger", "--steps", "512",
                           "--envs", "4", "--checkpoint-every", "256", "--out", str(out), "--no-progress")
    assert code == 0, err
    assert (out / "checkpoints" / "step_000000000256" / "model.safetensors").exists()
    meta = read_checkpoint_meta(out / "model.safetensors")
    assert meta["kind"] == "agent" and meta["task"] == "rearrangement-tiny" and meta["steps"] == 512
    assert meta["extra"]["algo"] == "dagger"  # one rollout = 4 envs x 64 steps
    code, out_json, err = run_cli("evaluate", "--task", "rearrangement-tiny", "--helper", "none", "--episodes", "3",
                                  "--agent", str(out / "model.safetensors"), "--json")
    assert code == 0, err
    assert json.loads(out_json)["episodes"] == 3
    code, _, err = run_cli("train-agent", "--algo", "dagger", "--resume", str(out))
    assert code != 0 and "not resumable" in err

