"""Learning from the help (``ask4help improve``): the deployment dataset, the recorder, the fine-tuning
and the rounds on a tiny task, resumed after a kill in each phase."""

from __future__ import annotations

import json
import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch

from ask4help.config import FinetuneConfig, ImproveConfig
from ask4help.errors import Ask4HelpError
from ask4help.evaluation.evaluate import run_helper
from ask4help.evaluation.helpers import NaiveHelper
from ask4help.evaluation.lanes import LanePlan
from ask4help.improve.dataset import COLUMNS, Provenance, episodes_table, read_round, write_round
from ask4help.improve.finetune import finetune_agent, sequence_logits, step_weights
from ask4help.improve.phases import help_at
from ask4help.improve.record import record_episodes
from ask4help.tasks import get_task


@pytest.fixture(scope="module")
def objectnav():
    from ask4help.help.loading import load_deployment

    task = get_task("objectnav")
    problem, policy, _ = load_deployment(task)
    return task, problem, policy


@pytest.fixture(scope="module")
def recorded(objectnav):
    task, problem, _ = objectnav
    episodes = task.episodes("train-agent")[:12]
    return episodes, record_episodes(
        problem, NaiveHelper(0.2), episodes, "train-agent", LanePlan(envs=4, engine="auto")
    )


def test_recorded_episodes_are_the_evaluated_ones(objectnav, recorded):
    task, problem, _ = objectnav
    episodes, rec = recorded
    rows = run_helper(problem, NaiveHelper(0.2), episodes, "train-agent", num_envs=4)
    assert [e.success for e in rec] == [r["success"] == 1.0 for r in rows]
    assert [e.length for e in rec] == [int(r["episode_length"]) for r in rows]
    assert [e.labels for e in rec] == [int(r["expert_actions"]) for r in rows]
    for e in rec:  # the agent's own steps execute its proposal; the expert's, the expert's action
        assert (e.action[~e.expert_acted] == e.agent_action[~e.expert_acted]).all()
        assert (e.expert_action[e.expert_acted] == e.action[e.expert_acted]).all()
        assert (e.expert_action[~e.expert_acted] == -1).all()
        assert e.obs["image"].shape == (e.length, 7, 7, 3)


def test_an_ask4help_deployment_is_recorded_at_its_operating_point(objectnav):
    """The recorder shows the policy the helper's reward configuration (not one drawn per episode):
    its episodes are those the evaluation of the same operating point runs."""
    from ask4help.evaluation.helpers import ask4help_at

    task, problem, policy = objectnav
    episodes = task.episodes("train-agent")[:8]
    for label in ("3", "22@0.5"):
        rec = record_episodes(problem, ask4help_at(policy, label), episodes, "train-agent", LanePlan(envs=4))
        rows = run_helper(problem, ask4help_at(policy, label), episodes, "train-agent", num_envs=4)
        assert [(e.success, e.length, e.labels) for e in rec] == [
            (r["success"] == 1.0, int(r["episode_length"]), int(r["expert_actions"])) for r in rows
        ], label


def test_dataset_round_trip_schema_and_pandas(tmp_path, recorded):
    import pandas as pd

    _, rec = recorded
    path = write_round(
        tmp_path / "round_01.parquet", episodes_table(rec, "objectnav", Provenance(1, "nh", "train-agent", "abc"))
    )
    back = read_round(path, "objectnav")
    assert len(back) == len(rec)
    for a, b in zip(rec, back):
        for k in a.obs:
            assert a.obs[k].dtype == b.obs[k].dtype and (a.obs[k] == b.obs[k]).all()
        for f in ("agent_action", "expert_action", "action", "expert_acted", "asked"):
            assert (getattr(a, f) == getattr(b, f)).all(), f
        assert (a.success, a.episode_id, a.episode_index) == (b.success, b.episode_id, b.episode_index)
    frame = pd.read_parquet(path)
    assert set(COLUMNS) <= set(frame.columns) and {"obs.image", "obs.target", "obs.direction"} <= set(frame.columns)
    assert len(frame) == sum(e.length for e in rec)
    assert set(frame["actor"]) <= {"agent", "expert"} and (frame["source"] == "nh").all()
    assert frame["expert_action"].isna().sum() == len(frame) - sum(e.labels for e in rec)
    assert (
        frame.groupby("episode_index")["step"].max() + 1 == frame.groupby("episode_index")["episode_length"].first()
    ).all()


