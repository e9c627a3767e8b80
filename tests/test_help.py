"""The help loop, the Ask4Help rewards and policy, and learning to ask (both ways)."""

import numpy as np
import pytest
import torch

from ask4help.agents.base import AgentStep, FrozenAgent, freeze, weights_checksum
from ask4help.config import AskRewardConfig, HelpLoopConfig, graded_fail_costs
from ask4help.errors import Ask4HelpError
from ask4help.experts import ShortestPathExpert
from ask4help.help.loop import HelpVectorEnv
from ask4help.help.per_env_engine import PerEnvEngine
from ask4help.help.policy import Ask4HelpPolicy
from ask4help.help.rewards import ask_rewards
from ask4help.help.terms import AGENT, EXPERT, HELP_METRICS
from ask4help.help.train import HelpSetup, TrainedFrom, help_policy_trainer
from ask4help.rl.ppo import PPOConfig
from ask4help.tasks import get_task
from ask4help.tasks.objectnav import build_agent

from toy_envs import problem

TINY = "objectnav-tiny"
END = 3


class AlwaysEnd(FrozenAgent):
    """A frozen agent that never succeeds: it calls End at once (and has a trivial GRU belief)."""

    num_actions, belief_size = 4, 8

    def __init__(self):
        super().__init__()
        self.w = torch.nn.Parameter(torch.zeros(1))

    def initial_state(self, batch_size):
        return torch.zeros(1, batch_size, self.belief_size)

    def step(self, obs, state, episode_start):
        b = obs["target"].shape[0]
        logits = torch.full((b, 4), -20.0)
        logits[:, END] = 20.0
        state = state * (~episode_start).float().view(1, -1, 1) + 1.0
        return AgentStep(logits=logits, state=state, beliefs=state[-1])


class CountingExpert(ShortestPathExpert):
    def __init__(self):
        self.calls = 0

    def act(self, env):
        self.calls += 1
        return super().act(env)


def _loop(agent=None, n=2, rewards=AskRewardConfig.single(10.0), loop=HelpLoopConfig(), expert=None, **kw):
    envs = [get_task(TINY).env("train-ask") for _ in range(n)]
    agent = agent or AlwaysEnd()
    return HelpVectorEnv(PerEnvEngine(envs, expert or ShortestPathExpert()), agent, rewards, loop, **kw)


def test_reward_terms():
    cfg = AskRewardConfig.paper()
    r = ask_rewards(
        cfg,
        reward_config=np.array([0, 4, 29, 2]),
        expert_acted=np.array([True, True, False, False]),
        first_expert_step=np.array([True, False, False, False]),
        failed=np.array([False, True, True, False]),
        succeeded=np.array([False, False, False, True]),
    )
    assert r.tolist() == pytest.approx([-1.01, -5.01, -30.0, 0.0])
    scaled = ask_rewards(
        AskRewardConfig.paper(scale_by_fail_cost=True),
        reward_config=np.array([0, 4, 29, 2]),
        expert_acted=np.array([True, True, False, False]),
        first_expert_step=np.array([True, False, False, False]),
        failed=np.array([False, True, True, False]),
        succeeded=np.array([False, False, False, True]),
    )
    assert scaled.tolist() == pytest.approx([-1.01, -5.01 / 5, -1.0, 0.0])  # divided by 1, 5, 30, 3


def _episode(h, asks):
    """Step one env through ``asks`` (AGENT/EXPERT per step) until the episode ends: the rewards,
    the done flags and the final step's info."""
    rewards, dones = [], []
    for ask in asks:
        _, r, done, _, info = h.step(np.array([ask]))
        rewards.append(float(r[0]))
        dones.append(bool(done[0]))
        if done[0]:
            break
    return rewards, dones, info


