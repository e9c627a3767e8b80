"""The success predictor: AUC, learning a separable signal, data collection, files, CLI."""

from __future__ import annotations

import dataclasses
import json
from itertools import product

import numpy as np
import pytest
import torch

from ask4help.agents.base import freeze
from ask4help.agents.registry import AGENT_KIND
from ask4help.checkpoint import read_checkpoint_meta, save_checkpoint
from ask4help.config import SuccessPredictorConfig, to_dict
from ask4help.envs.objectnav.episodes import load_episodes
from ask4help.errors import CheckpointError
from ask4help.evaluation.metrics import roc_auc
from ask4help.evaluation.success_predictor import evaluate_success_predictor
from ask4help.help.success_predictor import (
    EpisodeBeliefs,
    PredictorRecord,
    SuccessPredictor,
    collect_episodes,
    fit_success_predictor,
    load_success_predictor,
    pad_episodes,
    predict_episodes,
    save_success_predictor,
    split_holdout,
)
from ask4help.tasks import get_task
from ask4help.tasks.objectnav import build_agent

from toy_envs import problem

torch.set_num_threads(1)
TINY = "objectnav-tiny"
SMALL = SuccessPredictorConfig(hidden_size=32, mlp_sizes=(16, 8), epochs=25, patience=25, batch_size=16)


# --------------------------------------------------------------------------- AUC
def _pairwise_auc(s, y):
    pos, neg = s[y], s[~y]
    return np.mean([1.0 if p > n else 0.5 if p == n else 0.0 for p, n in product(pos, neg)])


def test_roc_auc_hand_cases():
    y = np.array([0, 0, 1, 1])
    assert roc_auc([0.1, 0.2, 0.8, 0.9], y) == 1.0
    assert roc_auc([0.9, 0.8, 0.2, 0.1], y) == 0.0
    assert roc_auc([0.5, 0.5, 0.5, 0.5], y) == 0.5
    assert roc_auc([0.1, 0.5, 0.5, 0.9], y) == pytest.approx(0.875)  # one tied pair counts 1/2
    assert np.isnan(roc_auc([0.1, 0.2], [1, 1]))
    rng = np.random.default_rng(0)
    for _ in range(20):
        s = rng.integers(0, 5, 40).astype(float)  # many ties
        lab = rng.random(40) < 0.4
        assert roc_auc(s, lab) == pytest.approx(_pairwise_auc(s, lab))
    with pytest.raises(ValueError):
        roc_auc([0.1, 0.2], [1])


# --------------------------------------------------------------------------- model
def _synthetic(n, size=16, seed=0):
    """Episodes whose belief mean encodes the label (a weak per-step signal under noise)."""
    rng = np.random.default_rng(seed)
    direction = np.random.default_rng(123).standard_normal(size).astype(np.float32)
    direction /= np.linalg.norm(direction)
    out = []
    for _ in range(n):
        success = bool(rng.random() < 0.4)
        length = int(rng.integers(3, 20))
        x = rng.standard_normal((length, size)).astype(np.float32) + (0.8 if success else -0.8) * direction
        out.append(EpisodeBeliefs(x.astype(np.float32), success))
    return out


@pytest.mark.slow
def test_predictor_learns_separable_signal():
    """Measured over seeds 0..9 (seed 0: this test's data seeds 1 / 2, split seed 0, model seed 0;
    seed s > 0: data seeds 100 + s / 200 + s, split and model seed s): auc_step 0.987 0.985 0.994
    0.990 0.981 0.991 0.992 0.966 0.990 0.990 (min 0.966); auc_episode_last min 0.989; accuracy_episode_last
    0.98 0.97 1.0 0.99 0.96 0.99 0.99 0.97 0.98 0.98 (min 0.96); base_rate 0.32..0.47. The bars (0.85,
    0.9, 0.8) are far below every seed and far above chance (AUC 0.5; accuracy 0.53..0.68 by always
    predicting failure)."""
    train, holdout = split_holdout(_synthetic(200, seed=1), 0.2, seed=0)
    model, history = fit_success_predictor(train, holdout, SMALL)
    metrics = evaluate_success_predictor(model, _synthetic(100, seed=2))
    assert metrics["auc_step"] > 0.85, metrics
    assert metrics["auc_episode_last"] > 0.9, metrics
    assert metrics["accuracy_episode_last"] > 0.8, metrics
    assert 0.2 < metrics["base_rate"] < 0.6
    assert history["epochs"][history["best_epoch"]]["holdout_bce"] == min(e["holdout_bce"] for e in history["epochs"])


