"""The batched help loop is the reference help loop: fed the same episodes, asks and seed, it gives
the policy the same observations, the same rewards, the same done flags and the same episode
metrics, step for step; its state round-trips through JSON; and PPO training on it gives the very
weights that training on the reference loop gives."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest
import torch

from ask4help.checkpoint import load_checkpoint
from ask4help.config import AskRewardConfig, HelpLoopConfig, PPOConfig
from ask4help.envs.objectnav.batched import BatchedObjectNav
from ask4help.errors import Ask4HelpError
from ask4help.help.loop import HelpVectorEnv
from ask4help.help.per_env_engine import PerEnvEngine
from ask4help.help.problem import HelpProblem
from ask4help.help.success_predictor import load_success_predictor
from ask4help.help.train import HelpSetup, help_policy_trainer, make_help_env
from ask4help.shipped import shipped_checkpoint
from ask4help.tasks import get_task

from toy_envs import killed_copy, problem, same_weights, untrained_agent


def _shipped_agent(task: str = "objectnav"):
    from ask4help.help.loading import load_agent_or_default

    return load_agent_or_default(get_task(task), None)[0]


def _assert_same_infos(a: dict, b: dict, where) -> None:
    assert set(a) == set(b), where
    if not a:
        return
    assert np.array_equal(a["_episode_metrics"], b["_episode_metrics"]), where
    ea, eb = a["episode_metrics"], b["episode_metrics"]
    assert set(ea) == set(eb), (where, sorted(set(ea) ^ set(eb)))
    for k in ea:
        # NaN where a task has no such metric (rearrangement's spl and dist_to_target)
        assert ea[k].dtype == eb[k].dtype and np.array_equal(ea[k], eb[k], equal_nan=ea[k].dtype.kind == "f"), (
            where,
            k,
            ea[k],
            eb[k],
        )


def _run_both(ref: HelpVectorEnv, fast: HelpVectorEnv, steps: int, seed: int, ask_p: float) -> int:
    """Step both loops with the same random asks; assert everything the policy and the trainer see
    is equal. Returns the number of episodes that ended."""
    rng = np.random.default_rng(seed)
    obs_r, _ = ref.reset(seed=seed)
    obs_f, _ = fast.reset(seed=seed)
    ended = 0
    for t in range(steps):
        assert set(obs_r) == set(obs_f)
        for k in obs_r:
            assert obs_r[k].dtype == obs_f[k].dtype and np.array_equal(obs_r[k], obs_f[k]), (t, k)
        assert np.array_equal(ref.episode_steps, fast.episode_steps), t
        ask = (rng.random(ref.num_envs) < ask_p).astype(np.int64)
        obs_r, r_r, d_r, tr_r, info_r = ref.step(ask)
        obs_f, r_f, d_f, tr_f, info_f = fast.step(ask)
        assert r_r.dtype == r_f.dtype and np.array_equal(r_r, r_f), (t, r_r, r_f)
        assert np.array_equal(d_r, d_f) and np.array_equal(tr_r, tr_f), t
        _assert_same_infos(info_r, info_f, t)
        ended += int(d_r.sum())
    return ended


def test_tiny_training_episodes_step_for_step():
    """objectnav-tiny's train-ask, episodes drawn by each env as in training; an untrained agent
    (nearly uniform actions: wrong Ends and time-outs), graded scaled rewards, time and action inputs."""
    task = get_task("objectnav-tiny")
    agent = untrained_agent(task.name)
    setup = HelpSetup(task=task.name)
    ref = make_help_env(HelpProblem(task, setup, agent), "train-ask", 8)
    fast = make_help_env(HelpProblem(task, setup, agent), "train-ask", 8, engine="batched")
    assert isinstance(ref.engine, PerEnvEngine) and not isinstance(fast.engine, PerEnvEngine)
    assert fast.single_observation_space == ref.single_observation_space
    assert _run_both(ref, fast, 400, seed=3, ask_p=0.3) > 150


def test_val_slice_with_budget_step_limit_dense_term_and_success_predictor():
    """A slice of objectnav val (the fixed episodes, scheduled), the shipped agent and success
    predictor, under a budget and the M x N step limit, with the paper's unscaled costs and a dense
    task term: every option of the loop at once."""
    task = get_task("objectnav")
    agent = _shipped_agent()
    predictor = load_success_predictor(
        shipped_checkpoint("success_predictor_objectnav.safetensors"), "objectnav", agent.belief_size
    )
    setup = HelpSetup(
        task="objectnav",
        rewards=AskRewardConfig.paper(task_reward_weight=0.5),
        loop=HelpLoopConfig(budget=6, step_limit=40),
    )
    episodes = task.episodes("val")[:90]
    p = HelpProblem(task, setup, agent, success_predictor=predictor)
    ref = make_help_env(p, "val", 10, episodes=episodes)
    fast = make_help_env(p, "val", 10, episodes=episodes, engine="batched")
    assert "success_prob" in fast.single_observation_space.spaces
    assert _run_both(ref, fast, 300, seed=11, ask_p=0.15) > 60


def test_fixed_reward_config_and_argmax_agent():
    task = get_task("objectnav")
    agent = _shipped_agent()
    setup = HelpSetup(task="objectnav", loop=HelpLoopConfig(agent_argmax=True, progress_obs=False, action_obs=False))
    episodes = task.episodes("test")[:40]
    kw = dict(episodes=episodes, fixed_reward_config=7)
    ref = make_help_env(HelpProblem(task, setup, agent), "test", 8, **kw)
    fast = make_help_env(HelpProblem(task, setup, agent), "test", 8, engine="batched", **kw)
    assert _run_both(ref, fast, 300, seed=0, ask_p=0.1) >= 16


def test_rearrangement_tiny_training_episodes_step_for_step():
    """rearrangement-tiny's train-ask, episodes drawn by each env; an untrained agent (random Dones,
    time-outs, objects moved about), the expert asked at random (its memory depends on where it was
    asked), the task's own metrics (fixed_strict, misplaced, energy) in the infos."""
    task = get_task("rearrangement-tiny")
    agent = untrained_agent(task.name)
    setup = HelpSetup(task=task.name)
    ref = make_help_env(HelpProblem(task, setup, agent), "train-ask", 8)
    fast = make_help_env(HelpProblem(task, setup, agent), "train-ask", 8, engine="batched")
    assert isinstance(ref.engine, PerEnvEngine) and not isinstance(fast.engine, PerEnvEngine)
    assert fast.single_observation_space == ref.single_observation_space
    assert _run_both(ref, fast, 250, seed=3, ask_p=0.3) > 30