def test_rewards_on_a_constructed_episode():
    """Episode seed 0 starts 3 moves from a success pose (asserted, so the constructed path is the one
    taken). expert, expert, agent (End two moves short, fails): -1.01, -0.01, then r_fail = -10.
    The same start with the expert at every step: 3 moves and its End succeed: -1.01, -0.01, -0.01,
    -0.01 (r_success = 0)."""
    h = _loop(n=1)
    h.reset(seed=0)
    assert h.envs[0].unwrapped.distance_to_target == 3
    rewards, dones, info = _episode(h, (EXPERT, EXPERT, AGENT))
    assert dones == [False, False, True]
    assert rewards == pytest.approx([-1.01, -0.01, -10.0])
    m = info["episode_metrics"]
    assert m["expert_actions"][0] == 2 and m["expert_proportion"][0] == pytest.approx(2 / 3)
    assert m["success"][0] == 0.0 and m["dist_to_target"][0] == 1.0 and m["episode_length"][0] == 3.0

    h.reset(seed=0)
    assert h.envs[0].unwrapped.distance_to_target == 3
    rewards, dones, info = _episode(h, [EXPERT] * 10)
    assert dones == [False, False, False, True]
    assert rewards == pytest.approx([-1.01, -0.01, -0.01, -0.01])
    m = info["episode_metrics"]
    assert m["success"][0] == 1.0 and m["spl"][0] == 1.0
    assert m["expert_actions"][0] == 4 and m["expert_proportion"][0] == 1.0


def test_bookkeeping_who_acted_prev_ask_reset_and_fixed_reward_config():
    expert = CountingExpert()
    h = _loop(n=3, rewards=AskRewardConfig(), expert=expert)
    obs, _ = h.reset(seed=1)
    assert (obs["prev_ask"] == 0).all() and (obs["expert_acted"] == 0).all()
    rng = np.random.default_rng(0)
    configs = obs["reward_config"].copy()
    asked = 0
    seen_configs = set()
    for _ in range(200):
        ask = rng.integers(2, size=3)
        asked += int(ask.sum())
        before = [list(w) for w in h.who]
        obs, _, done, _, info = h.step(ask)
        for i in range(3):
            if done[i]:
                assert obs["prev_ask"][i] == 0 and obs["expert_acted"][i] == 0  # reset at episode start
                who = before[i] + [bool(ask[i])]
                assert info["episode_metrics"]["expert_actions"][i] == sum(who)
                assert info["episode_metrics"]["reward_config"][i] == configs[i]
                seen_configs.add(int(configs[i]))
                configs[i] = obs["reward_config"][i]
            else:
                assert obs["prev_ask"][i] == ask[i] and obs["expert_acted"][i] == ask[i]
                assert obs["reward_config"][i] == configs[i]  # fixed within the episode
                assert h.who[i] == before[i] + [bool(ask[i])]
    assert expert.calls == asked  # the expert is queried exactly on the steps where it acts
    assert len(seen_configs) > 10  # configurations are drawn per episode


def test_budget_caps_expert_steps():
    h = _loop(n=2, loop=HelpLoopConfig(budget=2), agent=freeze(build_agent(get_task(TINY).env("val"))))
    h.reset(seed=0)
    for _ in range(100):
        _, _, done, _, info = h.step(np.ones(2, dtype=int))
        if info:
            m = info["episode_metrics"]
            assert (m["expert_actions"][m["_expert_actions"]] <= 2).all()
        assert all(sum(w) <= 2 for w in h.who)


def test_help_metrics_from_a_record():
    """An episode cut by the step limit after the asks agent, expert, expert, agent, expert, agent:
    its help metrics and who-acted record; the next one, never asked, reports no help."""

    class TurnRight(ShortestPathExpert):
        def act(self, env):
            return 1

    h = _loop(agent=Spinner(), n=1, loop=HelpLoopConfig(step_limit=6), expert=TurnRight())
    h.reset(seed=0)
    for ask in (AGENT, EXPERT, EXPERT, AGENT, EXPERT, AGENT):
        _, _, done, _, info = h.step(np.array([ask]))
    assert done[0] and h.finished_who == {0: [False, True, True, False, True, False]}
    m = {k: float(v[0]) for k, v in info["episode_metrics"].items() if not k.startswith("_")}
    assert {k: m[k] for k in HELP_METRICS[4:]} == {
        "expert_proportion": 0.5,
        "expert_actions": 3.0,
        "asked_at_all": 1.0,
        "longest_expert_span": 2.0,
        "help_requests": 2.0,
    }
    assert m["success"] == 0.0 and m["episode_length"] == 6.0 and m["handback_success"] == 0.0
    for _ in range(6):
        _, _, done, _, info = h.step(np.array([AGENT]))
    assert done[0] and info["episode_metrics"]["asked_at_all"][0] == 0.0


