"""DD-PPO on 2 CPU ranks (gloo, localhost): gradient all-reduce, identical weights, rank-0-only
files, per-rank state files and exact resume.

One ``torch.multiprocessing.spawn`` (module fixture) runs every distributed scenario; each rank
saves what it saw with ``torch.save`` and the tests compare the ranks' results.
"""

from __future__ import annotations

import datetime
import os
import socket
import sys
from pathlib import Path

import pytest
import torch
import torch.multiprocessing as mp
from torch import nn

sys.path.insert(0, str(Path(__file__).parent))

from ask4help.checkpoint import load_checkpoint  # noqa: E402
from ask4help.errors import Ask4HelpError, CheckpointError  # noqa: E402
from ask4help.rl.buffer import group_normalized, masked_moments  # noqa: E402
from ask4help.rl.collective import Local, TorchDistributed  # noqa: E402
from ask4help.rl.distributed import DistContext, cleanup, init_distributed, make_trainer  # noqa: E402
from ask4help.rl.ppo import PPOConfig, PPOTrainer  # noqa: E402
from ask4help.rl.ppo_loss import minibatch_loss  # noqa: E402
from ask4help.rl.run_dir import latest_complete_checkpoint, rank_state_file  # noqa: E402
from ask4help.rl.torch_helpers import seed_everything  # noqa: E402

from toy_envs import MemoryEnv, TinyGRUPolicy, make_vec, policy_weights, problem, same_weights, untrained_agent  # noqa: E402

WORLD = 2
NUM_ENVS, NUM_STEPS, UPDATES = 4, 6, 6
BATCH = NUM_ENVS * NUM_STEPS * WORLD


def _cfg(**over) -> PPOConfig:
    kw = dict(
        total_steps=UPDATES * BATCH,
        num_envs=NUM_ENVS,
        num_steps=NUM_STEPS,
        lr=1e-3,
        num_minibatches=2,
        update_epochs=2,
        log_every=0,
        checkpoint_every=2 * BATCH,
        seed=5,
        torch_threads=1,
    )
    kw.update(over)
    return PPOConfig(**kw)


def _trainer(ctx: DistContext, init_seed: int, out_dir, **over) -> PPOTrainer:
    seed_everything(init_seed)  # different per rank below: the broadcast must make them equal
    policy = TinyGRUPolicy({"cue": 4, "last": 2}, 3, hidden=16)
    envs = make_vec(lambda: MemoryEnv(3, 2, 5), NUM_ENVS)
    return make_trainer(
        ctx, policy, envs, _cfg(**over), out_dir=out_dir, run_metadata={"kind": "agent", "task": "toy-memory"}
    )


def _optim(tr) -> dict:
    return {(i, k): v.clone() for i, st in tr.optimizer.state_dict()["state"].items() for k, v in st.items()}


def _no_fps(stats: dict) -> dict:
    return {k: v for k, v in stats.items() if k != "perf/fps"}


def _adv_batch():
    """One (T=5, B=12) advantage batch with a mask and 3 groups; rank r holds envs 6r..6r+5."""
    g = torch.Generator().manual_seed(0)
    x = torch.randn(5, 12, generator=g) * torch.arange(1, 13)  # the halves differ in scale
    mask = torch.rand(5, 12, generator=g) > 0.2
    groups = torch.randint(0, 3, (5, 12), generator=g)
    return x, mask, groups


