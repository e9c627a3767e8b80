"""Recurrent PPO: masked GRU, autoreset boundaries, learning, seeding, exact resume, frozen params."""

from __future__ import annotations

import json
import sys
from pathlib import Path

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces
from torch import nn
from torch.distributions import Categorical

sys.path.insert(0, str(Path(__file__).parent))

from ask4help.checkpoint import load_checkpoint  # noqa: E402
from ask4help.errors import Ask4HelpError, CheckpointError  # noqa: E402
from ask4help.rl import default_episode_metrics, latest_checkpoint, masked_gru  # noqa: E402
from ask4help.rl.ppo import EnvHooks, PPOConfig, PPOTrainer  # noqa: E402
from ask4help.rl.ppo_loss import chunk_states, minibatch_loss  # noqa: E402
from ask4help.rl.torch_helpers import seed_everything  # noqa: E402

from toy_envs import (  # noqa: E402
    BanditEnv,
    BoundaryEnv,
    MemoryEnv,
    ScaledBanditEnv,
    TinyGRUPolicy,
    ValuePolicy,
    make_vec,
    policy_weights,
    problem,
    same_weights,
)

MODES = ["NextStep", "SameStep"]


@pytest.fixture(autouse=True)
def _one_thread():
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def _memory_trainer(seed=0, mode="NextStep", out_dir=None, **over):
    kw = dict(
        total_steps=25_000,
        num_envs=16,
        num_steps=16,
        lr=1e-3,
        num_minibatches=2,
        clip_coef=0.2,
        log_every=0,
        checkpoint_every=0,
        seed=seed,
    )
    kw.update(over)
    cfg = PPOConfig(**kw)
    seed_everything(seed)
    policy = TinyGRUPolicy({"cue": 4, "last": 2}, 3)
    envs = make_vec(lambda: MemoryEnv(num_cues=3, min_len=3, max_len=6), cfg.num_envs, mode)
    return PPOTrainer(policy, envs, cfg, out_dir=out_dir, run_metadata={"kind": "agent", "task": "toy-memory"})


# --------------------------------------------------------------------------- masked GRU
def _reference_gru(gru, x, h, starts):
    outs = []
    for t in range(x.shape[0]):
        h = h * (1 - starts[t].float()).view(1, -1, 1)
        o, h = gru(x[t : t + 1], h)
        outs.append(o)
    return torch.cat(outs), h


def _starts(pattern, T, B):
    starts = torch.zeros(T, B, dtype=torch.bool)
    if pattern == "first_only":
        starts[0, ::2] = True
    elif pattern == "random":
        starts = torch.rand(T, B) < 0.3
        starts[4, 0] = True  # at least one start after t=0, whatever the draw
    elif pattern == "all":
        starts[:] = True
    return starts


def test_every_real_policy_gru_takes_the_unrolled_path():
    """Every masked_gru user in the package (the built-in agent, the Ask4Help policy, the success
    predictor) and the toy policy here has a one-layer, unidirectional, biased GRU: its rollouts with
    episode starts go through _unrolled_gru, which the test below covers (num_layers=1)."""
    from ask4help.config import HelpLoopConfig
    from ask4help.help.policy import Ask4HelpPolicy
    from ask4help.help.success_predictor import SuccessPredictor
    from ask4help.help.train import HelpSetup, make_help_env
    from ask4help.tasks import get_task
    from ask4help.tasks.objectnav import build_agent

    agent = build_agent(get_task("objectnav-tiny").env("val"))
    help_env = make_help_env(problem(HelpSetup(task="objectnav-tiny", loop=HelpLoopConfig()), agent), "train-ask", 1)
    grus = {
        "agent": agent.gru,
        "help policy": Ask4HelpPolicy(help_env.single_observation_space).gru,
        "success predictor": SuccessPredictor(agent.belief_size).gru,
        "toy policy": TinyGRUPolicy({"cue": 4, "last": 2}, 3).gru,
    }
    help_env.close()
    for name, gru in grus.items():
        assert gru.num_layers == 1 and not gru.bidirectional and gru.bias and not gru.batch_first, name