def test_policy_sizes_come_from_config_and_space():
    h = _loop(n=1, rewards=AskRewardConfig())
    policy = Ask4HelpPolicy(h.single_observation_space)
    assert policy.progress_keys == ("elapsed",)  # no budget: no budget_left input
    assert policy.uses_agent_action and policy.agent_action_embed.num_embeddings == 4
    assert policy.input_size == 8 + 6 + 6 + 12 + 8 + 16
    assert policy.mlp[0].out_features == policy.input_size // 2
    assert policy.mlp[2].out_features == policy.input_size // 4
    assert policy.reward_embed.num_embeddings == 30 and policy.gru.hidden_size == 128


def _learn(fail_cost: float, steps=6_000):
    agent = AlwaysEnd()
    before = weights_checksum(agent)
    setup = HelpSetup(task=TINY, rewards=AskRewardConfig.single(fail_cost))
    cfg = PPOConfig(
        total_steps=steps, num_envs=8, num_steps=32, lr=1e-3, num_minibatches=2, checkpoint_every=0, seed=0
    )
    trainer = help_policy_trainer(problem(setup, agent), cfg, None)
    stats = trainer.train(progress=False)
    trainer.close()
    assert weights_checksum(agent) == before  # the frozen agent never changes
    assert not any(p is agent.w for p in trainer.params)
    return stats


@pytest.mark.slow
def test_learns_to_ask_when_failure_is_expensive():
    """The agent always fails; r_fail = -10 is far worse than asking (-1 - 0.01 per step). Over the
    last 100 training episodes, measured with seeds 0..9 (PPOConfig.seed): at 6,000 steps expert
    proportion 0.99 1.0 1.0 0.985 0.98 1.0 0.99 1.0 1.0 0.99 and success 0.99 1.0 1.0 0.98 0.98 1.0
    0.99 1.0 1.0 0.99 (min 0.98 for both); at 12,000 steps (the old budget) min 0.995 / 0.99. The bars
    (0.8, 0.8) are far below every seed."""
    stats = _learn(fail_cost=10.0)
    assert stats["episode/expert_proportion"] > 0.8 and stats["episode/success"] > 0.8, stats


@pytest.mark.slow
def test_learns_not_to_ask_when_failure_is_almost_free():
    """r_fail = -0.05 is far cheaper than one request (-1.01). Measured (last 100 training episodes,
    seeds 0..9): expert proportion and asked-at-all exactly 0.0 for every seed, at 6,000 steps and at
    12,000. The bars (0.1, 0.2) are far above every seed."""
    stats = _learn(fail_cost=0.05)
    assert stats["episode/expert_proportion"] < 0.1 and stats["episode/asked_at_all"] < 0.2, stats


@pytest.mark.slow
def test_one_policy_serves_two_preferences():
    """Trained with two reward configurations (failure almost free / expensive), the same weights
    never ask at the first and always ask at the second (40 val episodes each).

    Measured (16,000 steps, seeds 0..9): expert proportion / success 0.0 / 0.0 at the cheap
    configuration and 1.0 / 1.0 at the costly one, for every seed. The bars (< 0.1, > 0.8, > 0.9) are
    far from every seed. (8,000 steps are too few: costly expert proportion 0.73 0.27 0.03 for seeds
    0 1 2.)"""
    from ask4help.evaluation.episodes import select_episodes
    from ask4help.evaluation.evaluate import evaluate_helper
    from ask4help.evaluation.helpers import Ask4HelpHelper

    agent = AlwaysEnd()
    setup = HelpSetup(task=TINY, rewards=AskRewardConfig(fail_costs=(0.05, 10.0)))
    cfg = PPOConfig(
        total_steps=16_000,
        num_envs=8,
        num_steps=32,
        lr=1e-3,
        num_minibatches=2,
        checkpoint_every=0,
        seed=0,
        clip_vloss=False,
    )
    trainer = help_policy_trainer(problem(setup, agent), cfg, None)
    trainer.train(progress=False)
    trainer.close()
    episodes = select_episodes(get_task(TINY), "val", limit=40)
    cheap = evaluate_helper(problem(setup, agent), Ask4HelpHelper(trainer.policy, 0), episodes, "val")
    costly = evaluate_helper(problem(setup, agent), Ask4HelpHelper(trainer.policy, 1), episodes, "val")
    assert cheap["expert_proportion"] < 0.1 and costly["expert_proportion"] > 0.8
    assert costly["success"] > 0.9 > cheap["success"]


