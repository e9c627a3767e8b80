"""Evaluation speed against its floor: agent steps/s of one loop of lanes (ObjectNav's calibration
shape: 64 operating points x 16 envs = 1,024 envs, the batched engine with the feature cache) and
of the forwards alone that every step of it needs, at the same batch, on one thread.

* ``loop``: ``run_lanes`` over 64 of the shipped policy's operating points on the 400 calib episodes;
  agent steps are every lane's episode steps (the rows' ``episode_length``), over the loop's wall
  time (the scene tables and the feature cache are built once before the timing).
* ``forwards``: the same loop's own agent step (``step_features`` over the cached encoder
  features) and Ask4Help policy step (``decide``) on one real batch of its observations, repeated:
  what the loop cannot go below with these modules and torch on this machine.
* ``flop floor``: the multiply-accumulates of those two forwards (agent GRU and heads, the policy's
  layers and GRU) at torch.mm's rate at their shapes, as ``compute_floor.py`` counts training's.

Run: ``python benchmarks/eval_floor.py``.
"""

from __future__ import annotations

import platform
import time

import torch

from compute_floor import _linear_macs, gemm_gflops


def main() -> None:
    from ask4help.evaluation.episodes import select_episodes
    from ask4help.evaluation.lanes import AskPoint, LanePlan, run_lanes
    from ask4help.help.loading import load_deployment, resolved_model_files
    from ask4help.help.train import Lanes, make_lane_env
    from ask4help.tasks import get_task

    torch.set_num_threads(1)
    task = get_task("objectnav")
    problem, policy, _ = load_deployment(task, resolved_model_files(task))
    points = [AskPoint(i, t) for t in (None, 0.5) for i in range(30)][:64]
    points += [AskPoint(i, 0.9) for i in range(64 - len(points))]
    episodes = select_episodes(task, "calib")  # 400: 25 per lane, as the calibration
    plan = LanePlan(envs=16, seed=0, engine="cached")
    run_lanes(problem, policy, points[:1], episodes[:16], "calib", plan)  # tables and the cache, once
    t0 = time.perf_counter()
    runs = run_lanes(problem, policy, points, episodes, "calib", plan)
    loop_s = time.perf_counter() - t0
    steps = sum(r["episode_length"] for rows, _ in runs for r in rows)

    envs = len(points) * plan.envs
    schedule = [[e] for e in (episodes * (envs // len(episodes) + 1))[:envs]]
    loop = make_lane_env(problem, "calib", Lanes(schedule, None, 0), engine="batched", feature_cache=True)
    obs, _ = loop.reset(seed=0)
    start = torch.ones(envs, dtype=torch.bool)
    features = loop.feature_cache.features(loop.engine.observation_ids())
    agent = problem.agent
    tensors = {k: torch.as_tensor(v) for k, v in obs.items()}
    a_state, p_state = loop.agent_state, policy.initial_state(envs)
    reps = 50
    with torch.no_grad():
        for _ in range(5):
            agent.step_features(features, a_state, start)
            policy.decide(tensors, p_state, start, True)
        t0 = time.perf_counter()
        for _ in range(reps):
            agent.step_features(features, a_state, start)
        agent_s = (time.perf_counter() - t0) / reps
        t0 = time.perf_counter()
        for _ in range(reps):
            policy.decide(tensors, p_state, start, True)
        policy_s = (time.perf_counter() - t0) / reps
    loop.close()

    p_macs, _ = _linear_macs(policy)
    a_macs = 3 * agent.gru.hidden_size * (agent.gru.input_size + agent.gru.hidden_size) + sum(
        m.in_features * m.out_features for m in (agent.actor, agent.critic)
    )
    hidden = agent.gru.hidden_size
    rate = gemm_gflops(envs, hidden, 3 * hidden, reps=200) * 1e9
    flop_s = 2 * (p_macs + a_macs) * envs / rate

    forward_rate = envs / (agent_s + policy_s)
    print(f"machine: {platform.machine()}, {platform.processor() or platform.platform()}, one torch thread")
    print(
        f"loop: {len(points)} points x {plan.envs} envs, {len(episodes)} episodes: {steps:,.0f} agent steps "
        f"in {loop_s:.1f} s = {steps / loop_s:,.0f} agent steps/s"
    )
    print(
        f"forwards alone at {envs} envs: agent {1e3 * agent_s:.2f} ms + policy {1e3 * policy_s:.2f} ms per step "
        f"= {forward_rate:,.0f} agent steps/s"
    )
    print(
        f"flop floor: {2 * (p_macs + a_macs) / 1e6:.2f} MFLOP per agent step at {rate / 1e9:.1f} GFLOP/s "
        f"= {envs / flop_s:,.0f} agent steps/s"
    )
    print(
        f"loop / forwards: {forward_rate / (steps / loop_s):.2f}x slower; loop / flop floor: "
        f"{(envs / flop_s) / (steps / loop_s):.2f}x slower"
    )


if __name__ == "__main__":
    main()
