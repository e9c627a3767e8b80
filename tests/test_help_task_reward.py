"""The optional dense task term of the Ask4Help reward (``AskRewardConfig.task_reward_weight``) and
the paper's RoomR recipe (``AskRewardConfig.roomr``) and task-level reward defaults (``Task.ask_rewards``)."""

from __future__ import annotations

import json
import shutil
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
import torch
from safetensors.torch import load_file

from ask4help.config import AskRewardConfig, HelpLoopConfig, graded_fail_costs
from ask4help.errors import Ask4HelpError
from ask4help.help.loop import HelpVectorEnv
from ask4help.help.per_env_engine import PerEnvEngine
from ask4help.help.rewards import ask_rewards, mean_episode_return
from ask4help.tasks import get_task

TINY = "rearrangement-tiny"


def _constructed():
    reward_config = np.array([0, 1, 2, 1])
    expert_acted = np.array([True, True, False, False])
    first = np.array([True, False, False, False])
    failed = np.array([False, False, True, False])
    succeeded = np.array([False, False, False, True])
    task_reward = np.array([0.25, -1.5, 0.0, 3.0])
    return reward_config, expert_acted, first, failed, succeeded, task_reward


@pytest.mark.parametrize("scale", [True, False])
def test_dense_term_is_added_exactly_on_constructed_values(scale):
    cfg = AskRewardConfig(
        fail_costs=(2.0, 4.0, 8.0),
        r_init_ask=-0.5,
        r_step_ask=-0.02,
        r_success=0.5,
        task_reward_weight=0.75,
        scale_by_fail_cost=scale,
    )
    rc, acted, first, failed, succeeded, task = _constructed()
    got = ask_rewards(cfg, rc, acted, first, failed, succeeded, task)
    c = np.array([2.0, 4.0, 8.0])[rc]
    s = 1.0 / c if scale else 1.0
    want = s * (np.array([-0.5 - 0.02, -0.02, -8.0, 0.5]) + 0.75 * task)
    np.testing.assert_array_equal(got, want)
    # by hand, env 0: (-0.5 - 0.02 + 0.75 * 0.25) / 2 when scaled
    assert got[0] == pytest.approx((-0.52 + 0.1875) / (2.0 if scale else 1.0))
    with pytest.raises(ValueError, match="task env's reward"):
        ask_rewards(cfg, rc, acted, first, failed, succeeded)


def test_weight_zero_changes_nothing_bit_for_bit():
    rc, acted, first, failed, succeeded, task = _constructed()
    for cfg in (AskRewardConfig(), AskRewardConfig.paper(), AskRewardConfig.single()):
        fc = np.asarray(cfg.fail_costs, dtype=np.float64)[rc % len(cfg.fail_costs)]
        s = 1.0 / fc if cfg.scale_by_fail_cost else 1.0
        old = s * (
            np.where(failed, -fc, 0.0)
            + np.where(first, cfg.r_init_ask, 0.0)
            + np.where(acted, cfg.r_step_ask, 0.0)
            + np.where(succeeded, cfg.r_success, 0.0)
        )
        idx = rc % len(cfg.fail_costs)
        for t in (None, task, np.full(4, np.nan)):  # the task reward is not even read
            got = ask_rewards(cfg, idx, acted, first, failed, succeeded, t)
            assert got.tobytes() == old.tobytes()
    m = {"success": 0.5, "asked_at_all": 1.0, "expert_actions": 3.0}  # no task_return needed
    assert mean_episode_return(AskRewardConfig(), 3, m) == mean_episode_return(
        AskRewardConfig(), 3, {**m, "task_return": 9.0}
    )


class _Record(gym.Wrapper):
    """Records the task env's own reward of every step."""

    def __init__(self, env):
        super().__init__(env)
        self.rewards: list[float] = []

    def step(self, action):
        o, r, term, trunc, info = self.env.step(action)
        self.rewards.append(float(r))
        return o, r, term, trunc, info