def test_dataset_written_once_atomically_and_checked(tmp_path, recorded, monkeypatch):
    _, rec = recorded
    table = episodes_table(rec[:2], "objectnav", Provenance(1, "ask4help", "train-agent", "abc", "def", "0123"))
    path = write_round(tmp_path / "r.parquet", table)
    before = path.read_bytes()
    with pytest.raises(Ask4HelpError, match="never rewritten"):
        write_round(path, table)
    assert path.read_bytes() == before
    with pytest.raises(Ask4HelpError, match="not 'rearrangement'"):
        read_round(path, "rearrangement")
    bad = tmp_path / "bad.parquet"
    bad.write_bytes(before[: len(before) // 2])
    with pytest.raises(Ask4HelpError, match="not a readable Parquet file"):
        read_round(bad)

    def killed(*a, **k):  # the process dies between writing the temporary file and renaming it
        raise KeyboardInterrupt

    monkeypatch.setattr(os, "replace", killed)
    with pytest.raises(KeyboardInterrupt):
        write_round(tmp_path / "r2.parquet", table)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bad.parquet", "r.parquet"]  # no partial file


def test_step_weights_leave_out_the_steps_before_a_request():
    from ask4help.improve.dataset import RecordedEpisode

    expert = np.array([0, 0, 0, 0, 1, 1, 0, 0, 1, 0], dtype=bool)
    e = RecordedEpisode(1, "ask4help", "train-agent", 0, "e", {}, *(np.zeros(10, int),) * 3, expert, expert, True)
    ce, kl = step_weights(e, replace(FinetuneConfig(), pre_request_window=2, kl_weight=0.5))
    assert ce.tolist() == expert.astype(float).tolist()
    assert kl.tolist() == [0.5, 0.5, 0, 0, 0, 0, 0, 0, 0, 0.5]


@pytest.mark.slow
def test_finetuning_imitates_the_expert_and_the_kl_term_keeps_the_rest(objectnav, recorded):
    task, problem, _ = objectnav
    _, rec = recorded
    before = {k: v.clone() for k, v in problem.agent.state_dict().items()}

    def fit(kl):
        cfg = replace(FinetuneConfig(), epochs=6, lr=1e-3, kl_weight=kl, minibatch_episodes=6)
        return finetune_agent(problem.agent, rec, cfg, seed=0)

    free, stats = fit(0.0)
    kept, _ = fit(5.0)
    assert all(torch.equal(v, problem.agent.state_dict()[k]) for k, v in before.items())  # the previous is unchanged
    assert stats["labels"] == sum(e.labels for e in rec)

    def measure(agent):
        from ask4help.improve.finetune import _batch

        obs, starts, labels, w_ce, w_kl = _batch(
            rec, task.obs_to_tensor or (lambda b: {k: torch.as_tensor(v) for k, v in b.items()}), FinetuneConfig()
        )
        with torch.no_grad():
            logp = torch.log_softmax(sequence_logits(agent, obs, starts), -1)
            ref = torch.log_softmax(sequence_logits(problem.agent, obs, starts), -1)
        nll = -(logp.gather(-1, labels.unsqueeze(-1)).squeeze(-1) * w_ce).sum() / w_ce.sum()
        own = w_kl > 0
        drift = ((ref.exp() * (ref - logp)).sum(-1) * own).sum() / own.sum()
        return float(nll), float(drift)

    nll0, _ = measure(problem.agent)
    nll_free, drift_free = measure(free)
    nll_kept, drift_kept = measure(kept)
    assert nll_free < 0.8 * nll0 and nll_kept < nll0  # both learn the expert's actions
    assert drift_kept < 0.5 * drift_free  # the KL term keeps the agent's own steps where they were


@pytest.mark.slow
def test_fine_tuned_agent_loads_as_an_agent_checkpoint(tmp_path, objectnav, recorded):
    from ask4help.agents.base import weights_checksum
    from ask4help.agents.registry import load_agent
    from ask4help.improve.phases import save_agent

    task, problem, _ = objectnav
    agent, _ = finetune_agent(problem.agent, recorded[1], replace(FinetuneConfig(), epochs=1), seed=0)
    save_agent(agent, tmp_path / "a.safetensors", task, {"improve_round": 1})
    loaded = load_agent(tmp_path / "a.safetensors", task, task.env("val"))
    assert weights_checksum(loaded) == weights_checksum(agent) != weights_checksum(problem.agent)


# --------------------------------------------------------------------------- the rounds, on a tiny task
TINY = (
    "--task", "objectnav-tiny", "--episodes-per-round", "24", "--asker-steps", "4096", "--calibration-episodes",
    "32", "--measure-episodes", "64", "--target-success", "0.3", "--no-thresholds", "--no-progress",
)  # fmt: skip


def _files(out: Path) -> dict[str, str]:
    """Every file a finished run's rounds record (checked against the sha256 recorded), each by its
    content: a checkpoint by its tensors (its metadata names the run directory), any other by its bytes."""

    from ask4help.improve.phases import sha256_file

    recorded = {}
    for done in sorted(out.glob("round_*/round.json")):
        recorded.update(json.loads(done.read_text())["sha256"])
    assert recorded and all(sha256_file(out / k) == v for k, v in recorded.items())
    return {name: _tensor_digest(out / name) if name.endswith(".safetensors") else d for name, d in recorded.items()}


def _tensor_digest(path: Path) -> str:
    """A checkpoint's digest by its tensors (its metadata names the run directory)."""
    import hashlib

    from safetensors.torch import load_file

    h = hashlib.sha256()
    for k, t in sorted(load_file(path).items()):
        h.update(k.encode() + t.numpy().tobytes())
    return h.hexdigest()


@pytest.fixture(scope="module")
def tiny_agent(tmp_path_factory):
    from ask4help.agents.registry import AGENT_KIND
    from ask4help.checkpoint import observation_spec, save_checkpoint
    from ask4help.config import AgentConfig, to_dict

    from toy_envs import untrained_agent

    task = get_task("objectnav-tiny")
    path = tmp_path_factory.mktemp("agent") / "agent.safetensors"
    meta = {
        "kind": AGENT_KIND,
        "task": task.name,
        "observation_spec": observation_spec(task.env("val").observation_space),
        "model_config": to_dict(AgentConfig()),
    }
    save_checkpoint(path, untrained_agent("objectnav-tiny").state_dict(), meta)
    return path


def _improve(*args: str) -> int:
    from ask4help.cli.app import main

    try:
        main(["improve", *args])
    except SystemExit as e:
        return e.code or 0
    return 0


KILLED = ("--rounds", "1", "--no-oracle", "--measure-episodes", "16")  # the kill-and-resume runs: smaller


@pytest.fixture(scope="module")
def kill_reference(tmp_path_factory, tiny_agent):
    out = tmp_path_factory.mktemp("improve-kill") / "run"
    assert _improve(*TINY, *KILLED, "--agent", str(tiny_agent), "--out", str(out)) == 0
    return out


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory, tiny_agent):
    out = tmp_path_factory.mktemp("improve") / "run"
    assert _improve(*TINY, "--agent", str(tiny_agent), "--rounds", "2", "--out", str(out)) == 0
    return out


@pytest.mark.slow
def test_rounds_write_data_change_the_agent_and_refit_the_asker(reference_run):
    from ask4help.checkpoint import read_checkpoint_meta

    out = reference_run
    rounds = json.loads((out / "rounds.json").read_text())
    assert [r["round"] for r in rounds] == [0, 1, 2]
    keys = {"round", "agent", "policy", "agent_success_val", "agent_success_test", "help_at_90_test",
            "help_at_95_test", "oracle_help_at_95_test", "labels", "target_met_test"}  # fmt: skip
    assert all(keys <= set(r) for r in rounds)
    assert rounds[0]["labels"] == 0 < rounds[1]["labels"] < rounds[2]["labels"]
    # the agent alone gets better from the help (the mean of val and test, 64 episodes each): measured
    # +0.16 to +0.23 over seeds 0-4 with these settings (docs/findings/learning-from-help.md)
    alone = [(r["agent_success_val"] + r["agent_success_test"]) / 2 for r in rounds]
    assert alone[2] >= alone[0] + 0.06, alone
    assert (out / "data" / "round_01.parquet").exists() and (out / "data" / "round_02.parquet").exists()
    assert (out / "help_over_rounds.png").stat().st_size > 5000 and "| 2 |" in (out / "report.md").read_text()
    assert "\n2 rounds of 24 train-agent episodes" in (out / "report.md").read_text()
    digests = _files(out)
    assert len({digests[f"round_{r:02d}/agent.safetensors"] for r in range(3)}) == 3  # the agent changed each round
    assert len({digests[f"round_{r:02d}/policy.safetensors"] for r in range(3)}) == 3  # and the asker
    for r in range(3):  # each round's asker was re-fitted for the round's agent, and calibrated for both
        from ask4help.agents.base import weights_checksum
        from ask4help.agents.registry import load_agent

        task = get_task("objectnav-tiny")
        agent = load_agent(out / f"round_{r:02d}/agent.safetensors", task, task.env("val"))
        meta = read_checkpoint_meta(out / f"round_{r:02d}/policy.safetensors")
        calibration = json.loads((out / f"round_{r:02d}/policy.calibration.json").read_text())
        assert meta["extra"]["agent_checksum"] == weights_checksum(agent) == calibration["agent_checksum"]
        if r > 0:
            assert meta["extra"]["init_from"] == str(out / f"round_{r - 1:02d}/policy.safetensors")
    data = read_round(out / "data" / "round_02.parquet", "objectnav-tiny")
    first = load_agent(
        out / "round_01/agent.safetensors", get_task("objectnav-tiny"), get_task("objectnav-tiny").env("val")
    )
    from ask4help.agents.base import weights_checksum

    assert {e.round for e in data} == {2}
    import pyarrow.parquet as pq

    table = pq.read_table(out / "data" / "round_02.parquet")
    assert set(table.column("agent_checksum").to_pylist()) == {weights_checksum(first)}  # deployed by round 1's agent


@pytest.mark.slow
@pytest.mark.parametrize("phase", ["deploy", "finetune", "refit", "calibrate", "measure"])
def test_resume_after_a_kill_in_each_phase_gives_the_same_files(
    tmp_path, kill_reference, tiny_agent, phase, monkeypatch
):
    from ask4help.improve import phases

    name = {"refit": "refit_asker", "calibrate": "calibrate_asker"}.get(phase, phase)
    real, calls = getattr(phases, name), []
    out = tmp_path / "run"

    def killed(*args, **kwargs):  # the process dies in round 1's phase, before the phase's file is written
        calls.append(1)
        if len(calls) == (1 if phase in ("deploy", "finetune") else 2):  # round 0 refits, calibrates, measures too
            if phase == "refit":  # with a partial PPO run left behind
                (out / "round_01" / "asker").mkdir(parents=True)
                (out / "round_01" / "asker" / "partial").write_text("x")
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(phases, name, killed)
    assert _improve(*TINY, *KILLED, "--agent", str(tiny_agent), "--out", str(out)) == 130  # interrupted
    monkeypatch.setattr(phases, name, real)
    assert not (out / "round_01" / "round.json").exists()  # the report has the finished round 0 only
    assert [row["round"] for row in json.loads((out / "rounds.json").read_text())] == [0]
    assert "\nrounds 0-0 (of 1) of 24 train-agent episodes" in (out / "report.md").read_text()
    started = json.loads((out / "improve.json").read_text())
    before = json.loads((out / "round_01" / "seconds.json").read_text()) if phase != "deploy" else {}
    assert _improve("--resume", str(out), "--no-progress") == 0
    assert _files(out) == _files(kill_reference)
    seconds = json.loads((out / "round_01" / "round.json").read_text())["seconds"]  # both processes' phases
    assert set(seconds) == {"deploy", "finetune", "refit", "calibrate", "measure"}
    assert {k: seconds[k] for k in before} == before
    run = json.loads((out / "improve.json").read_text())  # the command that started it, and the resume
    assert run["command"] == started["command"] and len(run["resumes"]) == 1 and "resumes" not in started


@pytest.mark.slow
def test_resume_refuses_a_changed_file_and_other_flags(tmp_path, reference_run, run_cli):
    import shutil

    out = tmp_path / "run"
    shutil.copytree(reference_run, out)
    code, _, err = run_cli("improve", "--resume", str(out), "--episodes-per-round", "7")
    assert code != 0 and "--episodes-per-round 7 (the run's: 24)" in err and len(err.strip().splitlines()) == 1
    code, _, err = run_cli("improve", "--resume", str(out), "--agent", "x.safetensors")
    assert code != 0 and "leave them out" in err
    with open(out / "round_01" / "agent.safetensors", "ab") as f:
        f.write(b"\0")
    code, _, err = run_cli("improve", "--resume", str(out))
    assert (
        code != 0 and "round 1's round_01/agent.safetensors is changed" in err and len(err.strip().splitlines()) == 1
    )


def test_bad_input_is_one_line(run_cli, tmp_path):
    for args, says in (
        (("--deploy-split", "val"), "never calib, val or test"),
        (("--asker", "random"), "--asker"),
        (("--target-success", "0.9", "--max-help", "0.1"), "not both"),
        (("--deploy-split", "nowhere"), "nowhere"),
    ):
        code, _, err = run_cli("improve", "--out", str(tmp_path / "x"), *args)
        assert code != 0 and says in err and len(err.strip().splitlines()) == 1, (args, err)
    code, _, err = run_cli("improve", "--resume", str(tmp_path))
    assert code != 0 and "improve.json" in err


@pytest.mark.slow
def test_from_trials_learns_from_simulated_participants(tmp_path, run_cli):
    """Two simulated participants (the human tests' WebSocket client) answer every help request of a study
    on training episodes; ``improve --from-trials`` makes round 1's data of their help, and refuses a study
    on val in one line."""
    import asyncio
    import dataclasses

    from ask4help.human.db import TrialDB

    from human_server import LiveServer, make_study, play

    study = make_study(2)
    full = get_task("objectnav").episodes("train-agent")
    train = dataclasses.replace(
        study, split="train-agent", episodes=[full[0], full[5]], episode_refs=[{"list_index": 0}, {"list_index": 5}]
    )
    db = tmp_path / "trials.sqlite"
    with LiveServer(train, db) as live:

        async def everyone():
            return await asyncio.gather(play(live, "ann"), play(live, "bob"))

        assert all(s["finished"] for s in asyncio.run(everyone()))
    trials = TrialDB(db, create=False)
    person_steps = sum(s["who"] == "expert" for s in trials.steps())
    trials.close()
    assert person_steps > 0
    out = tmp_path / "run"
    small = ("--asker-steps", "2048", "--calibration-episodes", "8", "--measure-episodes", "8", "--no-thresholds")
    code, _, err = run_cli(
        "improve", "--from-trials", str(db), *small, "--no-oracle", "--target-success", "0.5", "--rounds", "1",
        "--out", str(out), "--no-progress",
    )  # fmt: skip
    assert code == 0, err
    data = read_round(out / "data" / "round_01.parquet", "objectnav")
    assert len(data) == 4 and {e.source for e in data} == {"human"} and {e.split for e in data} == {"train-agent"}
    assert sum(e.labels for e in data) == person_steps
    assert json.loads((out / "rounds.json").read_text())[1]["labels"] == person_steps

    val_db = tmp_path / "val.sqlite"
    with LiveServer(study, val_db) as live:
        assert asyncio.run(play(live, "cy"))["finished"]
    code, _, err = run_cli("improve", "--from-trials", str(val_db), *small, "--out", str(tmp_path / "v"))
    assert code != 0 and "trials on val" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_the_naive_helper_loop_deploys_naive_helper_at_the_picks_help(tmp_path, tiny_agent):
    """``--asker nh``: the same rounds with Naive Helper asking, p = the help of the previous round's pick on val."""
    out = tmp_path / "nh"
    assert (
        _improve(*TINY, "--agent", str(tiny_agent), "--rounds", "1", "--asker", "nh", "--no-oracle", "--out", str(out))
        == 0
    )
    import pyarrow.parquet as pq

    table = pq.read_table(out / "data" / "round_01.parquet")
    assert set(table.column("source").to_pylist()) == {"nh"} and set(table.column("policy_checksum").to_pylist()) == {
        ""
    }
    p = json.loads((out / "round_00" / "measure.json").read_text())["val"]["pick"]["expert_proportion"]
    data = read_round(out / "data" / "round_01.parquet", "objectnav-tiny")
    help_ = sum(e.labels for e in data) / sum(e.length for e in data)
    assert abs(help_ - p) < 0.1, (help_, p)  # Naive Helper's coin at p, over about a thousand steps
    assert json.loads((out / "round_01" / "round.json").read_text()).get("deploy_drift") is None


@pytest.mark.slow
def test_a_policy_that_reads_a_success_predictor_has_it_refitted_each_round(tmp_path, tiny_agent, run_cli):
    """Round 0's predictor is the given one; round 1 re-fits it for the fine-tuned agent with its recipe
    (on train-ask), then re-fits the asker reading the new one; a missing or needless
    --success-predictor is one line, before any work."""
    from safetensors.torch import load_file

    from ask4help.agents.base import weights_checksum
    from ask4help.checkpoint import read_checkpoint_meta
    from ask4help.improve.phases import RoundFiles
    from ask4help.improve.run import _reload_agent

    pred = tmp_path / "predictor.safetensors"
    code, _, err = run_cli(
        "train-success-predictor", "--task", "objectnav-tiny", "--agent", str(tiny_agent), "--out", str(pred),
        "--episodes", "32", "--epochs", "2", "--val-episodes", "8",
    )  # fmt: skip
    assert code == 0, err
    code, _, err = run_cli(
        "train", "--task", "objectnav-tiny", "--agent", str(tiny_agent), "--success-predictor", str(pred),
        "--steps", "2048", "--out", str(tmp_path / "asker"), "--no-progress",
    )  # fmt: skip
    assert code == 0, err
    policy = tmp_path / "asker" / "model.safetensors"
    T = (*TINY, "--agent", str(tiny_agent), "--rounds", "1", "--no-oracle", "--measure-episodes", "16")

    code, _, err = run_cli("improve", *T, "--policy", str(policy), "--out", str(tmp_path / "no"))
    assert code != 0 and "--success-predictor" in err and len(err.strip().splitlines()) == 1, err
    code, _, err = run_cli("improve", *T, "--success-predictor", str(pred), "--out", str(tmp_path / "needless"))
    assert code != 0 and "reads none" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "no").exists() and not (tmp_path / "needless").exists()

    out = tmp_path / "run"
    assert _improve(*T, "--policy", str(policy), "--success-predictor", str(pred), "--out", str(out)) == 0
    zero, one = RoundFiles(out, 0), RoundFiles(out, 1)
    assert zero.predictor.read_bytes() == pred.read_bytes()
    task = get_task("objectnav-tiny")
    agent1 = _reload_agent(task, one)
    meta = read_checkpoint_meta(one.predictor)
    assert meta["extra"]["agent_checksum"] == weights_checksum(agent1)  # reads the new agent's beliefs
    assert meta["extra"]["train_config"]["episodes"] == 32 and meta["extra"]["train_config"]["seed"] == 1
    old, new = load_file(zero.predictor), load_file(one.predictor)
    assert any(not (old[k] == new[k]).all() for k in old)
    from ask4help.help.success_predictor import load_success_predictor

    refitted = load_success_predictor(one.predictor, task.name, agent1.belief_size, agent1)
    asker = read_checkpoint_meta(one.policy)["extra"]
    assert asker["success_predictor"] == str(one.predictor)  # the re-fitted asker reads the re-fitted predictor
    assert asker["success_predictor_checksum"] == weights_checksum(refitted)
    record = json.loads(one.done.read_text())
    assert "round_01/success_predictor.safetensors" in record["sha256"]
    assert json.loads(one.calibration.read_text())["agent_checksum"] == weights_checksum(agent1)
    assert json.loads(one.measure.read_text())["val"]["pick"]