class Spinner(AlwaysEnd):
    """Never ends an episode: always turns left; its belief is constant (it carries no time)."""

    def step(self, obs, state, episode_start):
        b = obs["target"].shape[0]
        logits = torch.full((b, 4), -20.0)
        logits[:, 0] = 20.0
        return AgentStep(logits=logits, state=torch.zeros_like(state), beliefs=torch.zeros(b, self.belief_size))


def test_elapsed_and_budget_left_observations():
    """elapsed = steps taken / the env's max_steps; budget_left = expert steps left / budget, counting only
    steps the expert really executed."""

    class TurnRight(ShortestPathExpert):
        def act(self, env):
            return 1

    h = _loop(agent=Spinner(), n=1, loop=HelpLoopConfig(budget=2), expert=TurnRight())
    obs, _ = h.reset(seed=0)  # the horizon is read after the first reset (an env may set it there)
    assert h.horizon == get_task(TINY).env("train-ask").unwrapped.max_steps == 30
    elapsed, left = [obs["elapsed"][0, 0]], [obs["budget_left"][0, 0]]
    for ask in (AGENT, EXPERT, AGENT, EXPERT, EXPERT, AGENT):
        obs, _, done, _, _ = h.step(np.array([ask]))
        assert not done[0]
        elapsed.append(obs["elapsed"][0, 0])
        left.append(obs["budget_left"][0, 0])
    assert obs["agent_action"].tolist() == [0]  # the spinner proposes "left" at every step
    np.testing.assert_allclose(elapsed, np.arange(7) / 30, atol=1e-6)
    np.testing.assert_allclose(left, [1, 1, 0.5, 0.5, 0, 0, 0])  # the third request was denied
    for _ in range(24):  # the spinner times out at 30 steps: the next episode starts at elapsed 0
        obs, _, done, _, _ = h.step(np.array([AGENT]))
    assert done[0] and obs["elapsed"][0, 0] == 0 and obs["budget_left"][0, 0] == 1


def test_progress_inputs_follow_the_loop_config():
    no_budget = _loop(n=1, rewards=AskRewardConfig())
    assert "elapsed" in no_budget.single_observation_space.spaces
    assert "budget_left" not in no_budget.single_observation_space.spaces
    obs, _ = no_budget.reset(seed=0)
    assert obs["agent_action"].tolist() == [END]  # AlwaysEnd proposes End; the policy may veto it
    official = _loop(n=1, loop=HelpLoopConfig(progress_obs=False, action_obs=False))
    assert not {"elapsed", "budget_left", "agent_action"} & set(official.single_observation_space.spaces)
    official_policy = Ask4HelpPolicy(official.single_observation_space)
    assert official_policy.progress_keys == () and not official_policy.uses_agent_action
    assert official_policy.input_size == 8 + 6 + 6 + 12
    assert _loop(n=1, loop=HelpLoopConfig(horizon=60)).horizon == 60
    # a policy trained without a budget reads no budget_left, even when evaluated under one
    policy = Ask4HelpPolicy(_loop(n=1).single_observation_space)
    budgeted = _loop(n=2, loop=HelpLoopConfig(budget=3))
    obs, _ = budgeted.reset(seed=0)
    tensors = {k: torch.as_tensor(v) for k, v in obs.items()}
    ask, p_expert, _ = policy.decide(tensors, policy.initial_state(2), torch.ones(2, dtype=torch.bool))
    assert ask.shape == (2,) and torch.all((p_expert > 0) & (p_expert < 1))


