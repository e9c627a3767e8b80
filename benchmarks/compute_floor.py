"""The arithmetic floor of `ask4help train --task objectnav`: how many floating-point operations one
frame of the default recipe costs (the frozen agent's and the policy's forwards in the rollout, the
policy's forward and backward in every PPO epoch), how fast this machine multiplies matrices of the
shapes those are made of, and so the most frames/s one core could reach with no overhead at all.

Counts come from the modules themselves (the shipped agent, a policy built as `train` builds it),
multiply-accumulates as 2 FLOPs; the feature cache removes the agent's encoder, so it is not
counted. The GEMM rate is torch.mm on one thread at the replay's per-step shapes (a minibatch of
envs x the GRU) and at the batched shapes (all steps of a minibatch at once).

`train-agent` (the agent's own PPO, issue 13's 10,000 frames/s target) trains the encoder too, so
its floor counts the two convolutions, the view layer, the GRU and the heads, forward and backward
in every epoch, and times the convolutions directly at a minibatch's shape (forward and backward
through torch's CPU kernels): they are what the update spends most on (torch.profiler of one
iteration: `convolution_backward` 23% of the time, the convolutions' forward 12%).

Run: `python benchmarks/compute_floor.py` (pin with `taskset -c 1` to measure one core).
"""

from __future__ import annotations

import time

import torch
from torch import nn


def _linear_macs(module: nn.Module) -> tuple[int, int]:
    """(MACs per frame of every Linear and GRU in ``module``, of its first Linear): a GRU's input
    and hidden projections are its two matmuls per step; the gates are elementwise."""
    total, first = 0, None
    for m in module.modules():
        if isinstance(m, nn.Linear):
            macs = m.in_features * m.out_features
            first = macs if first is None else first
            total += macs
        elif isinstance(m, nn.GRU):
            total += 3 * m.hidden_size * (m.input_size + m.hidden_size)
    return total, first or 0


def gemm_gflops(m: int, k: int, n: int, reps: int = 2000) -> float:
    a, b = torch.randn(m, k), torch.randn(k, n)
    for _ in range(100):
        torch.mm(a, b)
    t = time.perf_counter()
    for _ in range(reps):
        torch.mm(a, b)
    return 2 * m * k * n * reps / (time.perf_counter() - t) / 1e9


def main() -> None:
    from dataclasses import replace

    from ask4help.config import HELP_PPO
    from ask4help.help.loading import load_agent_or_default
    from ask4help.help.train import HelpSetup, help_policy_trainer
    from ask4help.tasks import get_task

    torch.set_num_threads(1)
    agent, _ = load_agent_or_default(get_task("objectnav"), None)
    cfg = replace(HELP_PPO, checkpoint_every=0)
    from ask4help.help.problem import HelpProblem

    problem = HelpProblem(get_task("objectnav"), HelpSetup(task="objectnav"), agent)
    tr = help_policy_trainer(problem, cfg, None, engine="batched", feature_cache=True)
    policy = tr.policy
    p_macs, p_first = _linear_macs(policy)
    a_macs = 3 * agent.gru.hidden_size * (agent.gru.input_size + agent.gru.hidden_size) + sum(
        m.in_features * m.out_features for m in (agent.actor, agent.critic)
    )
    fwd = 2 * p_macs
    bwd = 2 * (p_macs + p_macs - p_first)  # weight grads everywhere, input grads but for the first layer
    update = cfg.update_epochs * (fwd + bwd)
    rollout = fwd + 2 * a_macs
    total = update + rollout
    tr.close()
    print(f"policy: {sum(p.numel() for p in policy.parameters()):,} parameters, {p_macs:,} MACs per frame forward")
    print(
        f"per frame: rollout {rollout / 1e6:.2f} MFLOP (policy + agent GRU and heads), update "
        f"{update / 1e6:.2f} MFLOP ({cfg.update_epochs} epochs of forward + backward), total {total / 1e6:.2f}"
    )
    hidden = policy.cfg.gru_size
    per_mb = cfg.num_envs // cfg.num_minibatches
    shapes = {
        f"replay step ({per_mb} envs x GRU {hidden}->{3 * hidden})": (per_mb, hidden, 3 * hidden),
        f"rollout step ({cfg.num_envs} envs x GRU)": (cfg.num_envs, hidden, 3 * hidden),
        f"a minibatch at once ({per_mb * cfg.num_steps} rows x MLP {policy.input_size}->{policy.input_size // 2})": (
            per_mb * cfg.num_steps,
            policy.input_size,
            policy.input_size // 2,
        ),
    }
    rates = {}
    for name, (m, k, n) in shapes.items():
        rates[name] = gemm_gflops(m, k, n)
        print(f"torch.mm {name}: {rates[name]:.1f} GFLOP/s")
    replay, roll, batch = rates.values()
    # the GRU's hidden matmul runs step by step in the replay (forward, and the state's gradient
    # backward) at the minibatch's few rows; everything else of the update is batched over the steps
    sequential = cfg.update_epochs * 2 * 2 * 3 * hidden * hidden
    seconds = sequential / (replay * 1e9) + (update - sequential) / (batch * 1e9) + rollout / (roll * 1e9)
    print(
        f"floor, each part at its shape's rate, no overhead at all: {1 / seconds:,.0f} frames/s per core "
        f"(all at the best rate, {max(rates.values()):.1f} GFLOP/s: {max(rates.values()) * 1e9 / total:,.0f}); "
        f"25,000 frames/s needs {25_000 * total / 1e9:.1f} GFLOP/s sustained"
    )