@pytest.mark.slow
def test_a_fresh_asker_refit_starts_from_new_weights_with_the_previous_recipe(
    tmp_path, tiny_agent, kill_reference, run_cli
):
    """``--asker-init fresh``: round 1's agent is the warm run's (the same data and fine-tuning), its
    asker is trained from scratch (no init_from) with round 0's setup, and differs from the warm one."""
    from safetensors.torch import load_file

    from ask4help.checkpoint import read_checkpoint_meta

    out = tmp_path / "fresh"
    assert _improve(*TINY, *KILLED, "--agent", str(tiny_agent), "--asker-init", "fresh", "--out", str(out)) == 0
    fresh, warm = _files(out), _files(kill_reference)
    assert fresh["round_01/agent.safetensors"] == warm["round_01/agent.safetensors"]
    assert fresh["round_01/policy.safetensors"] != warm["round_01/policy.safetensors"]
    metas = [read_checkpoint_meta(d / "round_01" / "policy.safetensors") for d in (out, kill_reference)]
    assert metas[0]["extra"]["init_from"] == "" and metas[1]["extra"]["init_from"].endswith(
        "round_00/policy.safetensors"
    )
    assert metas[0]["model_config"]["help_setup"] == metas[1]["model_config"]["help_setup"]
    assert (
        load_file(out / "round_01" / "policy.safetensors").keys()
        == load_file(kill_reference / "round_01" / "policy.safetensors").keys()
    )
    code, _, err = run_cli("improve", "--asker-init", "cold", "--out", str(tmp_path / "bad"))
    assert code != 0 and "--asker-init" in err and "warm, fresh" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_no_asker_overlap_refits_on_policy_and_old_runs_resolve_to_overlap(
    tmp_path, tiny_agent, kill_reference, run_cli
):
    """``--no-asker-overlap``: every asker the run trains (round 0's too, on a task that ships none)
    runs PPO without overlapped rollouts (its run's config says so, otherwise the overlapped run's)
    and so differs; the run records the setting, a resume that changes it is refused, and a run
    recorded before the setting existed resolves to the overlap it ran with."""
    from ask4help.improve.run import RUN_FILE, load_run

    out = tmp_path / "on-policy"
    assert _improve(*TINY, *KILLED, "--agent", str(tiny_agent), "--no-asker-overlap", "--out", str(out)) == 0
    on_policy, overlapped = _files(out), _files(kill_reference)
    for r in (0, 1):
        assert on_policy[f"round_0{r}/policy.safetensors"] != overlapped[f"round_0{r}/policy.safetensors"]
        ppo = [
            json.loads((d / f"round_0{r}" / "asker" / "config.json").read_text())["ppo"] for d in (out, kill_reference)
        ]
        assert (ppo[0]["overlap"], ppo[1]["overlap"]) == (False, True)
        assert {k: v for k, v in ppo[0].items() if k != "overlap"} == {
            k: v for k, v in ppo[1].items() if k != "overlap"
        }
    assert load_run(out)[0].asker_overlap is False and load_run(kill_reference)[0].asker_overlap is True

    code, _, err = run_cli("improve", "--resume", str(out), "--asker-overlap")
    assert code != 0 and "--asker-overlap True (the run's: False)" in err and len(err.strip().splitlines()) == 1
    old = tmp_path / "old"
    old.mkdir()
    saved = json.loads((out / RUN_FILE).read_text())
    del saved["config"]["asker_overlap"]
    (old / RUN_FILE).write_text(json.dumps(saved))
    assert load_run(old)[0].asker_overlap is True