# --------------------------------------------------------------------------- the rank program
def _scenarios(ctx: DistContext, tmp: Path) -> dict:
    r = ctx.rank
    res: dict = {}

    # 1. broadcast at construction + gradient all-reduce (+ a param used by rank 0 only, and one
    #    nobody uses)
    tr = _trainer(ctx, init_seed=100 + r, out_dir=None)
    assert isinstance(tr.collective, TorchDistributed)
    res["env_seed"] = tr.env_seed
    res["init"] = policy_weights(tr)
    only0, unused = nn.Parameter(torch.zeros(3)), nn.Parameter(torch.zeros(2))
    params = tr.params + [only0, unused]
    buf = tr.collect_rollout()
    loss, _ = minibatch_loss(tr.policy, buf, torch.arange(NUM_ENVS), tr.cfg, tr.collective.all_sum)
    if r == 0:
        loss = loss + (only0 * torch.tensor([1.0, 2.0, 3.0])).sum()
    for p in params:
        p.grad = None
    loss.backward()
    res["local_grads"] = [None if p.grad is None else p.grad.clone() for p in params]
    tr.collective.reduce_gradients(params)
    res["reduced_grads"] = [None if p.grad is None else p.grad.clone() for p in params]
    res["mean_kl"] = tr.collective.mean(float(r + 1))
    # global advantage statistics: each rank's half of one batch, normalised with the whole batch's
    x, mask, groups = _adv_batch()
    half = slice(r * 6, (r + 1) * 6)
    res["moments"] = masked_moments(x[:, half], mask[:, half], tr.collective.all_sum)
    res["group_norm"] = group_normalized(
        x[:, half], groups[:, half], mask[:, half], min_count=4, all_sum=tr.collective.all_sum, num_groups=3
    )
    tr.close()

    # 2. an uninterrupted run (rank 1 is given its own out_dir: it must never be written)
    full_dir = tmp / "full" if r == 0 else tmp / "rank1_out"
    full = _trainer(ctx, init_seed=7 + r, out_dir=full_dir)
    res["full_stats"] = full.train(progress=False)
    res["full_weights"], res["full_optim"] = policy_weights(full), _optim(full)
    res["full_window"] = full.state.window.state()
    full.close()

    # 3. killed after 3 updates (checkpoint at update 2), then resumed by fresh trainers
    killed = _trainer(ctx, init_seed=7 + r, out_dir=tmp / "killed")
    killed.train(progress=False, until_update=3)
    killed.close()
    resumed = _trainer(ctx, init_seed=999 + r, out_dir=tmp / "killed")
    res["resumed_from"] = str(resumed.resume())
    res["resumed_update"] = resumed.update
    res["resumed_stats"] = resumed.train(progress=False)
    res["resumed_weights"], res["resumed_optim"] = policy_weights(resumed), _optim(resumed)
    res["resumed_window"] = resumed.state.window.state()
    resumed.close()

    # 4. target_kl early stopping stays in lockstep (else the ranks would deadlock)
    kl = _trainer(ctx, init_seed=3, out_dir=None, target_kl=1e-4, update_epochs=4, total_steps=2 * BATCH)
    kl.train(progress=False)
    res["kl_weights"] = policy_weights(kl)
    kl.close()

    # 4b. overlapped rollouts (each rank forks its own rollout process): uninterrupted against
    #     killed after 3 updates (checkpoint at update 2) and resumed
    ov = _trainer(ctx, init_seed=7 + r, out_dir=tmp / "ov_full" if r == 0 else tmp / "ov_rank1", overlap=True)
    res["ov_full_stats"], res["ov_full_weights"] = _no_fps(ov.train(progress=False)), policy_weights(ov)
    ov.close()
    ov = _trainer(ctx, init_seed=7 + r, out_dir=tmp / "ov_killed", overlap=True)
    ov.train(progress=False, until_update=3)
    ov.close()
    ov = _trainer(ctx, init_seed=999 + r, out_dir=tmp / "ov_killed", overlap=True)
    ov.resume()
    res["ov_resumed_stats"], res["ov_resumed_weights"] = _no_fps(ov.train(progress=False)), policy_weights(ov)
    ov.close()

    # 5. Ask4Help training on the batched engine (the fast path) and on the reference engine
    res["help"] = {engine: _help_run(ctx, engine) for engine in ("batched", "reference")}
    res["help_rearrangement"] = {
        engine: _help_run(ctx, engine, "rearrangement-tiny") for engine in ("batched", "reference")
    }
    return res