def conv_seconds(agent, rows: int, reps: int = 20) -> float:
    """Seconds of one forward + backward of the agent's convolutions over ``rows`` views."""
    conv = agent.conv
    x = torch.randn(rows, conv[0].in_channels, 7, 7, requires_grad=True)
    for _ in range(3):
        conv(x).sum().backward()
    t = time.perf_counter()
    for _ in range(reps):
        conv(x).sum().backward()
    return (time.perf_counter() - t) / reps


def agent_floor() -> None:
    """The same for ``train-agent``: the agent's encoder is trained, so its convolutions count."""
    from ask4help.config import AGENT_PPO
    from ask4help.tasks import get_task
    from ask4help.tasks.objectnav import build_agent

    torch.set_num_threads(1)
    env = get_task("objectnav").env("train-agent")
    agent = build_agent(env)  # train-agent's: the shipped agent's sizes (config.AgentConfig)
    env.close()
    cfg = AGENT_PPO
    conv_macs = 0
    side = 7
    for m in agent.conv:
        if isinstance(m, nn.Conv2d):
            side = side + 2 * m.padding[0] - m.kernel_size[0] + 1
            conv_macs += side * side * m.out_channels * m.in_channels * m.kernel_size[0] * m.kernel_size[1]
    rest_macs, _ = _linear_macs(agent)  # view layer, GRU, heads
    fwd = 2 * (conv_macs + rest_macs)
    update = cfg.update_epochs * 3 * fwd  # forward, and backward's input and weight gradients
    rollout = fwd
    rows = cfg.num_envs * cfg.num_steps // cfg.num_minibatches
    conv_s = conv_seconds(agent, rows)  # one minibatch's convolutions, forward + backward
    conv_per_frame = cfg.update_epochs * conv_s / rows
    other = (update - cfg.update_epochs * 3 * 2 * conv_macs) + rollout
    print(
        f"train-agent: {conv_macs:,} conv + {rest_macs:,} other MACs per frame forward; per frame "
        f"{(update + rollout) / 1e6:.2f} MFLOP ({cfg.update_epochs} epochs x forward + backward, and the rollout)"
    )
    print(
        f"the convolutions' forward + backward over a minibatch ({rows} views): {conv_s * 1e3:.1f} ms, "
        f"{3 * 2 * conv_macs * rows / conv_s / 1e9:.1f} GFLOP/s; they alone allow {1 / conv_per_frame:,.0f} "
        f"frames/s per core"
    )
    best = gemm_gflops(rows, 128, 384)
    print(
        f"floor with everything else at torch.mm's {best:.1f} GFLOP/s and no overhead: "
        f"{1 / (conv_per_frame + other / (best * 1e9)):,.0f} frames/s per core"
    )


if __name__ == "__main__":
    main()
    agent_floor()