def test_step_matches_sequence_forward():
    """The help loop's step-by-step use (resets at episode starts) equals the training forward."""
    torch.manual_seed(0)
    model = freeze(SuccessPredictor(16, SMALL))
    eps = _synthetic(6, seed=3)
    expected = predict_episodes(model, eps)
    # two "envs", each running three episodes back to back, reset flags at their starts
    streams = [[0, 2, 4], [1, 3, 5]]
    seqs = [[(b, k == 0) for i in s for k, b in enumerate(eps[i].beliefs)] for s in streams]
    T = min(len(q) for q in seqs)
    state = model.initial_state(2)
    got = [[], []]
    for t in range(T):
        beliefs = torch.tensor(np.stack([seqs[0][t][0], seqs[1][t][0]]))
        start = torch.tensor([seqs[0][t][1], seqs[1][t][1]])
        prob, state = model.step(beliefs, state, start)
        assert prob.shape == (2,) and not prob.requires_grad
        got[0].append(float(prob[0]))
        got[1].append(float(prob[1]))
    for j, s in enumerate(streams):
        flat = np.concatenate([expected[i] for i in s])[:T]
        np.testing.assert_allclose(got[j], flat, atol=1e-5)


def test_sizes_come_from_config():
    model = SuccessPredictor(24, SuccessPredictorConfig(hidden_size=20, mlp_sizes=(12, 6)))
    linears = [m for m in model.head if isinstance(m, torch.nn.Linear)]
    assert [(m.in_features, m.out_features) for m in linears] == [(20, 12), (12, 6), (6, 1)]
    assert model.gru.input_size == 24 and model.gru.hidden_size == 20
    x, lengths, labels = pad_episodes(_synthetic(3, size=24))
    assert model(x, lengths).shape == x.shape[:2]


# --------------------------------------------------------------------------- collection
@pytest.fixture(scope="module")
def tiny_agent():
    env = get_task(TINY).env("train-ask")
    torch.manual_seed(0)
    return freeze(build_agent(env))


def _run_alone(agent, episode):
    """The agent alone, argmax, on one episode: beliefs before each action, and success."""
    env = get_task(TINY).env("val")
    obs, _ = env.reset(options={"episode": episode})
    state, beliefs, start = agent.initial_state(1), [], True
    while True:
        with torch.no_grad():
            out = agent.step(
                {k: torch.as_tensor(np.asarray(v))[None] for k, v in obs.items()}, state, torch.tensor([start])
            )
        state, start = out.state, False
        beliefs.append(out.beliefs[0].numpy())
        obs, _, term, trunc, info = env.step(int(out.logits.argmax(-1)))
        if term or trunc:
            return np.stack(beliefs), info["episode_metrics"]


def test_collection_labels_and_lengths(tiny_agent):
    episodes = load_episodes("val", get_task(TINY).config)[:10]
    got = collect_episodes(tiny_agent, get_task(TINY), "val", episodes=episodes, num_envs=3, agent_argmax=True)
    assert len(got) == len(episodes)
    for ep, rec in zip(episodes, got):  # fixed episodes come back in their order
        beliefs, metrics = _run_alone(tiny_agent, ep)
        assert rec.length == int(metrics["episode_length"]) == len(beliefs)
        assert rec.success == (metrics["success"] == 1.0)
        assert (rec.scene_id, rec.episode_id) == (ep.scene_id, ep.episode_id)
        np.testing.assert_allclose(rec.beliefs, beliefs, atol=1e-5)


def test_collection_train_ask_sampled(tiny_agent):
    max_steps = get_task(TINY).config.max_steps
    a = collect_episodes(tiny_agent, get_task(TINY), "train-ask", num_episodes=11, num_envs=4, seed=5)
    b = collect_episodes(tiny_agent, get_task(TINY), "train-ask", num_episodes=11, num_envs=4, seed=5)
    assert len(a) == 11
    assert all(1 <= e.length <= max_steps and e.beliefs.shape[1] == tiny_agent.belief_size for e in a)
    assert all(isinstance(e.success, bool) for e in a)
    assert [e.length for e in a] == [e.length for e in b]  # seeded
    assert all(np.array_equal(x.beliefs, y.beliefs) for x, y in zip(a, b))
    with pytest.raises(Exception, match="split"):
        collect_episodes(tiny_agent, get_task(TINY), "nope", num_episodes=2)
    train, held = split_holdout(a, 0.3, seed=0, by_scene=True)
    assert train and held and len(train) + len(held) == 11
    assert not {e.scene_id for e in train} & {e.scene_id for e in held}
    from ask4help.envs.objectnav.scenes import split_scene_ids

    assert {e.scene_id for e in a} <= set(split_scene_ids("train-ask", get_task(TINY).config.splits))