def _help_run(ctx: DistContext, engine: str, task_name: str = "objectnav-tiny") -> dict:
    """A short Ask4Help DD-PPO run on a tiny task (untrained frozen agent) on one engine."""
    from ask4help.help.train import HelpSetup, help_policy_trainer
    from ask4help.tasks import get_task

    task = get_task(task_name)
    agent = untrained_agent(task_name)
    cfg = _cfg(total_steps=3 * BATCH * 4, num_steps=4 * NUM_STEPS)
    tr = help_policy_trainer(
        problem(HelpSetup(task=task.name), agent),
        cfg,
        None,
        engine=engine,
        trainer_factory=lambda *a, **k: make_trainer(ctx, *a, **k),
    )
    first_beliefs = tr.state.rollout.next_obs["beliefs"][:, :4].copy()
    stats = tr.train(progress=False)
    tr.close()
    return {
        "weights": policy_weights(tr),
        "stats": _no_fps(stats),
        "first_beliefs": first_beliefs,
        "loop": type(tr.envs.engine).__name__,
    }


def _entry(rank: int, port: int, tmp: str) -> None:
    torch.set_num_threads(1)
    os.environ.update(
        RANK=str(rank), LOCAL_RANK=str(rank), WORLD_SIZE=str(WORLD), MASTER_ADDR="127.0.0.1", MASTER_PORT=str(port)
    )
    ctx = init_distributed(backend="gloo", device="cpu", timeout=datetime.timedelta(seconds=60))
    assert ctx.is_distributed and ctx.rank == rank and ctx.world_size == WORLD
    try:
        res = _scenarios(ctx, Path(tmp))
        torch.save(res, Path(tmp) / f"result_rank{rank}.pt")
    finally:
        cleanup()


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.fixture(scope="module")
def ddp(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("ddp")
    mp.spawn(_entry, args=(_free_port(), str(tmp)), nprocs=WORLD, join=True)
    res = [torch.load(tmp / f"result_rank{r}.pt", weights_only=False) for r in range(WORLD)]
    return tmp, res


# --------------------------------------------------------------------------- tests
@pytest.mark.slow
def test_allreduced_gradient_is_mean_of_rank_gradients(ddp):
    _, res = ddp
    local = [r["local_grads"] for r in res]
    for i, (g0, g1) in enumerate(zip(*local)):
        expect = (
            None
            if g0 is None and g1 is None
            else ((g0 if g0 is not None else 0) + (g1 if g1 is not None else 0)) / WORLD
        )
        for r in range(WORLD):
            got = res[r]["reduced_grads"][i]
            if expect is None:
                assert got is None  # no rank had a gradient: stays None
            else:
                assert torch.equal(got, expect), i
    # the ranks really had different data (own env seeds), so the test means something
    assert any(not torch.equal(a, b) for a, b in zip(*local) if a is not None and b is not None)
    assert res[0]["local_grads"][-2] is not None and res[1]["local_grads"][-2] is None
    assert torch.equal(res[1]["reduced_grads"][-2], torch.tensor([0.5, 1.0, 1.5]))
    assert [r["mean_kl"] for r in res] == [1.5, 1.5]


@pytest.mark.slow
def test_advantage_statistics_are_those_of_all_ranks(ddp):
    _, res = ddp
    x, mask, groups = _adv_batch()
    mean, std = masked_moments(x, mask)
    whole = group_normalized(x, groups, mask, min_count=4)
    for r in range(WORLD):
        got_mean, got_std = res[r]["moments"]
        assert float(got_mean) == pytest.approx(float(mean), rel=1e-5)
        assert float(got_std) == pytest.approx(float(std), rel=1e-5)
        assert torch.allclose(res[r]["group_norm"], whole[:, r * 6 : (r + 1) * 6], atol=1e-5)
    # one rank's own statistics are not the run's (the test can fail)
    own_mean, _ = masked_moments(x[:, :6], mask[:, :6])
    assert abs(float(own_mean) - float(mean)) > 1e-3


@pytest.mark.slow
def test_broadcast_and_per_rank_env_seeds(ddp):
    _, res = ddp
    w0, w1 = res[0]["init"], res[1]["init"]
    assert same_weights(w0, w1)  # built from different seeds
    assert [r["env_seed"] for r in res] == [5, 5 + NUM_ENVS]


@pytest.mark.slow
def test_weights_bit_identical_across_ranks(ddp):
    _, res = ddp
    for key in ("full_weights", "resumed_weights", "kl_weights"):
        a, b = res[0][key], res[1][key]
        assert same_weights(a, b), key
    assert not same_weights(res[0]["full_weights"], res[0]["init"])  # it trained
    assert all(torch.equal(res[0]["full_optim"][k], res[1]["full_optim"][k]) for k in res[0]["full_optim"])


@pytest.mark.slow
def test_stats_are_global_and_identical_on_ranks(ddp):
    _, res = ddp
    s0, s1 = res[0]["full_stats"], res[1]["full_stats"]
    assert _no_fps(s0) == _no_fps(s1)
    assert s0["global_step"] == UPDATES * BATCH and s0["update"] == UPDATES
    windows = [r["full_window"] for r in res]
    assert s0["episode/count"] == sum(w["episodes"] for w in windows)
    rets = [v for w in windows for v in w["values"]["return"]]
    assert s0["episode/return"] == pytest.approx(sum(rets) / len(rets))
    assert windows[0]["values"] != windows[1]["values"]  # each rank has its own episodes


@pytest.mark.slow
def test_only_rank0_writes_and_ranks_add_state_files(ddp):
    tmp, _ = ddp
    assert not (tmp / "rank1_out").exists()
    full = tmp / "full"
    files = sorted(str(p.relative_to(full)) for p in full.rglob("*") if p.is_file())
    tb = [f for f in files if f.startswith("tb/")]
    assert len(tb) == 1  # one TensorBoard writer
    steps = [f"checkpoints/step_{u * BATCH:012d}" for u in (2, 4, 6)]
    expect = ["config.json", "model.safetensors", *tb]
    for s in steps:
        expect += [f"{s}/model.safetensors", f"{s}/trainer_state.safetensors", f"{s}/trainer_state_rank1.safetensors"]
    assert files == sorted(expect)
    st0, meta0 = load_checkpoint(full / steps[0] / "trainer_state.safetensors")
    st1, meta1 = load_checkpoint(full / steps[0] / "trainer_state_rank1.safetensors")
    assert any(k.startswith("optim/") for k in st0) and not any(k.startswith("optim/") for k in st1)
    assert (meta0["extra"]["rank"], meta1["extra"]["rank"]) == (0, 1)
    assert meta0["extra"]["world_size"] == meta1["extra"]["world_size"] == WORLD
    assert meta0["extra"]["env_states"] != meta1["extra"]["env_states"]


@pytest.mark.slow
def test_resume_under_ddp_equals_uninterrupted(ddp):
    tmp, res = ddp
    for r in res:
        assert Path(r["resumed_from"]).name == f"step_{2 * BATCH:012d}"
        assert r["resumed_update"] == 2
        assert same_weights(r["full_weights"], r["resumed_weights"])
        assert all(torch.equal(r["full_optim"][k], r["resumed_optim"][k]) for k in r["full_optim"])
        assert r["full_window"] == r["resumed_window"]
        assert _no_fps(r["full_stats"]) == _no_fps(r["resumed_stats"])


@pytest.mark.slow
def test_overlapped_rollouts_under_ddp_stay_identical_across_ranks_and_resume_exactly(ddp):
    _, res = ddp
    for r in res:
        assert same_weights(r["ov_full_weights"], r["ov_resumed_weights"])
        assert r["ov_full_stats"] == r["ov_resumed_stats"]
        assert r["ov_full_stats"]["global_step"] == UPDATES * BATCH
    w0, w1 = res[0]["ov_full_weights"], res[1]["ov_full_weights"]
    assert same_weights(w0, w1)
    assert not same_weights(w0, res[0]["full_weights"])  # the lag changes the run


# --------------------------------------------------------------------------- single process
@pytest.mark.slow
def test_help_training_on_the_batched_engine_under_ddp(ddp):
    """DD-PPO on the fast path: ranks stay bit-identical, play their own episodes, and train exactly
    the weights the reference engine trains."""
    _, res = ddp
    runs = [r["help"] for r in res]
    assert runs[0]["batched"]["loop"] == "BatchedObjectNav" and runs[0]["reference"]["loop"] == "PerEnvEngine"
    for engine in ("batched", "reference"):
        w0, w1 = runs[0][engine]["weights"], runs[1][engine]["weights"]
        assert same_weights(w0, w1)
        assert runs[0][engine]["stats"] == runs[1][engine]["stats"]
        assert runs[0][engine]["stats"]["global_step"] == 3 * BATCH * 4
    # per-rank env seeds: the ranks' first observations differ (other episodes)
    assert not torch.equal(
        torch.as_tensor(runs[0]["batched"]["first_beliefs"]), torch.as_tensor(runs[1]["batched"]["first_beliefs"])
    )
    wb, wr = runs[0]["batched"]["weights"], runs[0]["reference"]["weights"]
    assert same_weights(wb, wr)
    assert runs[0]["batched"]["stats"] == runs[0]["reference"]["stats"]


def _same_stats(a: dict, b: dict) -> bool:
    """Equal, NaN equal to NaN (rearrangement's spl and dist_to_target are NaN)."""
    return a.keys() == b.keys() and all(v == b[k] or (v != v and b[k] != b[k]) for k, v in a.items())


@pytest.mark.slow
def test_rearrangement_help_training_on_the_batched_engine_under_ddp(ddp):
    """The same on rearrangement-tiny: the batched rearrangement engine under DD-PPO trains the
    reference engine's weights, ranks identical, with the task's own metrics in the stats."""
    _, res = ddp
    runs = [r["help_rearrangement"] for r in res]
    assert runs[0]["batched"]["loop"] == "BatchedRearrangement"
    for engine in ("batched", "reference"):
        w0, w1 = runs[0][engine]["weights"], runs[1][engine]["weights"]
        assert same_weights(w0, w1)
        assert _same_stats(runs[0][engine]["stats"], runs[1][engine]["stats"])
    wb, wr = runs[0]["batched"]["weights"], runs[0]["reference"]["weights"]
    assert same_weights(wb, wr)
    assert _same_stats(runs[0]["batched"]["stats"], runs[0]["reference"]["stats"])
    assert "episode/fixed_strict" in runs[0]["batched"]["stats"]


def test_single_process_context_and_plain_trainer(monkeypatch):
    for k in ("RANK", "WORLD_SIZE", "LOCAL_RANK"):
        monkeypatch.delenv(k, raising=False)
    ctx = init_distributed(device="cpu")
    assert (ctx.rank, ctx.world_size, ctx.is_distributed, ctx.backend) == (0, 1, False, None)
    tr = _trainer(ctx, init_seed=0, out_dir=None)
    assert type(tr.collective) is Local and (tr.rank, tr.world_size, tr.is_main) == (0, 1, True)
    tr.close()
    with pytest.raises(Ask4HelpError, match="process group"):  # no group: no distributed collective
        TorchDistributed()
    monkeypatch.setenv("WORLD_SIZE", "2")
    monkeypatch.delenv("MASTER_ADDR", raising=False)
    with pytest.raises(Ask4HelpError, match="torchrun"):
        init_distributed(device="cpu")
    cleanup()  # no group: a no-op


@pytest.mark.slow
def test_one_process_refuses_a_two_rank_checkpoint(ddp):
    tmp, _ = ddp
    tr = _trainer(DistContext(0, 1, 0, torch.device("cpu"), None, False), init_seed=0, out_dir=None)
    with pytest.raises(CheckpointError, match="written by 2 rank"):
        tr.resume(tmp / "full")
    tr.close()


def test_latest_complete_checkpoint_skips_partial_saves(tmp_path):
    for step, ranks in ((10, 2), (20, 2), (30, 1)):  # step 30: rank 1 never wrote its file
        d = tmp_path / "checkpoints" / f"step_{step:012d}"
        d.mkdir(parents=True)
        (d / "model.safetensors").write_bytes(b"")
        for r in range(ranks):
            (d / rank_state_file(r)).write_bytes(b"")
    assert latest_complete_checkpoint(tmp_path, 2).name == f"step_{20:012d}"
    assert latest_complete_checkpoint(tmp_path, 1).name == f"step_{30:012d}"
    assert latest_complete_checkpoint(tmp_path / "nowhere", 2) is None
