"""The frozen-agent interface, the built-in agent, its checkpoints and its PPO training."""

import copy
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from ask4help.agents.base import freeze, weights_checksum
from ask4help.agents.registry import load_agent
from ask4help.agents.train import agent_trainer
from ask4help.checkpoint import load_checkpoint
from ask4help.config import AGENT_PPO as AGENT_DEFAULTS
from ask4help.errors import CheckpointError
from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.evaluate import evaluate_helper
from ask4help.evaluation.helpers import NoHelp
from ask4help.help.train import HelpSetup
from ask4help.runs import AgentRun
from ask4help.tasks import get_task
from ask4help.tasks.objectnav import build_agent

from toy_envs import problem

TINY = "objectnav-tiny"


def _obs_batch(env, n=3, seed=0):
    obs = [env.reset(seed=seed + i)[0] for i in range(n)]
    return {k: torch.as_tensor(np.stack([o[k] for o in obs])) for k in obs[0]}


def test_agent_interface_and_sequence_equivalence():
    env = get_task("objectnav").env("val")
    torch.manual_seed(0)
    agent = freeze(build_agent(env))
    obs = _obs_batch(env)
    state = agent.initial_state(3)
    out = agent.step(obs, state, torch.ones(3, dtype=torch.bool))
    assert out.logits.shape == (3, 4) and out.beliefs.shape == (3, agent.belief_size)
    # forward over (T, B) equals T single steps, with a reset in the middle
    starts = torch.tensor([[1, 1, 1], [0, 1, 0], [0, 0, 0]], dtype=torch.bool)
    seq = {k: v.unsqueeze(0).expand(3, *v.shape) for k, v in obs.items()}
    logits, _, _ = agent(seq, state, starts)
    h = state
    for t in range(3):
        o = agent.step(obs, h, starts[t])
        h = o.state
        assert torch.allclose(o.logits, logits[t], atol=1e-6)
    assert not any(p.requires_grad for p in agent.parameters()) and not agent.training


def _train(out: Path, updates: int, until: int | None = None, resume: bool = False, every: int = 0):
    cfg = replace(
        AGENT_DEFAULTS, total_steps=4 * 32 * updates, num_envs=4, num_steps=32, checkpoint_every=every, seed=3
    )
    trainer = agent_trainer(get_task(TINY), out, AgentRun(task=TINY, ppo=cfg))
    if resume:
        trainer.resume()
    trainer.train(progress=False, until_update=until)
    trainer.close()
    return trainer


@pytest.mark.slow
def test_checkpoint_round_trip_gives_identical_outputs(tmp_path):
    trainer = _train(tmp_path / "run", updates=2)
    env = get_task(TINY).env("val")
    loaded = load_agent(tmp_path / "run" / "model.safetensors", get_task(TINY), env)
    obs = _obs_batch(env)
    start = torch.ones(3, dtype=torch.bool)
    a = trainer.policy.step(obs, trainer.policy.initial_state(3), start)
    b = loaded.step(obs, loaded.initial_state(3), start)
    assert torch.equal(a.logits, b.logits) and torch.equal(a.beliefs, b.beliefs)
    _, meta = load_checkpoint(tmp_path / "run" / "model.safetensors")
    assert meta["task"] == TINY and meta["kind"] == "agent" and meta["steps"] == 256
    assert {"observation_spec", "model_config", "package_version", "command"} <= meta.keys()
    assert (tmp_path / "run" / "config.json").exists()


@pytest.mark.slow
def test_kill_and_resume_equals_an_uninterrupted_run(tmp_path):
    full = _train(tmp_path / "full", updates=6, every=4 * 32 * 2)
    _train(tmp_path / "cut", updates=6, until=3, every=4 * 32 * 2)  # "killed" after update 3
    resumed = _train(tmp_path / "cut", updates=6, resume=True, every=4 * 32 * 2)
    assert resumed.global_step == full.global_step
    for (k, a), (_, b) in zip(full.policy.state_dict().items(), resumed.policy.state_dict().items()):
        assert torch.equal(a, b), k
    assert weights_checksum(full.policy) == weights_checksum(resumed.policy)


@pytest.mark.slow
def test_bad_checkpoints_give_one_line_errors(tmp_path, run_cli):
    _train(tmp_path / "run", updates=1)
    good = tmp_path / "run" / "model.safetensors"
    env_full = get_task("objectnav").env("val")
    truncated = tmp_path / "truncated.safetensors"
    truncated.write_bytes(good.read_bytes()[:200])
    junk = tmp_path / "junk.safetensors"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="task"):
        load_agent(good, get_task("objectnav"), env_full)
    for path in (truncated, junk, tmp_path / "missing.safetensors"):
        with pytest.raises(CheckpointError):
            load_agent(path, get_task(TINY), get_task(TINY).env("val"))
    before = truncated.read_bytes()
    for path, word in ((truncated, "truncated"), (junk, "junk"), (good, "task")):
        code, _, err = run_cli("evaluate", "--helper", "none", "--agent", str(path), "--episodes", "2")
        lines = err.strip().splitlines()
        assert code == 2 and len(lines) == 1 and lines[0].startswith("error:"), err
        assert word in lines[0]
    assert truncated.read_bytes() == before  # never a lost or modified file


@pytest.mark.slow
def test_ppo_learns_the_tiny_task():
    """Recurrent PPO trains the built-in agent on a one-room ObjectNav (32 updates of 16 x 64 steps,
    well under a CPU minute): val success (300 episodes) rises far above the untrained agent's.

    Measured with this config (32,768 steps, reward_scale 0.1), seeds 0..19 -> trained success:
    0.920 0.977 0.980 0.997 0.973 0.953 0.983 0.867 0.987 0.987 0.983 0.990 0.990 0.970 0.967 0.990
    0.913 0.983 0.980 0.977 (min 0.867, seed 7); untrained 0.120..0.130 for every seed. The bars
    (trained > 0.6, and > untrained + 0.45) are far below every seed.

    reward_scale 0.1 (AGENT_PPO has 1.0): with the unscaled +10 success reward the value loss
    dominates the clipped gradient and some seeds never start to learn. With AGENT_PPO as it is,
    110,000 steps, seeds 0 3 4 5 6 7 gave 0.833 0.117 0.173 0.663 0.997 0.987 (untrained ~0.12;
    the issue reports 0.65 / 1.0 for seeds 1 / 2), so no bar held across seeds; with reward_scale 0.1
    seeds 3 and 4 reached 0.88 / 0.86 after 20k steps."""
    cfg = replace(AGENT_DEFAULTS, total_steps=32 * 16 * 64, checkpoint_every=0, seed=0, reward_scale=0.1)
    trainer = agent_trainer(get_task(TINY), None, AgentRun(task=TINY, ppo=cfg))
    untrained = freeze(copy.deepcopy(trainer.policy))  # a copy draws no random numbers
    trainer.train(progress=False)
    trainer.close()
    episodes = select_episodes(get_task(TINY), "val")
    before = evaluate_helper(problem(HelpSetup(task=TINY), untrained), NoHelp(), episodes, "val", seed=0)
    after = evaluate_helper(problem(HelpSetup(task=TINY), freeze(trainer.policy)), NoHelp(), episodes, "val", seed=0)
    assert before["success"] < 0.3, before  # the untrained agent: chance level
    assert after["success"] > 0.6 and after["success"] > before["success"] + 0.45, (before, after)