def test_rearrangement_val_slice_with_budget_step_limit_and_dense_term():
    """A slice of rearrangement val (the fixed episodes, scheduled), the shipped agent, a budget,
    the M x N step limit (a cut episode still reports its fixed_strict / misplaced / energy) and the
    dense energy term."""
    task = get_task("rearrangement")
    agent = _shipped_agent("rearrangement")
    setup = HelpSetup(
        task="rearrangement",
        rewards=AskRewardConfig.paper(task_reward_weight=1.0),
        loop=HelpLoopConfig(budget=25, step_limit=60),
    )
    episodes = task.episodes("val")[::10]
    ref = make_help_env(HelpProblem(task, setup, agent), "val", 10, episodes=episodes)
    fast = make_help_env(HelpProblem(task, setup, agent), "val", 10, episodes=episodes, engine="batched")
    assert _run_both(ref, fast, 150, seed=12, ask_p=0.4) > 15


def test_state_round_trips_through_json():
    task = get_task("objectnav-tiny")
    agent = untrained_agent(task.name)
    setup = HelpSetup(task=task.name, loop=HelpLoopConfig(budget=3))

    def loop():
        return make_help_env(HelpProblem(task, setup, agent), "train-ask", 6, engine="batched")

    a = loop()
    a.reset(seed=1)
    rng = np.random.default_rng(0)
    for _ in range(37):
        a.step(rng.integers(0, 2, 6))
    b = loop()
    b.reset(seed=99)  # another run altogether, overwritten by the state
    b.set_state(json.loads(json.dumps(a.get_state())))
    for t in range(120):
        ask = rng.integers(0, 2, 6)
        oa, ra, da, _, ia = a.step(ask)
        ob, rb, db, _, ib = b.step(ask)
        assert all(np.array_equal(oa[k], ob[k]) for k in oa) and np.array_equal(ra, rb) and np.array_equal(da, db), t
        _assert_same_infos(ia, ib, t)