def _loop(rewards: AskRewardConfig, n: int = 2):
    task = get_task(TINY)
    envs = [_Record(task.env("train-ask")) for _ in range(n)]
    torch.manual_seed(0)
    agent = task.new_agent(envs[0])
    return HelpVectorEnv(
        PerEnvEngine(envs, task.make_expert(), metric_keys=task.metric_keys), agent, rewards, HelpLoopConfig()
    ), envs


def test_dense_term_through_the_help_loop_is_weight_times_the_envs_reward():
    """Two loops in lockstep (same seed, same help decisions): one without the task term, one with
    weight 0.5; their step rewards differ by exactly 0.5 x the env's step reward / fail cost, and a
    finished episode's ``task_return`` is the sum of the env's rewards."""
    base_cfg = AskRewardConfig(r_init_ask=-0.5, r_step_ask=-0.02)
    dense_cfg = replace(base_cfg, task_reward_weight=0.5)
    base, _ = _loop(base_cfg)
    dense, envs = _loop(dense_cfg)
    ob, _ = base.reset(seed=4)
    od, _ = dense.reset(seed=4)
    rng = np.random.default_rng(0)
    costs = np.asarray(graded_fail_costs())
    nonzero, finished, start = 0, 0, [0, 0]
    for _ in range(150):
        assert np.array_equal(ob["reward_config"], od["reward_config"])
        config = od["reward_config"].copy()
        ask = (rng.random(2) < 0.7).astype(np.int64)
        ob, rb, db, _, ib = base.step(ask)
        od, rd, dd, _, idn = dense.step(ask)
        assert np.array_equal(db, dd)
        task_r = np.array([e.rewards[-1] for e in envs])
        nonzero += int(np.count_nonzero(task_r))
        np.testing.assert_allclose(rd - rb, 0.5 * task_r / costs[config], rtol=0, atol=1e-12)
        assert "task_return" not in (ib.get("episode_metrics") or {})  # recorded only with a task term
        for i in np.flatnonzero(dd):
            finished += 1
            assert idn["episode_metrics"]["task_return"][i] == pytest.approx(
                sum(envs[i].rewards[start[i] :]), abs=1e-12
            )
            start[i] = len(envs[i].rewards)
    assert nonzero > 5 and finished >= 2


def test_roomr_recipe_and_task_level_defaults():
    cfg = AskRewardConfig.roomr()
    assert (cfg.r_init_ask, cfg.r_step_ask, cfg.task_reward_weight) == (-0.5, -0.02, 1.0)
    assert cfg.fail_costs == graded_fail_costs() and cfg.scale_by_fail_cost and cfg.r_success == 0.0
    # objectnav ships the per-step recipe; the others the graded one, without a task term (the RoomR
    # recipe made rearrangement's policy over-ask; README, "Rearrangement")
    for name in ("objectnav-tiny", "rearrangement", TINY):
        assert get_task(name).ask_rewards is None and get_task(name).default_ask_rewards() == AskRewardConfig()
    per_step = get_task("objectnav").default_ask_rewards()
    assert per_step == AskRewardConfig.per_step() and per_step.fail_costs == graded_fail_costs()
    assert (per_step.r_init_ask, per_step.r_step_ask, per_step.scale_by_fail_cost) == (0.0, -0.1, True)
    from ask4help.checkpoint import read_checkpoint_meta
    from ask4help.help.train import setup_from_meta
    from ask4help.shipped import shipped_checkpoint

    # the shipped default policy was trained with it, by the default command
    assert (
        setup_from_meta(read_checkpoint_meta(shipped_checkpoint("ask4help_objectnav.safetensors"))).rewards == per_step
    )
    # a task's own recipe (Task.ask_rewards) is the default of `ask4help train --task`
    from ask4help.help.rewards import reward_recipe as _rewards

    own = replace(get_task(TINY), ask_rewards=lambda: AskRewardConfig.roomr(r_step_ask=-0.05))
    assert _rewards(None, None, own) == AskRewardConfig.roomr(r_step_ask=-0.05)
    assert _rewards(None, False, own).scale_by_fail_cost is False
    assert _rewards("graded", None, own) == AskRewardConfig()  # an explicit --reward-configs replaces it
    bad = replace(get_task(TINY), ask_rewards=lambda: {"r_init_ask": -1})
    with pytest.raises(Ask4HelpError, match="not an ask4help.config.AskRewardConfig"):
        bad.default_ask_rewards()