CANDIDATES = ("--asker-candidates", "2")


@pytest.mark.slow
def test_asker_candidates_keep_the_best_on_calib_and_resume_without_refitting_one(
    tmp_path, kill_reference, tiny_agent, monkeypatch, run_cli
):
    """``--asker-candidates 2``: two re-fits of round 1's asker (seeds 1 and 1001), each calibrated on
    calib; the round keeps the one whose calibration needs the least help for --target-success.
    Killed while re-fitting the second, the resumed run keeps the first and re-fits only the second.
    Candidate 0 is the one-candidate run's re-fit; the kept files are the chosen candidate's."""
    from ask4help.improve import phases

    real, calls = phases.refit_asker, []
    out = tmp_path / "run"

    def killed(*args, **kwargs):  # round 0 trains objectnav-tiny's asker, round 1 its two candidates
        calls.append(kwargs.get("candidate", 0))
        if len(calls) == 3:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(phases, "refit_asker", killed)
    assert _improve(*TINY, *KILLED, *CANDIDATES, "--agent", str(tiny_agent), "--out", str(out)) == 130
    one = out / "round_01"
    assert calls == [0, 0, 1] and (one / "candidate_0.calibration.json").exists()
    assert not (one / "policy.safetensors").exists()
    calls.clear()

    def counted(*args, **kwargs):
        calls.append(kwargs.get("candidate", 0))
        return real(*args, **kwargs)

    monkeypatch.setattr(phases, "refit_asker", counted)
    assert _improve("--resume", str(out), "--no-progress") == 0
    assert calls == [1]  # candidate 0 kept, candidate 1 re-fitted from the start

    record = json.loads((one / "candidates.json").read_text())
    assert [c["seed"] for c in record["candidates"]] == [1, 1001]
    calibrations = [json.loads((one / f"candidate_{k}.calibration.json").read_text()) for k in (0, 1)]
    assert [c["help_for_target"] for c in record["candidates"]] == [
        phases.help_at(c["configs"], 0.3) for c in calibrations
    ]
    scores = [phases.candidate_score(c, replace(ImproveConfig(), target_success=0.3)) for c in calibrations]
    chosen = record["chosen"]
    assert chosen == min((0, 1), key=lambda k: scores[k])
    assert (one / "policy.safetensors").read_bytes() == (one / f"candidate_{chosen}.safetensors").read_bytes()
    assert (one / "policy.calibration.json").read_bytes() == (
        one / f"candidate_{chosen}.calibration.json"
    ).read_bytes()
    digests, single = _files(out), _files(kill_reference)
    assert json.loads((one / "round.json").read_text())["asker_candidates"] == record
    assert "round_01/candidates.json" in digests
    assert digests["round_01/agent.safetensors"] == single["round_01/agent.safetensors"]
    c0 = _tensor_digest(one / "candidate_0.safetensors")  # the one-candidate run's asker, tensor for tensor
    assert c0 == single["round_01/policy.safetensors"] != _tensor_digest(one / "candidate_1.safetensors")
    code, _, err = run_cli("improve", "--asker-candidates", "0", "--out", str(tmp_path / "bad"))
    assert code != 0 and "--asker-candidates" in err and len(err.strip().splitlines()) == 1