@pytest.mark.parametrize("num_layers", [1, 2])
@pytest.mark.parametrize("pattern", ["none", "first_only", "random", "all"])
def test_masked_gru_equals_per_step_reference(pattern, num_layers, monkeypatch):
    """masked_gru's pure-torch path (ASK4HELP_GRU_KERNEL=python; the compiled kernel has its own
    tests in test_gru_kernel.py) equals a step-by-step reference (outputs, final state and
    gradients) on each of its three branches; a spy on _unrolled_gru and a count of the nn.GRU
    calls prove which branch ran."""
    import ask4help.rl.recurrent as recurrent
    from ask4help.rl import gru_kernel

    with gru_kernel.use("python"):
        _check_torch_paths(pattern, num_layers, monkeypatch, recurrent)


def _check_torch_paths(pattern, num_layers, monkeypatch, recurrent):
    torch.manual_seed(0)
    T, B, F, H = 9, 5, 4, 6
    gru = nn.GRU(F, H, num_layers=num_layers)
    x, h0 = torch.randn(T, B, F), torch.randn(num_layers, B, H)
    starts = _starts(pattern, T, B)
    unrolled_calls, gru_calls = [], []
    real_unrolled = recurrent._unrolled_gru

    def spy(*args):
        unrolled_calls.append(1)
        return real_unrolled(*args)

    monkeypatch.setattr(recurrent, "_unrolled_gru", spy)
    hook = gru.register_forward_hook(lambda *_: gru_calls.append(1))
    x_a, h_a = x.clone().requires_grad_(), h0.clone().requires_grad_()
    out, h = masked_gru(gru, x_a, h_a, starts)
    hook.remove()
    # the branch masked_gru must take (rl/recurrent.py): one nn.GRU call when no episode starts
    # after t=0; else the unrolled cell for a one-layer GRU (every real policy); else one nn.GRU
    # call per piece between start steps
    branch = "single_call" if pattern in ("none", "first_only") else "unrolled" if num_layers == 1 else "pieces"
    assert bool(starts[1:].any()) == (branch != "single_call")
    if branch == "single_call":
        assert not unrolled_calls and len(gru_calls) == 1
    elif branch == "unrolled":
        assert len(unrolled_calls) == 1 and not gru_calls  # the cell is unrolled, nn.GRU never called
    else:
        assert not unrolled_calls and len(gru_calls) == 1 + int(starts[1:].any(dim=1).sum())

    x_b, h_b = x.clone().requires_grad_(), h0.clone().requires_grad_()
    ref_out, ref_h = _reference_gru(gru, x_b, h_b, starts)
    torch.testing.assert_close(out, ref_out, rtol=0, atol=1e-6)
    torch.testing.assert_close(h, ref_h, rtol=0, atol=1e-6)
    # gradients (training backpropagates through this path): w.r.t. the input, the initial state
    # and every GRU weight
    w = torch.randn_like(out)
    params = list(gru.parameters())
    grads = torch.autograd.grad((out * w).sum() + h.sum(), [x_a, h_a, *params])
    ref_grads = torch.autograd.grad((ref_out * w).sum() + ref_h.sum(), [x_b, h_b, *params])
    for g, r in zip(grads, ref_grads):
        torch.testing.assert_close(g, r, rtol=1e-5, atol=1e-5)
    # T=1 acting path: always one nn.GRU call
    with torch.no_grad():
        o1, h1 = masked_gru(gru, x[:1], h0, starts[:1])
        r1, rh1 = _reference_gru(gru, x[:1], h0, starts[:1])
    torch.testing.assert_close(o1, r1, rtol=0, atol=1e-6)
    torch.testing.assert_close(h1, rh1, rtol=0, atol=1e-6)
    assert len(unrolled_calls) == (1 if branch == "unrolled" else 0)