def _train_on_both_engines(task_name: str, updates: int):
    """``(weights, stats)`` of the same PPO run over the reference loop and over the batched loop."""
    task = get_task(task_name)
    agent = untrained_agent(task.name)
    setup = HelpSetup(task=task.name)
    cfg = PPOConfig(
        total_steps=updates * 8 * 32,
        num_envs=8,
        num_steps=32,
        num_minibatches=2,
        update_epochs=2,
        lr=1e-3,
        checkpoint_every=0,
        log_every=0,
        seed=4,
        torch_threads=1,
    )
    weights, stats = [], []
    for engine in ("reference", "batched"):
        tr = help_policy_trainer(problem(setup, agent), cfg, None, engine=engine)
        s = tr.train(progress=False)
        tr.close()
        weights.append(tr.policy.state_dict())
        stats.append({k: v for k, v in s.items() if k != "perf/fps"})
    return weights, stats


@pytest.mark.slow
def test_training_on_either_engine_gives_the_same_weights():
    """PPO over the batched loop and over the reference loop: the same rollouts, so bit-identical
    weights after several updates."""
    weights, stats = _train_on_both_engines("objectnav-tiny", 3)
    assert stats[0] == stats[1] and stats[0]["episode/count"] > 20
    assert same_weights(weights[0], weights[1])


@pytest.mark.slow
def test_rearrangement_training_on_either_engine_gives_the_same_weights():
    weights, stats = _train_on_both_engines("rearrangement-tiny", 2)
    assert stats[0].keys() == stats[1].keys() and "episode/fixed_strict" in stats[0], sorted(stats[0])
    assert all(v == stats[1][k] or (v != v and stats[1][k] != stats[1][k]) for k, v in stats[0].items())
    assert stats[0]["episode/count"] > 10
    assert same_weights(weights[0], weights[1])


@pytest.mark.parametrize("name", ["objectnav-tiny", "rearrangement-tiny"])
def test_per_env_engine_steps_as_the_tasks_batched_engine(name):
    """The generic engine over the per-env envs honours the BatchedEngine contract exactly as the
    task's own engine does: the same observations, rewards, done flags and episode metrics after
    every step (SAME_STEP autoreset), the same expert actions where asked, the same state size."""
    task = get_task(name)
    n = 6
    ref = PerEnvEngine([task.env("train-ask", i) for i in range(n)], task.make_expert(), metric_keys=task.metric_keys)
    fast = task.batched_engine("train-ask", n)
    assert (ref.num_envs, ref.num_actions, ref.max_steps) == (fast.num_envs, fast.num_actions, fast.max_steps)
    obs_r, obs_f = ref.reset(seed=5), fast.reset(seed=5)
    rng = np.random.default_rng(5)
    ended = 0
    for t in range(200):
        assert obs_r.keys() == obs_f.keys() and all(np.array_equal(obs_r[k], obs_f[k]) for k in obs_r), t
        mask = rng.random(n) < 0.5
        expert = ref.expert_actions(mask)
        assert np.array_equal(expert[mask], fast.expert_actions(mask)[mask]), t
        actions = np.where(mask, expert, rng.integers(ref.num_actions, size=n))
        a, b = ref.step(actions), fast.step(actions)
        done = a.terminated | a.truncated
        assert np.array_equal(a.reward, b.reward) and np.array_equal(done, b.terminated | b.truncated), t
        for k in ("success", "spl"):
            assert np.array_equal(getattr(a, k)[done], getattr(b, k)[done], equal_nan=True), (t, k)
        for k in ("episode_length", "dist_to_target"):
            assert np.array_equal(getattr(a, k), getattr(b, k), equal_nan=True), (t, k)
        assert a.metrics.keys() == b.metrics.keys() == set(task.metric_keys), t
        assert all(np.array_equal(a.metrics[k], b.metrics[k], equal_nan=True) for k in a.metrics), t
        obs_r, obs_f = a.obs, b.obs
        ended += int(done.sum())
    assert ended > 10
    state = json.loads(json.dumps(ref.get_state()))
    assert len(state["envs"]) == n and state["cursors"] == ref.cursor


