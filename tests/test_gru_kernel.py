"""The compiled masked GRU (rl/gru_kernel.py, rl/csrc/masked_gru.cpp): it builds on this machine,
equals the pure-torch path (values and gradients) on every episode-start pattern, is the path
training takes, and falls back (auto) or fails (cpp) clearly when it cannot be built."""

from __future__ import annotations

import pytest
import torch
from torch import nn

import ask4help.rl.gru_kernel as gru_kernel
from ask4help.errors import Ask4HelpError
from ask4help.rl.recurrent import masked_gru


def test_kernel_builds_here():
    """The set-up (make) builds it: a missing compiler or ninja must fail here, not slow CI silently."""
    with gru_kernel.use("cpp"):
        assert gru_kernel.kernel() is not None


@pytest.mark.slow
def test_a_build_killed_mid_way_does_not_block_the_next(tmp_path):
    """torch marks a build with a lock file; a process killed while holding it (a Ray worker at
    shutdown, a killed run) left every later process waiting forever. Here the built folder is
    copied to another extensions folder with such a lock in it: the next process builds and loads."""
    import os
    import shutil
    import subprocess
    import sys

    with gru_kernel.use("cpp"):
        assert gru_kernel.kernel() is not None  # built in the default folder
    built = gru_kernel.build_directory()
    env = {**os.environ, "TORCH_EXTENSIONS_DIR": str(tmp_path / "ext"), gru_kernel.ENV_VAR: "cpp"}
    there = tmp_path / "ext" / built.parent.name / built.name  # build_directory() under TORCH_EXTENSIONS_DIR
    shutil.copytree(built, there, ignore=shutil.ignore_patterns("lock", "ask4help.flock"))
    (there / "lock").touch()  # as a process killed mid-build leaves it
    code = "from ask4help.rl.gru_kernel import build_directory, main; main(); print(build_directory())"
    done = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, timeout=240)
    assert done.returncode == 0, done.stderr
    assert "compiled masked GRU is built and in use" in done.stdout and done.stdout.split()[-1] == str(there)


def _starts(pattern, T, B, gen):
    if pattern == "none":
        return torch.zeros(T, B, dtype=torch.bool)
    if pattern == "first_only":
        s = torch.zeros(T, B, dtype=torch.bool)
        s[0, ::2] = True
        return s
    if pattern == "all":
        return torch.ones(T, B, dtype=torch.bool)
    s = torch.rand(T, B, generator=gen) < 0.2
    s[T - 1, 0] = True
    return s