# --------------------------------------------------------------------------- autoreset / GAE
def _ref_episode_adv(rewards, values, bootstrap, gamma, lam):
    """Advantages of one (piece of an) episode computed the textbook way."""
    adv, nxt = [], 0.0
    for k in reversed(range(len(rewards))):
        next_v = values[k + 1] if k + 1 < len(values) else bootstrap
        delta = rewards[k] + gamma * next_v - values[k]
        nxt = delta + gamma * lam * nxt
        adv.append(nxt)
    return adv[::-1]


def V(t):
    return 10.0 * t + 1.0


@pytest.mark.parametrize("mode", MODES)
def test_autoreset_boundaries_masking_and_gae(mode):
    g, lam = 0.9, 0.8
    cfg = PPOConfig(total_steps=20, num_envs=2, num_steps=10, gamma=g, gae_lambda=lam, log_every=0, checkpoint_every=0)
    tr = PPOTrainer(ValuePolicy(), make_vec(lambda: BoundaryEnv(3, ("term", "trunc")), 2, mode), cfg)
    buf = tr.collect_rollout()
    t_obs = buf.obs["t"][:, 0, 0].tolist()
    # episode 0 terminates, episode 1 is truncated (V(final obs t=3) = 31), episode 2 is cut off
    ep0 = _ref_episode_adv([1, 2, 3], [V(0), V(1), V(2)], 0.0, g, lam)
    ep1 = _ref_episode_adv([1, 2, 3], [V(0), V(1), V(2)], V(3), g, lam)
    if mode == "NextStep":
        # the step after each done only resets the env: it acts on the final obs (t=3), no reward
        assert t_obs == [0, 1, 2, 3, 0, 1, 2, 3, 0, 1]
        valid = [1, 1, 1, 0, 1, 1, 1, 0, 1, 1]
        starts = [1, 0, 0, 0, 1, 0, 0, 0, 1, 0]
        rewards = [1, 2, 3, 0, 1, 2, 3, 0, 1, 2]
        ep2 = _ref_episode_adv([1, 2], [V(0), V(1)], V(2), g, lam)  # next obs is t=2
    else:
        assert t_obs == [0, 1, 2, 0, 1, 2, 0, 1, 2, 0]
        valid = [1] * 10
        starts = [1, 0, 0, 1, 0, 0, 1, 0, 0, 1]
        rewards = [1, 2, 3, 1, 2, 3, 1, 2, 3, 1]
        ep2 = _ref_episode_adv([1, 2, 3], [V(0), V(1), V(2)], 0.0, g, lam)  # "term" again
        ep2 += _ref_episode_adv([1], [V(0)], V(1), g, lam)
        assert buf.final_values[5, 0].item() == V(3)  # from infos["final_obs"]
    for b in range(2):
        assert buf.valid[:, b].int().tolist() == valid
        assert buf.episode_start[:, b].int().tolist() == starts
        assert buf.rewards[:, b].tolist() == rewards
        adv = buf.advantages[:, b][buf.valid[:, b]]
        torch.testing.assert_close(adv, torch.tensor(ep0 + ep1 + ep2), rtol=1e-5, atol=1e-5)
        torch.testing.assert_close(buf.returns[:, b], buf.advantages[:, b] + buf.values[:, b])
    # termination vs truncation flags and the episode window
    assert buf.terminated[:, 0].nonzero().flatten().tolist() == ([2] if mode == "NextStep" else [2, 8])
    assert buf.truncated[:, 0].nonzero().flatten().tolist() == ([6] if mode == "NextStep" else [5])
    means = tr.state.window.means()
    assert means["return"] == 6.0 and means["length"] == 3.0
    assert tr.state.window.episodes == (4 if mode == "NextStep" else 6)
    assert "end/term" in means and "end/trunc" in means
    # the masked transitions have no effect on the loss: perturbing them changes nothing
    loss_a, _ = minibatch_loss(tr.policy, buf, torch.arange(2), tr.cfg, tr.collective.all_sum)
    buf.advantages[~buf.valid] = 1e6
    buf.returns[~buf.valid] = -1e6
    loss_b, _ = minibatch_loss(tr.policy, buf, torch.arange(2), tr.cfg, tr.collective.all_sum)
    assert torch.equal(loss_a, loss_b)
    tr.close()