def test_refusals():
    task = get_task("objectnav-tiny")
    agent = untrained_agent(task.name)
    engine = BatchedObjectNav.drawn("train-ask", 2, task.config)
    with pytest.raises(Ask4HelpError, match="unknown agent noise 'step'; expected one of: batch, episode"):
        HelpVectorEnv(engine, agent, agent_noise="step")
    with pytest.raises(Ask4HelpError, match="own expert"):
        make_help_env(
            HelpProblem(task, HelpSetup(task=task.name), agent, expert=task.make_expert()),
            "train-ask",
            2,
            engine="batched",
        )
    with_metrics = replace(task, name="objectnav-tiny-with-metrics", metric_keys=("energy",))
    with pytest.raises(Ask4HelpError, match="its batched engine gives none"):
        make_help_env(
            HelpProblem(with_metrics, HelpSetup(task=with_metrics.name), agent), "train-ask", 2, engine="batched"
        )
    no_engine = replace(task, name="objectnav-tiny-no-engine", engine=None)
    assert no_engine.engines == ("reference",) and task.default_engine == "batched"
    with pytest.raises(Ask4HelpError, match="no batched engine"):
        no_engine.batched_engine("train-ask", 2)
    loop = HelpVectorEnv(engine, agent)
    loop.reset(seed=0)
    with pytest.raises(ValueError, match="0 \\(agent\\) or 1"):
        loop.step(np.array([0, 2]))


@pytest.mark.slow
def test_train_cli_engine_is_recorded_resumed_and_both_give_one_model(tmp_path, run_cli, agent_checkpoint):
    """`ask4help train` runs on the batched engine by default, with the agent's feature cache, and
    records both; with --no-feature-cache it gives the very model of --engine reference; a resume
    continues on the run's engine and refuses another, and likewise for the cache."""
    agent = agent_checkpoint()
    base = (
        "train",
        "--task",
        "objectnav-tiny",
        "--agent",
        str(agent),
        "--steps",
        "1024",
        "--envs",
        "8",
        "--checkpoint-every",
        "512",
        "--no-progress",
    )
    models = {}
    for name, flags in (
        ("default", ()),
        ("no-cache", ("--no-feature-cache",)),
        ("reference", ("--engine", "reference")),
    ):
        code, _, err = run_cli(*base, "--out", str(tmp_path / name), *flags)
        assert code == 0, err
        run = json.loads((tmp_path / name / "config.json").read_text())["run"]["extra"]["run"]
        assert run["engine"] == ("reference" if name == "reference" else "batched")
        assert run["feature_cache"] == (name != "no-cache")
        models[name] = load_checkpoint(tmp_path / name / "model.safetensors")[0]
    assert same_weights(models["no-cache"], models["reference"])
    code, _, err = run_cli("train", "--resume", str(tmp_path / "default"), "--engine", "reference", "--no-progress")
    assert code == 2 and "--engine reference (the run's engine: batched)" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli("train", "--resume", str(tmp_path / "default"), "--no-feature-cache", "--no-progress")
    assert code == 2 and "--feature-cache off (the run's feature_cache: True)" in err, err