@pytest.mark.parametrize("pattern", ["none", "first_only", "random", "all"])
@pytest.mark.parametrize("shape", [(2, 1, 3, 5), (17, 6, 9, 12), (64, 4, 40, 128)])
def test_kernel_equals_torch_path(pattern, shape, monkeypatch):
    T, B, F, H = shape
    gen = torch.Generator().manual_seed(T * 100 + B)
    torch.manual_seed(T + B)
    gru = nn.GRU(F, H)
    x = torch.randn(T, B, F, generator=gen)
    h0 = torch.randn(1, B, H, generator=gen)
    starts = _starts(pattern, T, B, gen)
    w_out, w_h = torch.randn(T, B, H, generator=gen), torch.randn(1, B, H, generator=gen)

    calls = []
    real = gru_kernel.masked_gru_compiled
    monkeypatch.setattr(gru_kernel, "masked_gru_compiled", lambda *a: calls.append(1) or real(*a))

    def run(mode):
        xa, ha = x.clone().requires_grad_(), h0.clone().requires_grad_()
        with gru_kernel.use(mode):
            out, h = masked_gru(gru, xa, ha, starts)
        loss = (out * w_out).sum() + (h * w_h).sum()
        grads = torch.autograd.grad(loss, [xa, ha, *gru.parameters()])
        return out.detach(), h.detach(), grads

    ref = run("python")
    assert not calls
    got = run("cpp")
    assert len(calls) == 1  # the kernel ran, whatever the pattern
    torch.testing.assert_close(got[0], ref[0], rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(got[1], ref[1], rtol=1e-5, atol=1e-6)
    names = ["x", "h0", "weight_ih", "weight_hh", "bias_ih", "bias_hh"]
    for name, g, r in zip(names, got[2], ref[2]):
        torch.testing.assert_close(g, r, rtol=1e-4, atol=1e-5, msg=lambda m, n=name: f"grad of {n}: {m}")


def test_kernel_is_deterministic():
    torch.manual_seed(0)
    gru = nn.GRU(8, 16)
    x, h0 = torch.randn(20, 3, 8, requires_grad=True), torch.randn(1, 3, 16)
    starts = torch.rand(20, 3) < 0.2
    with gru_kernel.use("cpp"):
        a = masked_gru(gru, x, h0, starts)[0]
        ga = torch.autograd.grad(a.sum(), [x, gru.weight_hh_l0])
        b = masked_gru(gru, x, h0, starts)[0]
        gb = torch.autograd.grad(b.sum(), [x, gru.weight_hh_l0])
    assert torch.equal(a, b) and all(torch.equal(u, v) for u, v in zip(ga, gb))


def test_kernel_leaves_other_calls_to_torch(monkeypatch):
    """One-step acting, float64, and two-layer GRUs keep the torch path."""
    calls = []
    monkeypatch.setattr(gru_kernel, "masked_gru_compiled", lambda *a: calls.append(1))
    gru = nn.GRU(4, 6)
    with gru_kernel.use("cpp"):
        masked_gru(gru, torch.randn(1, 2, 4), torch.zeros(1, 2, 6), torch.zeros(1, 2, dtype=torch.bool))
        masked_gru(
            gru.double(),
            torch.randn(5, 2, 4, dtype=torch.float64),
            torch.zeros(1, 2, 6, dtype=torch.float64),
            torch.ones(5, 2, dtype=torch.bool),
        )
        masked_gru(
            nn.GRU(4, 6, num_layers=2), torch.randn(5, 2, 4), torch.zeros(2, 2, 6), torch.ones(5, 2, dtype=torch.bool)
        )
    assert not calls


def test_training_replay_takes_the_kernel(monkeypatch):
    """The Ask4Help policy's and the agent's recurrent replay (T > 1) go through the kernel."""
    from ask4help.tasks import get_task
    from ask4help.tasks.objectnav import build_agent

    calls = []
    real = gru_kernel.masked_gru_compiled
    monkeypatch.setattr(gru_kernel, "masked_gru_compiled", lambda *a: calls.append(1) or real(*a))
    agent = build_agent(get_task("objectnav-tiny").env("val"))
    with gru_kernel.use("auto"):
        x = torch.randn(8, 2, agent.gru.input_size)
        masked_gru(agent.gru, x, torch.zeros(1, 2, agent.gru.hidden_size), torch.zeros(8, 2, dtype=torch.bool))
    assert calls == [1]


def test_build_failure_falls_back_or_fails_clearly(monkeypatch, capsys):
    def broken():
        raise RuntimeError("Error building extension 'ask4help_masked_gru'\nlong compiler log")

    monkeypatch.setattr(gru_kernel, "_module", None)
    monkeypatch.setattr(gru_kernel, "_failure", None)
    monkeypatch.setattr(gru_kernel, "_warned", False)
    monkeypatch.setattr(gru_kernel, "_build", broken)
    with gru_kernel.use("auto"):
        assert gru_kernel.kernel() is None
        assert gru_kernel.kernel() is None  # said once
        torch.manual_seed(0)
        gru = nn.GRU(3, 4)
        out, _ = masked_gru(gru, torch.randn(6, 2, 3), torch.zeros(1, 2, 4), torch.ones(6, 2, dtype=torch.bool))
        assert out.shape == (6, 2, 4)  # the pure-torch path served it
    err = capsys.readouterr().err
    assert err.count("could not be built") == 1 and "Error building extension" in err
    assert "long compiler log" not in err and len(err.strip().splitlines()) == 1
    with gru_kernel.use("cpp"), pytest.raises(Ask4HelpError, match="could not be built"):
        gru_kernel.kernel()


def test_bad_mode_is_one_clear_error(monkeypatch):
    monkeypatch.setenv(gru_kernel.ENV_VAR, "fast")
    with pytest.raises(Ask4HelpError, match="expected one of auto, cpp, python"):
        gru_kernel.mode()


def test_one_step_calls_take_the_kernel_only_while_acting(monkeypatch):
    """Evaluation acts on the torch path (its numbers stay those bits); a trainer's rollout, inside
    acting(), on the kernel, with the same values to float rounding."""
    calls = []
    real = gru_kernel.masked_gru_compiled
    monkeypatch.setattr(gru_kernel, "masked_gru_compiled", lambda *a: calls.append(1) or real(*a))
    torch.manual_seed(0)
    gru = nn.GRU(10, 16)
    x, h0 = torch.randn(1, 5, 10), torch.randn(1, 5, 16)
    start = torch.tensor([[True, False, False, True, False]])
    with torch.no_grad(), gru_kernel.use("cpp"):
        ref = masked_gru(gru, x, h0, start)
        assert not calls
        with gru_kernel.acting():
            got = masked_gru(gru, x, h0, start)
        assert calls == [1]
    for g, r in zip(got, ref):
        torch.testing.assert_close(g, r, rtol=1e-5, atol=1e-6)


def test_ppo_rollout_acts_on_the_kernel(monkeypatch):
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).parent))
    from ask4help.rl.ppo import PPOConfig, PPOTrainer

    from toy_envs import MemoryEnv, TinyGRUPolicy, make_vec

    calls = []
    real = gru_kernel.masked_gru_compiled
    monkeypatch.setattr(gru_kernel, "masked_gru_compiled", lambda *a: calls.append(a[1].shape[0]) or real(*a))
    cfg = PPOConfig(total_steps=64, num_envs=4, num_steps=8, log_every=0, checkpoint_every=0, seed=0)
    tr = PPOTrainer(TinyGRUPolicy({"cue": 4, "last": 2}, 3), make_vec(lambda: MemoryEnv(3, 3, 6), 4, "NextStep"), cfg)
    with gru_kernel.use("cpp"):
        tr.collect_rollout()
    tr.close()
    assert calls and set(calls) == {1} and len(calls) >= cfg.num_steps