# --------------------------------------------------------------------------- files
def test_save_load_round_trip_and_mismatches(tmp_path, tiny_agent):
    torch.manual_seed(1)
    model = freeze(SuccessPredictor(tiny_agent.belief_size, SMALL))
    path = tmp_path / "sp.safetensors"
    metrics = {"val": {"auc_step": 0.75, "auc_episode_last": float("nan")}}
    made = PredictorRecord(agent=tiny_agent, agent_path="agent.safetensors", metrics=metrics, steps=7)
    save_success_predictor(path, model, TINY, SMALL, made)
    meta = read_checkpoint_meta(path)
    assert meta["kind"] == "success-predictor" and meta["task"] == TINY and meta["steps"] == 7
    assert meta["model_config"] == {"belief_size": tiny_agent.belief_size, "hidden_size": 32, "mlp_sizes": [16, 8]}
    assert meta["extra"]["metrics"]["val"] == {"auc_step": 0.75, "auc_episode_last": None}
    assert meta["extra"]["agent_path"] == "agent.safetensors" and len(meta["extra"]["agent_checksum"]) == 64

    loaded = load_success_predictor(path, TINY, tiny_agent.belief_size, agent=tiny_agent)
    assert not loaded.training and not any(p.requires_grad for p in loaded.parameters())
    eps = _synthetic(4, size=tiny_agent.belief_size, seed=4)
    for p, q in zip(predict_episodes(model, eps), predict_episodes(loaded, eps)):
        np.testing.assert_array_equal(p, q)

    with pytest.raises(CheckpointError, match="task"):
        load_success_predictor(path, "objectnav", tiny_agent.belief_size)
    with pytest.raises(CheckpointError, match="size"):
        load_success_predictor(path, TINY, tiny_agent.belief_size + 1)
    other = freeze(build_agent(get_task(TINY).env("train-ask")))
    with pytest.raises(CheckpointError, match="another agent"):
        load_success_predictor(path, TINY, tiny_agent.belief_size, agent=other)
    agent_file = tmp_path / "agent.safetensors"
    save_checkpoint(agent_file, tiny_agent.state_dict(), {"kind": AGENT_KIND, "task": TINY})
    with pytest.raises(CheckpointError, match="success-predictor"):
        load_success_predictor(agent_file, TINY, tiny_agent.belief_size)


def test_help_loop_reads_the_predictor(tiny_agent):
    from ask4help.help.loop import HelpVectorEnv
    from ask4help.help.per_env_engine import PerEnvEngine
    from ask4help.help.success_predictor import _NoExpert

    torch.manual_seed(2)
    model = freeze(SuccessPredictor(tiny_agent.belief_size, SMALL))
    venv = HelpVectorEnv(
        PerEnvEngine([get_task(TINY).env("train-ask") for _ in range(2)], _NoExpert()),
        tiny_agent,
        success_predictor=model,
    )
    obs, _ = venv.reset(seed=0)
    seen = [[obs["beliefs"][0]]]
    probs = [float(obs["success_prob"][0, 0])]
    for _ in range(12):
        obs, _, done, _, _ = venv.step(np.zeros(2, dtype=np.int64))
        if done[0]:
            break
        seen[0].append(obs["beliefs"][0])
        probs.append(float(obs["success_prob"][0, 0]))
    expected = predict_episodes(model, [EpisodeBeliefs(np.stack(seen[0]), False)])[0]
    np.testing.assert_allclose(probs, expected, atol=1e-5)