@pytest.mark.parametrize("mode", MODES)
def test_chunked_replay_reproduces_the_rollout(mode):
    """``seq_len`` cuts each env's rollout into chunks replayed from the stored state: before any
    update the replay gives the rollout's own log-probs and values exactly (episodes cross the
    chunk boundaries here), and chunk ``c`` of env ``b`` is sequence ``c * B + b``."""
    tr = _memory_trainer(mode=mode, seq_len=4)
    buf = tr.collect_rollout()
    ch = buf.chunked(4)
    T, B = buf.valid.shape
    assert ch.valid.shape == (4, (T // 4) * B) and ch.initial_state.shape == (1, (T // 4) * B, 32)
    torch.testing.assert_close(ch.obs["cue"][:, 2 * B + 5], buf.obs["cue"][8:12, 5])
    torch.testing.assert_close(ch.advantages[:, 3 * B + 1], buf.advantages[12:16, 1])
    torch.testing.assert_close(ch.initial_state[0, 0], buf.initial_state[0, 0])
    assert buf.episode_start[1:].any(), "no episode boundary inside the rollout"
    with torch.no_grad():
        for b_ in (buf, ch):
            logits, values, _ = tr.policy(b_.obs, b_.initial_state, b_.episode_start)
            logp = Categorical(logits=logits).log_prob(b_.actions)
            m = b_.valid
            torch.testing.assert_close(logp[m], b_.logprobs[m], rtol=1e-5, atol=1e-5)
            torch.testing.assert_close(values[m], b_.values[m], rtol=1e-5, atol=1e-5)
    # the chunks' states recomputed with the weights of the rollout are the stored ones
    torch.testing.assert_close(chunk_states(tr.policy, buf, 4), ch.initial_state, rtol=1e-5, atol=1e-5)
    tr.ppo_update(buf)  # the update runs on the chunks
    moved = chunk_states(tr.policy, buf, 4)  # after an update the weights moved: so did the states
    assert not torch.allclose(moved[:, B:], ch.initial_state[:, B:], atol=1e-4)
    torch.testing.assert_close(moved[:, :B], ch.initial_state[:, :B])  # chunk 0: the rollout's start
    tr.close()


def test_seq_len_must_divide_the_rollout():
    with pytest.raises(Ask4HelpError, match="seq_len .5. must divide num_steps .16."):
        PPOConfig(num_envs=2, num_steps=16, seq_len=5, total_steps=64).validate()


def test_autoreset_disabled_is_refused():
    cfg = PPOConfig(total_steps=8, num_envs=2, num_steps=4)
    with pytest.raises(Ask4HelpError, match="DISABLED"):
        PPOTrainer(ValuePolicy(), make_vec(lambda: BoundaryEnv(), 2, "Disabled"), cfg)


def test_default_episode_metrics_groups_and_masks():
    infos = {
        "episode_metrics": {
            "success": np.array([1.0, 0.0, 0.0]),
            "_success": np.array([True, False, True]),
            "expert": {"config_3": np.array([0.0, 0.5, 0.0]), "_config_3": np.array([False, True, False])},
        },
        "_episode_metrics": np.array([True, True, True]),
        "final_info": {
            "episode": {
                "r": np.array([0.0, 0.0, 2.5]),
                "l": np.array([0, 0, 7]),
                "_r": np.array([False, False, True]),
                "_l": np.array([False, False, True]),
            },
            "_episode": np.array([False, False, True]),
        },
    }
    out = default_episode_metrics(infos)
    assert out == {0: {"success": 1.0}, 1: {"expert/config_3": 0.5}, 2: {"success": 0.0, "return": 2.5, "length": 7.0}}


# --------------------------------------------------------------------------- learning
@pytest.mark.slow
@pytest.mark.parametrize("mode", MODES)
def test_ppo_learns_memory_task(mode):
    """The cue is shown at t=0 only and asked for 2..5 steps later: a policy without memory succeeds
    in 1/3 of the episodes at best. Success over the last 100 training episodes, measured (25k steps,
    seeds 0..9): NextStep 0.99 0.92 0.99 0.99 0.99 0.98 1.0 0.99 1.0 1.0 (min 0.92, seed 1);
    SameStep 0.98 0.99 0.99 0.98 1.0 0.99 0.99 1.0 1.0 1.0 (min 0.98). The bar, 0.75, is far above
    the memoryless 1/3 and far below every measured seed."""
    tr = _memory_trainer(mode=mode)
    stats = tr.train(progress=False)
    assert stats["episode/success"] > 0.75, stats
    assert tr.global_step == tr.cfg.num_updates() * tr.cfg.batch_size()


@pytest.mark.slow
def test_ppo_learns_memory_task_with_chunked_replay():
    """The same memory task with the update replaying chunks of 8 of the 16 rollout steps
    (``seq_len``; the chunks' states refreshed before each later epoch, the default), so the cue
    and the question can fall in different chunks. Success over the last 100 training episodes,
    measured (25k steps, seeds 0..5): 0.98 0.84 0.99 0.99 0.99 0.98 (min 0.84); from the stored
    states without the refresh 0.97 0.90 0.99 0.99 0.99 0.98. The bar, 0.7, is far below every seed
    and far above the memoryless 1/3."""
    tr = _memory_trainer(mode="SameStep", seq_len=8)
    assert tr.cfg.refresh_chunk_states
    stats = tr.train(progress=False)
    assert stats["episode/success"] > 0.7, stats


@pytest.mark.slow
def test_ppo_learns_bandit():
    """A 3-armed contextual bandit (chance 1/3). Success over the last 100 training episodes, which
    still explore (entropy bonus), measured (4096 steps, seeds 0..9): 0.85 0.94 0.81 0.88 0.83 0.83
    0.96 0.85 0.90 0.83 (min 0.81). The bar, 0.6, is far below every seed and far above chance."""
    seed_everything(1)
    cfg = PPOConfig(total_steps=4096, num_envs=8, num_steps=16, lr=3e-3, log_every=0, checkpoint_every=0, seed=1)
    tr = PPOTrainer(
        TinyGRUPolicy({"cue": 4, "last": 2}, 3, hidden=16), make_vec(lambda: BanditEnv(3), 8, "SameStep"), cfg
    )
    stats = tr.train(progress=False)
    assert stats["episode/success"] > 0.6, stats


@pytest.mark.slow
def test_per_group_advantage_normalisation_learns_the_small_scale_group():
    """Group 0's rewards are 100x smaller than group 1's: with one normalisation for the batch its
    advantages nearly vanish and it learns far slower; normalised per group (PPOConfig.adv_norm_key)
    both groups learn in the same budget.

    How fast group 0 learns varies a lot between seeds, so the test compares medians over three
    seeds (0, 1, 2), each a pair of runs with the same seed. Measured per seed (12,288 steps,
    success over the last 400 training episodes; seeds 0..9), group 0 with per-group / batch
    normalisation: 0.86/0.29 0.89/0.58 0.89/0.57 0.70/0.33 0.91/0.59 0.77/0.50 0.85/0.51 0.96/0.42
    0.70/0.36 0.85/0.69, per-seed difference min 0.165 (seed 9), next 0.28; group 1 >= 0.97 in every
    run. Over every choice of three of these seeds the per-group median is >= 0.70 and the difference
    of the medians >= 0.26 (seeds 0 1 2: 0.89 - 0.565); the bars (0.6 and 0.15; group 1 > 0.85 in
    every run) are far inside. (Not longer runs: at 16,384 steps batch normalisation catches up and
    seed 9's difference is 0.04. Not small=0.001: per-group success of group 0 then falls to
    0.30..0.65, seeds 0..9.)"""
    success = {None: [], "group": []}
    for seed in (0, 1, 2):
        for key in (None, "group"):
            seed_everything(seed)
            cfg = PPOConfig(
                total_steps=12_288,
                num_envs=8,
                num_steps=32,
                lr=3e-3,
                log_every=0,
                checkpoint_every=0,
                seed=seed,
                episode_window=400,
                adv_norm_key=key,
            )
            tr = PPOTrainer(
                TinyGRUPolicy({"cue": 7, "group": 2}, 3, hidden=16),
                make_vec(lambda: ScaledBanditEnv(3, small=0.01), 8, "SameStep"),
                cfg,
            )
            stats = tr.train(progress=False)
            tr.close()
            assert stats["episode/success_group1"] > 0.85, (seed, key, stats)
            success[key].append(stats["episode/success_group0"])
    median = {key: float(np.median(v)) for key, v in success.items()}
    assert median["group"] > 0.6, success
    assert median["group"] - median[None] > 0.15, success


def test_group_normalized_statistics():
    from ask4help.rl.buffer import group_normalized

    x = torch.tensor([[1.0, 2.0, 3.0, 100.0], [5.0, 6.0, 200.0, 7.0]])
    groups = torch.tensor([[0, 0, 0, 1], [0, 0, 1, 2]])
    mask = torch.tensor([[True, True, True, True], [True, True, True, False]])
    out = group_normalized(x, groups, mask, min_count=2)
    g0 = out[groups == 0]
    assert abs(float(g0.mean())) < 1e-6 and abs(float(g0.std()) - 1) < 1e-5
    g1 = out[(groups == 1) & mask]
    assert torch.allclose(g1, torch.tensor([-0.70710677, 0.70710677]))
    assert out[1, 3] == 7.0  # masked out: unchanged
    # a group below min_count falls back to the statistics of all masked entries
    solo = group_normalized(x, torch.tensor([[0, 0, 0, 0], [0, 0, 0, 1]]), torch.ones(2, 4, dtype=torch.bool), 2)
    xs = x.flatten()
    assert torch.isclose(solo[1, 3], (7.0 - xs.mean()) / xs.std(), atol=1e-5)


def test_unknown_advantage_group_key_is_refused():
    cfg = PPOConfig(total_steps=64, num_envs=2, num_steps=32, log_every=0, checkpoint_every=0, adv_norm_key="nope")
    tr = PPOTrainer(
        TinyGRUPolicy({"cue": 4, "last": 2}, 3, hidden=8), make_vec(lambda: BanditEnv(3), 2, "SameStep"), cfg
    )
    with pytest.raises(Ask4HelpError, match="adv_norm_key 'nope'.*expected one of"):
        tr.train(progress=False)


# --------------------------------------------------------------------------- seeding
@pytest.mark.slow
def test_same_seed_same_weights():
    kw = dict(total_steps=3 * 4 * 8, num_envs=4, num_steps=8)
    a, b, c = (_memory_trainer(seed=s, **kw) for s in (3, 3, 4))
    wa, wb, wc = (t.train(progress=False) and policy_weights(t) for t in (a, b, c))
    assert same_weights(wa, wb)
    assert not same_weights(wa, wc)


# --------------------------------------------------------------------------- frozen params
@pytest.mark.slow
def test_only_given_params_are_optimised():
    seed_everything(0)
    policy = TinyGRUPolicy({"cue": 4, "last": 2}, 3)
    policy.critic.requires_grad_(False)  # frozen via requires_grad: excluded by default
    trainable = list(policy.gru.parameters()) + list(policy.actor.parameters())
    frozen = {
        "encoder": [p.clone() for p in policy.encoder.parameters()],
        "critic": [p.clone() for p in policy.critic.parameters()],
    }
    cfg = PPOConfig(total_steps=2 * 4 * 8, num_envs=4, num_steps=8, log_every=0, checkpoint_every=0)
    before = [p.clone() for p in trainable]
    tr = PPOTrainer(policy, make_vec(lambda: MemoryEnv(3, 3, 6), 4), cfg, params=trainable)
    opt_ids = {id(p) for g in tr.optimizer.param_groups for p in g["params"]}
    assert opt_ids == {id(p) for p in trainable}
    tr.train(progress=False)
    for name, ps in frozen.items():
        assert all(torch.equal(a, b) for a, b in zip(ps, getattr(policy, name).parameters())), name
    assert any(not torch.equal(a, b) for a, b in zip(before, trainable))

    default = PPOTrainer(TinyGRUPolicy({"cue": 4, "last": 2}, 3), make_vec(lambda: MemoryEnv(3, 3, 6), 4), cfg)
    default.policy.critic.requires_grad_(False)
    fresh = PPOTrainer(default.policy, make_vec(lambda: MemoryEnv(3, 3, 6), 4), cfg)
    crit = {id(p) for p in default.policy.critic.parameters()}
    assert not crit & {id(p) for g in fresh.optimizer.param_groups for p in g["params"]}


# --------------------------------------------------------------------------- checkpoints + resume
@pytest.mark.slow
@pytest.mark.parametrize("mode", MODES)
def test_kill_and_resume_equals_uninterrupted(tmp_path, mode):
    # random episode lengths 2..5 so episodes end at all points of the rollouts
    kw = dict(total_steps=6 * 4 * 6, num_envs=4, num_steps=6, checkpoint_every=2 * 4 * 6, num_minibatches=2)

    def make(seed, out):
        cfg = PPOConfig(**{**dict(lr=1e-3, log_every=0, seed=3), **kw})
        seed_everything(seed)
        pol = TinyGRUPolicy({"cue": 4, "last": 2}, 3)
        return PPOTrainer(
            pol,
            make_vec(lambda: MemoryEnv(3, 2, 5), 4, mode),
            cfg,
            out_dir=out,
            run_metadata={"kind": "agent", "task": "toy-memory"},
        )

    full = make(3, tmp_path / "full")
    full_stats = full.train(progress=False)

    killed = make(3, tmp_path / "killed")
    killed.train(progress=False, until_update=3)  # checkpoint at update 2, then "killed"
    ckpt = latest_checkpoint(tmp_path / "killed")
    assert ckpt is not None and ckpt.name == f"step_{2 * 4 * 6:012d}"
    if mode == "NextStep":  # the test covers a pending autoreset at the checkpoint boundary
        state, _ = load_checkpoint(ckpt / "trainer_state.safetensors")
        assert state["rollout/autoreset"].any()

    resumed = make(99, tmp_path / "killed")  # other init: weights must come from the checkpoint
    assert resumed.resume() == ckpt
    assert resumed.update == 2 and resumed.global_step == 2 * 4 * 6
    resumed_stats = resumed.train(progress=False)

    wf, wr = policy_weights(full), policy_weights(resumed)
    assert same_weights(wf, wr)
    of, orr = full.optimizer.state_dict()["state"], resumed.optimizer.state_dict()["state"]
    assert all(torch.equal(of[i][k], orr[i][k]) for i in of for k in of[i])
    assert full.state.window.state() == resumed.state.window.state()
    assert {k: v for k, v in full_stats.items() if k != "perf/fps"} == {
        k: v for k, v in resumed_stats.items() if k != "perf/fps"
    }

    # the run directory: config, tensorboard, final model checkpoint with our metadata
    cfg_json = json.loads((tmp_path / "full" / "config.json").read_text())
    assert cfg_json["ppo"]["num_steps"] == 6 and cfg_json["autoreset_mode"] == mode
    assert any((tmp_path / "full" / "tb").iterdir())
    sd, meta = load_checkpoint(tmp_path / "full" / "model.safetensors", expect_kind="agent", expect_task="toy-memory")
    assert meta["steps"] == 6 * 4 * 6 and "cue" in meta["observation_spec"]
    assert all(torch.equal(sd[k], wf[k]) for k in wf)
    full.close(), killed.close(), resumed.close()


@pytest.mark.slow
def test_resume_rejects_incompatible_config(tmp_path):
    tr = _memory_trainer(out_dir=tmp_path, total_steps=2 * 4 * 4, num_envs=4, num_steps=4)
    tr.train(progress=False)
    other = _memory_trainer(out_dir=tmp_path, total_steps=2 * 4 * 8, num_envs=4, num_steps=8)
    with pytest.raises(CheckpointError, match="num_steps"):
        other.resume()
    with pytest.raises(CheckpointError, match="no checkpoint"):
        other.resume(tmp_path / "nowhere")


class _MissionBandit(gym.Wrapper):
    """BanditEnv with a text mission in its observation (as MiniGrid has)."""

    def __init__(self):
        super().__init__(BanditEnv(3))
        self.observation_space = spaces.Dict({**self.env.observation_space.spaces, "mission": spaces.Text(40)})

    def reset(self, **kw):
        obs, info = self.env.reset(**kw)
        return {**obs, "mission": "pick the cued arm"}, info

    def step(self, a):
        obs, *rest = self.env.step(a)
        return ({**obs, "mission": "pick the cued arm"}, *rest)


@pytest.mark.slow
def test_text_observations_need_an_obs_to_tensor_and_survive_checkpoints(tmp_path):
    """A text key in the observation: the default conversion says so in one line; with the
    policy's own obs_to_tensor, training writes checkpoints and resumes (the text is kept in the
    checkpoint's JSON metadata, not as a tensor)."""
    cfg = PPOConfig(total_steps=256, num_envs=2, num_steps=32, log_every=0, checkpoint_every=64, seed=0)
    make = make_vec(_MissionBandit, 2, "SameStep")
    with pytest.raises(Ask4HelpError, match="'mission'.*obs_to_tensor"):
        PPOTrainer(TinyGRUPolicy({"cue": 4, "last": 2}, 3, hidden=8), make, cfg).train(progress=False)

    def numeric(obs, device):
        return {k: torch.as_tensor(np.asarray(v)) for k, v in obs.items() if k != "mission"}

    tr = PPOTrainer(
        TinyGRUPolicy({"cue": 4, "last": 2}, 3, hidden=8),
        make,
        cfg,
        out_dir=tmp_path,
        hooks=EnvHooks(obs_to_tensor=numeric),
    )
    tr.train(progress=False, until_update=2)
    tr.close()
    again = PPOTrainer(
        TinyGRUPolicy({"cue": 4, "last": 2}, 3, hidden=8),
        make,
        cfg,
        out_dir=tmp_path,
        hooks=EnvHooks(obs_to_tensor=numeric),
    )
    again.resume()
    assert again.global_step == 128 and list(again.state.rollout.next_obs["mission"]) == ["pick the cued arm"] * 2
    again.train(progress=False)
    assert (tmp_path / "model.safetensors").is_file()


def test_make_adam_is_fused_on_cpu_and_steps_like_adam():
    """The trainers' Adam is torch's fused kernel on CPU, with the for-loop Adam's update to float
    rounding."""
    from ask4help.rl.torch_helpers import make_adam

    torch.manual_seed(0)
    a, b = nn.Linear(5, 3), nn.Linear(5, 3)
    b.load_state_dict(a.state_dict())
    fused, plain = make_adam(a.parameters(), lr=1e-2, eps=1e-5), torch.optim.Adam(b.parameters(), lr=1e-2, eps=1e-5)
    assert fused.defaults["fused"] is True
    x = torch.randn(8, 5)
    for _ in range(5):
        for net, opt in ((a, fused), (b, plain)):
            opt.zero_grad()
            net(x).square().sum().backward()
            opt.step()
    for p, q in zip(a.parameters(), b.parameters()):
        torch.testing.assert_close(p, q, rtol=1e-5, atol=1e-6)