@pytest.mark.slow
def test_the_thresholds_benchmark_calibrates_an_asker_apart_as_the_loop_does(tmp_path, kill_reference):
    """``benchmarks/improve_thresholds.py --policy P --calib FILE --calib-only`` calibrates an asker
    trained apart as the loop calibrates its own (the same file, byte for byte, for the round's own
    asker), records the help each level needs on calib, reads FILE back when it is that asker's,
    and refuses, in one line, a FILE of another asker."""
    import subprocess
    import sys

    script = Path(__file__).resolve().parents[1] / "benchmarks" / "improve_thresholds.py"
    one = kill_reference / "round_01"

    def bench(calib: Path, out: Path):
        args = ["--run", str(kill_reference), "--rounds", "1", "--policy", str(one / "policy.safetensors")]
        args += ["--calib", str(calib), "--calib-only", "--workers", "1", "--out", str(out)]
        return subprocess.run([sys.executable, str(script), *args], capture_output=True, text=True, timeout=300)

    calib, out = tmp_path / "apart.calibration.json", tmp_path / "apart.measure.json"
    done = bench(calib, out)
    assert done.returncode == 0, done.stderr
    loops = (one / "policy.calibration.json").read_bytes()
    assert calib.read_bytes() == loops
    record = json.loads(out.read_text())["round_01"]
    levels = ImproveConfig().levels
    expected = {f"{lv:g}": help_at(json.loads(loops)["configs"], lv) for lv in levels}
    assert record["calib"] == {"episodes": 32, "help_at": expected} and "val" not in record
    calib.write_bytes((kill_reference / "round_00" / "policy.calibration.json").read_bytes())
    refused = bench(calib, tmp_path / "other.json")
    assert refused.returncode != 0 and "another asker or agent" in refused.stderr
    assert len(refused.stderr.strip().splitlines()) == 1 and not (tmp_path / "other.json").exists()