# --------------------------------------------------------------------------- CLI
@pytest.mark.slow
def test_cli_trains_and_writes(tmp_path, run_cli, tiny_agent, agent_checkpoint):
    import ask4help.cli.train_success_predictor  # noqa: F401  (registers the command)

    agent_file = agent_checkpoint(TINY, tiny_agent)
    out = tmp_path / "sp.safetensors"
    code, stdout, stderr = run_cli(
        "train-success-predictor",
        "--task",
        TINY,
        "--agent",
        str(agent_file),
        "--out",
        str(out),
        "--episodes",
        "16",
        "--envs",
        "4",
        "--epochs",
        "2",
        "--val-episodes",
        "8",
        "--seed",
        "3",
        "--json",
        "--json-out",
        str(tmp_path / "sp.json"),
    )
    assert code == 0, stderr
    result = json.loads(stdout)
    assert json.loads((tmp_path / "sp.json").read_text()) == result  # --json-out: the same object, in the file
    assert result["val"]["episodes"] == 8 and set(result["val"]) >= {
        "auc_step",
        "auc_episode_last",
        "accuracy_step",
        "base_rate",
    }
    assert result["holdout"]["episodes"] + result["train"]["episodes"] == 16
    meta = read_checkpoint_meta(out)
    assert meta["extra"]["train_config"]["episodes"] == 16 and meta["extra"]["train_config"]["seed"] == 3
    assert meta["extra"]["metrics"]["val"]["episodes"] == 8
    load_success_predictor(out, TINY, tiny_agent.belief_size, agent=tiny_agent)

    code, _, stderr = run_cli("train-success-predictor", "--task", TINY, "--agent", str(agent_file))
    assert code == 2 and "--out" in stderr and len(stderr.strip().splitlines()) == 1
    code, _, stderr = run_cli(
        "train-success-predictor", "--task", TINY, "--agent", str(tmp_path / "none"), "--out", str(out)
    )
    assert code == 2 and "not found" in stderr and len(stderr.strip().splitlines()) == 1
    code, _, stderr = run_cli(
        "train-success-predictor",
        "--task",
        "objectnav",
        "--agent",
        str(agent_file),
        "--out",
        str(out),
        "--episodes",
        "4",
    )
    assert code == 2 and "task" in stderr


def test_config_round_trip():
    cfg = dataclasses.replace(SuccessPredictorConfig(), mlp_sizes=(64, 8), val_episodes=30)
    from ask4help.config import from_dict

    assert from_dict(SuccessPredictorConfig, to_dict(cfg)) == cfg


@pytest.mark.slow
def test_calibrate_and_max_help_with_a_policy_that_reads_the_predictor(
    tmp_path, run_cli, tiny_agent, agent_checkpoint
):
    """`calibrate --success-predictor` measures every configuration of a predictor-reading policy on
    the calib scenes, and `evaluate --max-help` deploys it; without the predictor both refuse in one line."""
    import ask4help.cli.calibrate  # noqa: F401  (registers calibrate)
    from ask4help.config import AskRewardConfig
    from ask4help.help.train import HelpSetup, help_policy_trainer
    from ask4help.rl.ppo import PPOConfig

    agent_file = agent_checkpoint(TINY, tiny_agent)
    torch.manual_seed(1)
    model = freeze(SuccessPredictor(tiny_agent.belief_size, SMALL))
    sp_file = tmp_path / "sp.safetensors"
    save_success_predictor(sp_file, model, TINY, SMALL, PredictorRecord(agent=tiny_agent))
    setup = HelpSetup(
        task=TINY,
        rewards=AskRewardConfig(fail_costs=(0.5, 20.0)),
        policy=dataclasses.replace(HelpSetup().policy, success_prob_repeat=4),
    )
    ppo = PPOConfig(total_steps=256, num_envs=4, num_steps=32, checkpoint_every=0, seed=0)
    trainer = help_policy_trainer(problem(setup, tiny_agent, success_predictor=model), ppo, tmp_path / "run")
    trainer.train(progress=False)
    trainer.close()
    policy_file = tmp_path / "run" / "model.safetensors"

    common = ("--task", TINY, "--agent", str(agent_file), "--policy", str(policy_file))
    code, _, stderr = run_cli("calibrate", *common, "--episodes", "4")
    assert code == 2 and "--success-predictor" in stderr and len(stderr.strip().splitlines()) == 1
    code, stdout, stderr = run_cli("calibrate", *common, "--success-predictor", str(sp_file), "--episodes", "6")
    assert code == 0, stderr
    calibration = json.loads((tmp_path / "run" / "model.calibration.json").read_text())
    assert calibration["split"] == "calib" and calibration["episodes"] == 6
    assert [r["reward_config"] for r in calibration["configs"]] == [0, 1]
    assert calibration["success_predictor"] == str(sp_file)
    target = max(r["expert_proportion"] for r in calibration["configs"])
    code, stdout, stderr = run_cli(
        "evaluate",
        *common,
        "--success-predictor",
        str(sp_file),
        "--split",
        "val",
        "--helper",
        "ask4help",
        "--max-help",
        str(target),
        "--max-help-rule",
        "estimate",  # 6 calibration episodes bound no configuration's help below the most measured
        "--episodes",
        "4",
        "--json",
    )
    assert code == 0, stderr
    chosen = max(calibration["configs"], key=lambda r: (r["expert_proportion"], -r["reward_config"]))
    assert json.loads(stdout)["reward_config"] == chosen["reward_config"]