@pytest.mark.slow
def test_train_cli_records_the_roomr_recipe_and_resume_and_evaluate_use_it(tmp_path, run_cli, agent_checkpoint):
    from ask4help.checkpoint import read_checkpoint_meta
    from ask4help.help.train import setup_from_meta

    agent_file = agent_checkpoint(TINY)
    out = tmp_path / "roomr"
    code, stdout, stderr = run_cli(
        "train",
        "--task",
        TINY,
        "--agent",
        str(agent_file),
        "--out",
        str(out),
        "--steps",
        "512",
        "--envs",
        "4",
        "--checkpoint-every",
        "256",
        "--reward-configs",
        "roomr",
        "--no-progress",
    )
    assert code == 0, stderr
    setup = setup_from_meta(read_checkpoint_meta(out / "model.safetensors"))
    assert setup.rewards == AskRewardConfig.roomr()
    assert (
        json.loads((out / "config.json").read_text())["run"]["model_config"]["help_setup"]["rewards"][
            "task_reward_weight"
        ]
        == 1.0
    )
    # without --reward-configs: the task's default, graded without a task term
    code, _, stderr = run_cli(
        "train",
        "--task",
        TINY,
        "--agent",
        str(agent_file),
        "--out",
        str(tmp_path / "graded"),
        "--steps",
        "256",
        "--envs",
        "4",
        "--no-progress",
    )
    assert code == 0, stderr
    assert (
        setup_from_meta(read_checkpoint_meta(tmp_path / "graded" / "model.safetensors")).rewards == AskRewardConfig()
    )
    # resume (the run killed after its checkpoint at 256) continues with the recorded recipe, exactly
    cut = tmp_path / "cut"
    shutil.copytree(out, cut)
    shutil.rmtree(cut / "checkpoints" / "step_000000000512")
    (cut / "model.safetensors").unlink()
    code, stdout, stderr = run_cli("train", "--resume", str(cut), "--no-progress")
    assert code == 0, stderr
    assert json.loads(stdout.strip().splitlines()[-1])["global_step"] == 512
    assert setup_from_meta(read_checkpoint_meta(cut / "model.safetensors")).rewards == AskRewardConfig.roomr()
    full, resumed = load_file(out / "model.safetensors"), load_file(cut / "model.safetensors")
    assert full.keys() == resumed.keys() and all(torch.equal(full[k], resumed[k]) for k in full)
    # evaluate takes the policy's setup from its checkpoint
    code, stdout, stderr = run_cli(
        "evaluate",
        "--task",
        TINY,
        "--helper",
        "ask4help",
        "--agent",
        str(agent_file),
        "--policy",
        str(out / "model.safetensors"),
        "--reward-config",
        "9",
        "--episodes",
        "3",
        "--json",
    )
    assert code == 0, stderr
    result = json.loads(stdout)
    assert result["episodes"] == 3 and "fixed_strict" in result
    assert "task_return" in result  # recorded with a dense task term: calibrate's exact returns use it
    code, _, stderr = run_cli(
        "calibrate",
        "--task",
        TINY,
        "--agent",
        str(agent_file),
        "--policy",
        str(out / "model.safetensors"),
        "--episodes",
        "2",
    )
    assert code == 0, stderr
    rows = json.loads((out / "model.calibration.json").read_text())["configs"]
    assert len(rows) == 30 and all(np.isfinite(r["return"]) for r in rows)
