"""Overlapped rollouts (``PPOConfig.overlap``, ``train --overlap``): the rollout runs in a forked
process with one update of policy lag; it learns, it is deterministic, it resumes exactly (toy envs
and the batched help loops), and its failures are one clear error."""

from __future__ import annotations

import json
import os
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).parent))

from ask4help.checkpoint import load_checkpoint  # noqa: E402
from ask4help.errors import Ask4HelpError  # noqa: E402
from ask4help.rl import latest_checkpoint  # noqa: E402
from ask4help.rl.overlap import RolloutProcessError  # noqa: E402
from ask4help.rl.ppo import Placement, PPOConfig, PPOTrainer  # noqa: E402
from ask4help.rl.torch_helpers import seed_everything  # noqa: E402

from toy_envs import MemoryEnv, TinyGRUPolicy, killed_copy, make_vec, policy_weights, same_weights  # noqa: E402

MODES = ["NextStep", "SameStep"]


def _trainer(seed=0, mode="NextStep", out_dir=None, env_fn=None, init_seed=None, **over):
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
        overlap=True,
    )
    kw.update(over)
    cfg = PPOConfig(**kw)
    seed_everything(seed if init_seed is None else init_seed)
    policy = TinyGRUPolicy({"cue": 4, "last": 2}, 3)
    envs = make_vec(env_fn or (lambda: MemoryEnv(num_cues=3, min_len=3, max_len=6)), cfg.num_envs, mode)
    return PPOTrainer(policy, envs, cfg, out_dir=out_dir, run_metadata={"kind": "agent", "task": "toy-memory"})


@pytest.mark.slow
def test_overlap_learns_memory_task():
    """The memory task of test_ppo (cue at t=0, asked 2..5 steps later; memoryless 1/3), trained with
    overlapped rollouts. Success over the last 100 training episodes, measured (25k steps, seeds
    0..5): NextStep 1.0 0.95 0.99 0.98 0.99 0.99, SameStep 0.99 0.99 1.0 0.99 0.99 0.99 (min 0.95).
    The bar, 0.75 (the sequential test's), is far below every seed and far above the memoryless 1/3."""
    tr = _trainer()
    stats = tr.train(progress=False)
    tr.close()
    assert stats["episode/success"] > 0.75, stats
    assert tr.global_step == tr.cfg.num_updates() * tr.cfg.batch_size()


@pytest.mark.slow
def test_rollouts_run_in_another_process_and_the_trainer_gets_their_state_back():
    """The rollouts are collected in a forked process (the PIDs they ran in), the trainer's episode
    window counts every episode they finished, and after ``train`` the trainer holds the rollout
    side's state (global step, envs' next observation) again."""
    pids = []

    class Recording(MemoryEnv):
        def step(self, action):
            pids.append(os.getpid())
            return super().step(action)

    tr = _trainer(total_steps=4 * 16 * 16, env_fn=lambda: Recording(3, 3, 6))
    seq = _trainer(total_steps=4 * 16 * 16, overlap=False)
    stats, seq_stats = tr.train(progress=False), seq.train(progress=False)
    assert pids == [], "the trainer's own envs stepped: the rollouts did not run elsewhere"
    assert tr.global_step == seq.global_step == 4 * 16 * 16
    # same envs, same seeds, different policies in flight: both saw about 4*16*16 / 4.5 episodes
    assert abs(stats["episode/count"] - seq_stats["episode/count"]) < 60, (stats, seq_stats)
    assert tr.state.window.episodes == stats["episode/count"] > 150
    # the trainer's envs were set to the rollout process's: stepping them now continues its episodes
    obs = tr.state.rollout.next_obs
    assert obs is not None and set(obs) == {"cue", "last"}
    tr.close(), seq.close()


