"""The episode runners: step a help loop until every env has finished its quota of episodes
(:func:`run_episodes`), or until every ticket of its deal has finished (:func:`run_tickets`: lanes).

Evaluation (every helper, calibration, sweeps) runs tickets: each ticket (one point's episode)
counts once, whichever env plays it and whenever, so long (often failing) episodes are never
under-sampled and results do not depend on the batch size. The recorder of ``improve`` and the
success predictor's data collection run per-env quotas: env ``i`` contributes exactly its first
``quota[i]`` episodes.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

Decide = Callable[[dict, np.ndarray], np.ndarray]  # (Ask4Help observation, episode starts) -> asks (B,)
OnStep = Callable[[object, dict, np.ndarray], None]  # (loop, observation, episode starts), before each step
OnEpisode = Callable[[int, dict[str, float]], bool]  # (ticket, its episode's metrics) -> stop the run now


def _finished(loop, decide: Decide, seed: int | None, on_step: OnStep | None, more: Callable[[], bool]):
    """Reset ``loop`` with ``seed`` and step it with ``decide`` while ``more()``; yields each finished
    episode as ``(env, metrics)`` (every key the loop reported for it), in env order at each step."""
    obs, _ = loop.reset(seed=seed)
    episode_start = np.ones(loop.num_envs, dtype=bool)
    while more():
        if on_step is not None:
            on_step(loop, obs, episode_start)
        obs, _, done, _, infos = loop.step(decide(obs, episode_start))
        if infos:
            block, mask = infos["episode_metrics"], infos["_episode_metrics"]
            for i in np.flatnonzero(mask):
                yield int(i), {k: float(v[i]) for k, v in block.items() if not k.startswith("_") and block["_" + k][i]}
        episode_start = done


def run_episodes(
    loop, quota: Sequence[int], decide: Decide, seed: int | None = 0, on_step: OnStep | None = None
) -> list[list[dict[str, float]]]:
    """Reset ``loop`` with ``seed`` and step it with ``decide`` until env ``i`` has finished
    ``quota[i]`` episodes. Returns, per env, the metrics of its first ``quota[i]`` episodes in
    order (every key the loop reported for that episode). ``on_step`` sees each observation
    before the decision on it."""
    results: list[list[dict[str, float]]] = [[] for _ in range(loop.num_envs)]
    for i, metrics in _finished(loop, decide, seed, on_step, lambda: any(len(r) < q for r, q in zip(results, quota))):
        if len(results[i]) < quota[i]:
            results[i].append(metrics)
    return results


def run_tickets(
    loop,
    num_tickets: int,
    decide: Decide,
    seed: int | None = 0,
    on_step: OnStep | None = None,
    on_episode: OnEpisode | None = None,
) -> tuple[list[dict[str, float]], list[list[bool]]]:
    """Reset ``loop`` (whose engine plays a :class:`~ask4help.rl.deals.Deal` of
    ``num_tickets`` tickets) with ``seed`` and step it with ``decide`` until every ticket has
    finished once. Returns, per ticket, its episode's metrics and its per-step record of who acted;
    an env that plays a ticket again after its group has dealt them all (a replay) counts nothing.
    ``on_episode(ticket, metrics)`` sees each ticket's metrics as it finishes and may stop the run
    by returning True (the tickets not finished by then are None)."""
    metrics: list[dict[str, float] | None] = [None] * num_tickets
    who: list[list[bool] | None] = [None] * num_tickets
    left = [num_tickets]
    for i, row in _finished(loop, decide, seed, on_step, lambda: left[0] > 0):
        t = loop.finished_ticket[i]
        if t >= 0 and metrics[t] is None:
            metrics[t], who[t] = row, list(loop.finished_who[i])
            left[0] -= 1
            if on_episode is not None and on_episode(t, row):
                break
    return metrics, who


def interleave(per_env: Sequence[Sequence]) -> list:
    """Episode k of env 0, 1, ..., then episode k + 1: the order of ``episodes[i::num_envs]``."""
    longest = max((len(r) for r in per_env), default=0)
    return [r[k] for k in range(longest) for r in per_env if k < len(r)]


__all__ = ["OnEpisode", "interleave", "run_episodes", "run_tickets"]