@pytest.mark.slow
def test_train_cli_seq_len_is_recorded_and_a_resume_keeps_it(tmp_path, run_cli, agent_checkpoint):
    """`--seq-len` goes into the run's PPO config; a resume that names another is refused."""
    agent = agent_checkpoint()
    run = tmp_path / "chunks"
    code, _, err = run_cli(
        "train",
        "--task",
        "objectnav-tiny",
        "--agent",
        str(agent),
        "--steps",
        "1024",
        "--envs",
        "8",
        "--seq-len",
        "16",
        "--no-progress",
        "--out",
        str(run),
    )
    assert code == 0, err
    assert json.loads((run / "config.json").read_text())["ppo"]["seq_len"] == 16
    code, _, err = run_cli("train", "--resume", str(run), "--seq-len", "8", "--no-progress")
    assert code == 2 and "--seq-len 8" in err and len(err.strip().splitlines()) == 1, err


@pytest.mark.slow
def test_train_cli_rearrangement_runs_batched_by_default_and_resumes_exactly(tmp_path, run_cli, agent_checkpoint):
    """`ask4help train --task rearrangement-tiny` runs on the batched engine, records it, and a run
    killed after its first checkpoint resumes (engine state, expert memory and all) to the very
    weights of the uninterrupted run."""
    agent = agent_checkpoint("rearrangement-tiny")
    full = tmp_path / "full"
    code, _, err = run_cli(
        "train",
        "--task",
        "rearrangement-tiny",
        "--agent",
        str(agent),
        "--steps",
        "512",
        "--envs",
        "4",
        "--checkpoint-every",
        "256",
        "--no-progress",
        "--out",
        str(full),
    )
    assert code == 0, err
    config = json.loads((full / "config.json").read_text())
    assert config["run"]["extra"]["run"]["engine"] == "batched"
    cut = killed_copy(full, tmp_path / "cut", 256)
    code, _, err = run_cli("train", "--resume", str(cut), "--no-progress")
    assert code == 0, err
    assert same_weights(full / "model.safetensors", cut / "model.safetensors")


@pytest.mark.parametrize(
    "task, args, message",
    [
        ("objectnav-tiny", ("--engine", "fast"), "unknown --engine 'fast'"),
        ("objectnav-tiny", ("--device", "tpu"), "unknown --device 'tpu'"),
        ("corridor-no-engine", ("--engine", "batched"), "has no batched engine"),
    ],
)
def test_train_cli_bad_engine_and_device(run_cli, tmp_path, task, args, message, engineless_task):
    code, _, err = run_cli("train", "--task", task, "--out", str(tmp_path / "x"), *args)
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x").exists()


@pytest.mark.skipif(torch.cuda.is_available(), reason="CUDA is present: --device cuda is usable here")
def test_train_cli_device_cuda_without_cuda_is_one_line(run_cli, tmp_path):
    code, _, err = run_cli("train", "--task", "objectnav-tiny", "--out", str(tmp_path / "x"), "--device", "cuda")
    assert code == 2 and "--device cuda: CUDA is not available" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
@pytest.mark.skipif(not torch.cuda.is_available(), reason="no CUDA here: --device cuda is checked for its error above")
def test_train_cli_device_cuda_trains_where_present(run_cli, tmp_path, agent_checkpoint):
    agent = agent_checkpoint()
    code, _, err = run_cli(
        "train",
        "--task",
        "objectnav-tiny",
        "--agent",
        str(agent),
        "--out",
        str(tmp_path / "gpu"),
        "--steps",
        "512",
        "--envs",
        "8",
        "--device",
        "cuda",
        "--no-progress",
    )
    assert code == 0, err
    assert (tmp_path / "gpu" / "model.safetensors").exists()