@pytest.mark.slow
def test_overlap_is_deterministic_and_not_the_sequential_run():
    kw = dict(total_steps=6 * 4 * 8, num_envs=4, num_steps=8)
    a, b, s = _trainer(seed=3, **kw), _trainer(seed=3, **kw), _trainer(seed=3, overlap=False, **kw)
    for t in (a, b, s):
        t.train(progress=False)
    wa, wb, ws = policy_weights(a), policy_weights(b), policy_weights(s)
    assert same_weights(wa, wb)
    assert not same_weights(wa, ws)  # one update of lag changes the run
    for t in (a, b, s):
        t.close()


@pytest.mark.slow
@pytest.mark.parametrize("mode", MODES)
def test_overlap_kill_and_resume_equals_uninterrupted(tmp_path, mode):
    kw = dict(total_steps=8 * 4 * 6, num_envs=4, num_steps=6, checkpoint_every=3 * 4 * 6)

    def make(init_seed, out):  # the run's seed is 3; init_seed gives the policy's initial weights
        return _trainer(seed=3, init_seed=init_seed, mode=mode, out_dir=out, env_fn=lambda: MemoryEnv(3, 2, 5), **kw)

    full = make(3, tmp_path / "full")
    full_stats = full.train(progress=False)
    killed = make(3, tmp_path / "killed")
    killed.train(progress=False, until_update=5)  # checkpoint at update 3, then "killed" mid-pipeline
    ckpt = latest_checkpoint(tmp_path / "killed")
    assert ckpt is not None and ckpt.name == f"step_{3 * 4 * 6:012d}"
    state, _ = load_checkpoint(ckpt / "trainer_state.safetensors")
    assert "rng/update" in state  # the update's own generator
    resumed = make(99, tmp_path / "killed")  # other initial weights: they must come from the checkpoint
    assert resumed.resume() == ckpt and resumed.update == 3
    resumed_stats = resumed.train(progress=False)
    wf, wr = policy_weights(full), policy_weights(resumed)
    assert same_weights(wf, wr)
    assert full.state.window.state() == resumed.state.window.state()
    assert {k: v for k, v in full_stats.items() if k != "perf/fps"} == {
        k: v for k, v in resumed_stats.items() if k != "perf/fps"
    }
    for t in (full, killed, resumed):
        t.close()


class _Broken(MemoryEnv):
    def step(self, action):
        if self.t == 2:
            raise ValueError("the simulator lost its scene")
        return super().step(action)


def test_a_failing_rollout_is_one_clear_error():
    tr = _trainer(total_steps=4 * 4 * 8, num_envs=4, num_steps=8, env_fn=lambda: _Broken(3, 4, 6))
    with pytest.raises(
        RolloutProcessError, match="rollout process failed: ValueError: the simulator lost its scene"
    ) as info:
        tr.train(progress=False)
    assert "\n" not in str(info.value)  # one line; the rollout process printed its traceback
    tr.close()


def test_a_killed_rollout_process_is_one_clear_error():
    class Dying(MemoryEnv):
        def step(self, action):
            os._exit(3)  # the rollout process dies without a word (out of memory, say)

    tr = _trainer(total_steps=4 * 4 * 8, num_envs=4, num_steps=8, env_fn=lambda: Dying(3, 4, 6))
    with pytest.raises(RolloutProcessError, match=r"the rollout process died \(exit code 3\)"):
        tr.train(progress=False)
    tr.close()


def test_overlap_on_a_gpu_is_refused():
    with pytest.raises(Ask4HelpError, match="overlapped rollouts run in a forked CPU process; the policy is on meta"):
        PPOTrainer(
            TinyGRUPolicy({"cue": 4, "last": 2}, 3),
            make_vec(lambda: MemoryEnv(3, 3, 6), 4),
            PPOConfig(total_steps=64, num_envs=4, num_steps=8, overlap=True),
            placement=Placement(device="meta"),
        )