@pytest.mark.slow
def test_train_cli_input_flags_are_stored_in_the_checkpoint(tmp_path, run_cli, agent_checkpoint):
    """`ask4help train --no-time-inputs --no-action-input` trains (and records) the official inputs."""
    import json

    from ask4help.checkpoint import read_checkpoint_meta
    from ask4help.evaluation.sweep import describe_inputs
    from ask4help.help.train import setup_from_meta

    agent_file = agent_checkpoint(TINY)
    labels, setups = {}, {}
    for name, flags in (
        ("official", ("--no-time-inputs", "--no-action-input")),
        ("ours", ()),
        ("paper", ("--reward-configs", "paper", "--per-config-adv-norm")),
        ("steps", ("--r-init-ask", "0", "--r-step-ask", "-0.1")),
    ):
        out = tmp_path / name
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
            "--no-progress",
            *flags,
        )
        assert code == 0, stderr
        assert json.loads(stdout.strip().splitlines()[-1])["global_step"] == 512
        setups[name] = setup_from_meta(read_checkpoint_meta(out / "model.safetensors"))
        labels[name] = describe_inputs(setups[name])
    assert labels == {
        "official": "ask4help, official inputs",
        "ours": "ask4help + elapsed + proposed action",
        "paper": "ask4help + elapsed + proposed action, fail costs 1..30, unscaled",
        "steps": "ask4help + elapsed + proposed action, ask costs 0 + -0.1/step",
    }
    assert (setups["steps"].rewards.r_init_ask, setups["steps"].rewards.r_step_ask) == (0.0, -0.1)
    assert (setups["ours"].rewards.r_init_ask, setups["ours"].rewards.r_step_ask) == (-1.0, -0.01)
    assert setups["ours"].rewards.fail_costs == graded_fail_costs() and setups["ours"].rewards.scale_by_fail_cost
    assert setups["paper"].rewards.fail_costs == tuple(float(i + 1) for i in range(30))
    assert not setups["paper"].rewards.scale_by_fail_cost
    ppo = {name: json.loads((tmp_path / name / "config.json").read_text())["ppo"] for name in setups}
    assert ppo["paper"]["adv_norm_key"] == "reward_config" and ppo["ours"]["adv_norm_key"] is None
    # a resumed run takes its setup from its config.json; a flag that says otherwise is refused in one line
    common = ("train", "--resume", str(tmp_path / "paper"), "--no-progress")
    for flags, word in (
        (
            ("--reward-configs", "graded"),
            "--reward-configs graded (the run's setup.rewards.fail_costs: 30 values 1..30)",
        ),
        (("--scale-by-fail-cost",), "--scale-by-fail-cost True (the run's setup.rewards.scale_by_fail_cost: False)"),
        (("--no-time-inputs",), "--time-inputs False (the run's setup.loop.progress_obs: True)"),
        (("--r-step-ask", "-0.1"), "--r-step-ask -0.1 (the run's setup.rewards.r_step_ask: -0.01)"),
        (
            ("--reward-configs", "paper", "--r-init-ask", "0"),
            "--r-init-ask 0.0 (the run's setup.rewards.r_init_ask: -1.0)",
        ),
        (("--no-per-config-adv-norm",), "--per-config-adv-norm False (the run's ppo.adv_norm_key: reward_config)"),
        (("--task", "objectnav"), "--task objectnav (the run's task: objectnav-tiny)"),
    ):
        code, _, stderr = run_cli(*common, *flags)
        assert code == 2 and len(stderr.strip().splitlines()) == 1 and word in stderr, (flags, stderr)
    # per-step and graded share their fail costs: the ask costs a recipe names are checked too
    code, _, stderr = run_cli(
        "train", "--resume", str(tmp_path / "ours"), "--no-progress", "--reward-configs", "per-step"
    )
    assert code == 2 and len(stderr.strip().splitlines()) == 1, stderr
    assert "--reward-configs per-step (r_init_ask 0, r_step_ask -0.1; the run's: -1, -0.01)" in stderr
    before = (tmp_path / "paper" / "model.safetensors").read_bytes()
    code, _, stderr = run_cli(*common, "--reward-configs", "paper", "--agent", str(agent_file))
    assert code == 0, stderr  # the run had finished: nothing to do, nothing changed
    assert (tmp_path / "paper" / "model.safetensors").read_bytes() == before


