"""The task's batched engine as a gymnasium vector env (``train-agent --engine batched``) is the
SyncVectorEnv over its per-env envs: the same observations, rewards, terminations, truncations,
final observations and episode metrics, step for step; and an agent trained on either gets the
same weights."""

from __future__ import annotations

import json
from dataclasses import replace

import numpy as np
import pytest

from ask4help.agents.train import agent_trainer, make_vector_env
from ask4help.config import AGENT_PPO as AGENT_DEFAULTS
from ask4help.rl.logging import default_episode_metrics
from ask4help.runs import AgentRun
from ask4help.tasks import get_task

from toy_envs import policy_weights, same_weights


def _same(a, b, where):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _same(a[k], b[k], (where, k))
        return
    a, b = np.asarray(a), np.asarray(b)
    assert a.dtype == b.dtype and a.shape == b.shape, (where, a.dtype, b.dtype, a.shape, b.shape)
    assert np.array_equal(a, b, equal_nan=a.dtype.kind == "f"), where


@pytest.mark.parametrize("task", ["objectnav-tiny", "rearrangement-tiny"])
def test_steps_equal_the_sync_vector_env(task):
    n, seed = 5, 11
    task = get_task(task)
    ref, fast = make_vector_env(task, "train-agent", n), make_vector_env(task, "train-agent", n, "batched")
    assert ref.single_observation_space == fast.single_observation_space
    assert ref.metadata["autoreset_mode"] == fast.metadata["autoreset_mode"]
    obs_r, _ = ref.reset(seed=seed)
    obs_f, _ = fast.reset(seed=seed)
    rng = np.random.default_rng(0)
    moves = np.array(get_task(task).noise_actions)
    ends = truncations = 0
    for t in range(400):
        _same(obs_r, obs_f, t)
        # mostly the task's non-ending actions, so that some episodes run into the step limit
        actions = np.where(
            rng.random(n) < 0.97, rng.choice(moves, size=n), rng.integers(ref.single_action_space.n, size=n)
        )
        obs_r, r_r, te_r, tr_r, info_r = ref.step(actions)
        obs_f, r_f, te_f, tr_f, info_f = fast.step(actions)
        _same(r_r, r_f, t)
        _same(te_r, te_f, t)
        _same(tr_r, tr_f, t)
        m_r, m_f = default_episode_metrics(info_r), default_episode_metrics(info_f)
        assert m_r.keys() == m_f.keys(), t
        for i in m_r:  # every metric the env reports at an episode's end
            assert {k: m_r[i][k] for k in m_f[i]} == pytest.approx(m_f[i], nan_ok=True), (t, i)
        for i in np.flatnonzero(tr_r):
            _same(info_r["final_obs"][i], info_f["final_obs"][i], (t, i))
        ends += int((te_r | tr_r).sum())
        truncations += int(tr_r.sum())
    assert ends > 10 and truncations > 0
    ref.close()
    fast.close()


@pytest.mark.slow
def test_training_on_either_engine_gives_the_same_weights():
    cfg = replace(AGENT_DEFAULTS, total_steps=4 * 32 * 3, num_envs=4, num_steps=32, checkpoint_every=0, seed=3)
    out = {}
    for engine in ("reference", "batched"):
        trainer = agent_trainer(get_task("objectnav-tiny"), None, AgentRun("objectnav-tiny", cfg, engine=engine))
        stats = trainer.train(progress=False)
        trainer.close()
        out[engine] = (policy_weights(trainer), stats)
    (w_r, s_r), (w_f, s_f) = out["reference"], out["batched"]
    assert same_weights(w_r, w_f)
    learned = lambda s: {k: v for k, v in s.items() if not k.startswith("perf/")}  # noqa: E731 (timings differ)
    assert learned(s_r) == learned(s_f) and "train/policy_loss" in learned(s_r)


@pytest.mark.slow
def test_train_agent_cli_records_the_engine_and_a_resume_keeps_it(tmp_path, run_cli, engineless_task):
    run = tmp_path / "run"
    code, _, err = run_cli(
        "train-agent", "--task", "objectnav-tiny", "--out", str(run), "--steps", "256", "--envs", "4", "--no-progress"
    )
    assert code == 0, err
    assert json.loads((run / "config.json").read_text())["run"]["extra"]["run"]["engine"] == "batched"
    code, _, err = run_cli("train-agent", "--resume", str(run), "--engine", "reference", "--no-progress")
    assert code == 2 and "--engine reference" in err and "batched" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli(
        "train-agent", "--task", engineless_task, "--out", str(tmp_path / "r3"), "--engine", "batched", "--no-progress"
    )
    assert code == 2 and "no batched engine" in err and not (tmp_path / "r3").exists()
    code, _, err = run_cli("train-agent", "--out", str(tmp_path / "r4"), "--engine", "fast")
    assert code == 2 and "--engine" in err and "batched, reference" in err