@pytest.mark.slow
@pytest.mark.parametrize("task", ["objectnav-tiny", "rearrangement-tiny"])
def test_train_cli_overlap_records_it_and_resumes_exactly(tmp_path, run_cli, agent_checkpoint, task):
    """`ask4help train --overlap` on the batched help loops (engine state, the frozen agent's
    feature cache and expert memory in the rollout process): recorded in the run, and a run killed
    after its first checkpoint resumes to the very weights of the uninterrupted run; a resume that
    says --no-overlap is refused."""
    agent = agent_checkpoint(task)
    full = tmp_path / "full"
    code, _, err = run_cli(
        "train",
        "--task",
        task,
        "--agent",
        str(agent),
        "--steps",
        "1024",
        "--envs",
        "4",
        "--checkpoint-every",
        "512",
        "--overlap",
        "--no-progress",
        "--out",
        str(full),
    )
    assert code == 0, err
    assert json.loads((full / "config.json").read_text())["ppo"]["overlap"] is True
    cut = killed_copy(full, tmp_path / "cut", 512)
    code, _, err = run_cli("train", "--resume", str(cut), "--no-overlap", "--no-progress")
    assert code == 2 and "--no-overlap" not in err and "--overlap off (the run's ppo.overlap: True)" in err, err
    assert len(err.strip().splitlines()) == 1, err
    code, _, err = run_cli("train", "--resume", str(cut), "--no-progress")
    assert code == 0, err
    assert same_weights(full / "model.safetensors", cut / "model.safetensors")


def test_train_cli_overlap_with_cuda_is_one_line(run_cli, tmp_path):
    code, _, err = run_cli(
        "train", "--task", "objectnav-tiny", "--out", str(tmp_path / "x"), "--overlap", "--device", "cuda"
    )
    assert code == 2 and len(err.strip().splitlines()) == 1, err
    assert ("--overlap forks a CPU rollout process" in err) or ("CUDA is not available" in err), err
    assert not (tmp_path / "x").exists()


@pytest.mark.slow
def test_train_agent_cli_overlap_is_recorded_and_refused_for_dagger(tmp_path, run_cli):
    run = tmp_path / "agent"
    code, _, err = run_cli(
        "train-agent",
        "--task",
        "objectnav-tiny",
        "--steps",
        "1024",
        "--envs",
        "4",
        "--overlap",
        "--no-progress",
        "--out",
        str(run),
    )
    assert code == 0, err
    assert json.loads((run / "config.json").read_text())["ppo"]["overlap"] is True
    assert (run / "model.safetensors").exists()
    code, _, err = run_cli(
        "train-agent", "--task", "objectnav-tiny", "--algo", "dagger", "--overlap", "--out", str(tmp_path / "d")
    )
    assert code == 2 and "--overlap is an --algo ppo option" in err and len(err.strip().splitlines()) == 1, err
    assert not (tmp_path / "d").exists()


@pytest.mark.slow
def test_train_calls_continue_in_one_rollout_process_and_close_stops_it(tmp_path):
    """A run cut into ``train(until_update=...)`` calls keeps its rollout process (so envs that cannot
    save their state continue too); cut where it checkpoints (the pipeline drains there either way)
    it ends with the weights of one call. ``close`` stops the process."""
    kw = dict(total_steps=6 * 4 * 8, num_envs=4, num_steps=8, seed=5, checkpoint_every=2 * 4 * 8)
    cut, whole = _trainer(out_dir=tmp_path / "cut", **kw), _trainer(out_dir=tmp_path / "whole", **kw)
    cut.train(progress=False, until_update=2)
    proc = cut._rollout_process.proc
    cut.train(progress=False, until_update=4)
    cut.train(progress=False)
    assert cut._rollout_process.proc is proc and proc.is_alive()
    whole.train(progress=False)
    wc, ww = policy_weights(cut), policy_weights(whole)
    assert same_weights(wc, ww)
    cut.close(), whole.close()
    assert cut._rollout_process is None and not proc.is_alive()