def test_graded_fail_costs():
    costs = graded_fail_costs()
    assert len(costs) == 30 and costs[0] == pytest.approx(1.02) and costs[-1] == pytest.approx(101.0)
    margins = np.array(costs) - 1.0
    assert np.allclose(margins[1:] / margins[:-1], margins[1] / margins[0], rtol=1e-3)  # log-spaced
    assert sum(c < 1.3 for c in costs) >= 8  # the cheap end, where the best helper changes, is covered
    with pytest.raises(Ask4HelpError, match="0 < lo < hi"):
        graded_fail_costs(lo=2.0, hi=1.0)


@pytest.mark.slow
def test_init_from_starts_from_another_policy_and_refuses_other_inputs(tmp_path):
    """Fine-tuning (``train --init-from``): the new trainer's policy starts with the checkpoint's
    weights even under other fail costs; a policy with other inputs is refused in one line."""
    from dataclasses import replace

    from ask4help.checkpoint import load_checkpoint
    from ask4help.errors import CheckpointError

    agent = AlwaysEnd()
    setup = HelpSetup(task=TINY, rewards=AskRewardConfig(fail_costs=(1.0, 5.0)))
    cfg = PPOConfig(total_steps=256, num_envs=4, num_steps=32, checkpoint_every=0, seed=0)
    trainer = help_policy_trainer(problem(setup, agent), cfg, tmp_path / "a")
    trainer.train(progress=False)
    trainer.close()
    source = tmp_path / "a" / "model.safetensors"
    state, _ = load_checkpoint(source)
    other = replace(setup, rewards=AskRewardConfig(fail_costs=(1.5, 3.0), scale_by_fail_cost=True))
    tuned = help_policy_trainer(problem(other, agent), replace(cfg, seed=1), None, files=TrainedFrom(init_from=source))
    assert all(torch.equal(tuned.policy.state_dict()[k], v) for k, v in state.items())
    fresh = help_policy_trainer(problem(other, agent), replace(cfg, seed=1), None)
    assert not all(torch.equal(fresh.policy.state_dict()[k], v) for k, v in state.items())
    for t in (tuned, fresh):
        t.close()
    with pytest.raises(CheckpointError, match="--init-from .*do not fit"):
        help_policy_trainer(
            problem(replace(setup, loop=HelpLoopConfig(progress_obs=False)), agent),
            cfg,
            None,
            files=TrainedFrom(init_from=source),
        )


@pytest.mark.slow
def test_init_from_a_shipped_policy_through_the_cli(tmp_path, run_cli):
    """A shipped file given to ``--init-from`` is recorded as ``shipped:NAME`` and loaded from there
    (it once failed with "not found": the recorded name was opened as a path)."""
    from ask4help.checkpoint import load_checkpoint, read_checkpoint_meta
    from ask4help.shipped import shipped_checkpoint

    source = shipped_checkpoint("ask4help_objectnav_paper_costs.safetensors")
    code, _, stderr = run_cli(
        "train",
        "--out",
        str(tmp_path / "ft"),
        "--init-from",
        str(source),
        "--steps",
        "256",
        "--envs",
        "4",
        "--no-progress",
    )
    assert code == 0, stderr
    meta = read_checkpoint_meta(tmp_path / "ft" / "model.safetensors")
    assert meta["extra"]["init_from"] == "shipped:ask4help_objectnav_paper_costs.safetensors"
    tuned, _ = load_checkpoint(tmp_path / "ft" / "model.safetensors")
    start, _ = load_checkpoint(source)
    assert tuned.keys() == start.keys()


@pytest.mark.parametrize(
    "args, message",
    [
        (("--out", "x", "--reward-configs", "linear"), "--reward-configs"),
        (("--resume", "x", "--init-from", "y.safetensors"), "--init-from starts a new run"),
    ],
)
def test_train_cli_bad_flags_are_one_line_errors(run_cli, args, message):
    code, _, stderr = run_cli("train", "--task", TINY, *args)
    assert code == 2 and message in stderr and len(stderr.strip().splitlines()) == 1, stderr
