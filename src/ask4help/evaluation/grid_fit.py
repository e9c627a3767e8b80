"""A reduced sweep's grid fitted to the policy and the agent (``sweep --grid reduced``, ``demo``).

A fixed grid wastes its few points on a policy or an agent it was not made for: configurations
that never ask (the agent alone again), Model Confusion margins at which the expert does
everything, M x N steps longer than the agent's episodes. So the reduced grid is chosen from what
each point costs on this policy and this agent, never from the sweep's own split:

- the Ask4Help configurations: those spread over the frontier of the policy's calibration
  (:func:`ask4help.evaluation.calibration.spread_configs`, as the demo always did), leaving out the
  configurations that never ask when some do; a policy without a calibration has each
  configuration probed instead;
- Naive Helper's p, Model Confusion's eps and M x N's M and N: every candidate of
  :class:`ask4help.config.GridProbe` measured once on a few episodes of the calibration's split,
  then the parameters spread over the help they cost (:func:`spread_by_help`), leaving out those
  that never ask or leave every step to the expert (the agent-alone and expert-alone points are
  swept anyway).
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial
from itertools import combinations

from ask4help.config import GridProbe, SweepConfig
from ask4help.evaluation import helpers as H
from ask4help.evaluation.executor import make_executor
from ask4help.evaluation.lanes import AskPoint
from ask4help.evaluation.sweep import Point, SweepInputs, lane_jobs, measure_job


@dataclass(frozen=True)
class FittedGrid:
    """A fitted grid (``cfg``) and what it was fitted on: ``episodes`` episodes of ``split``; the
    configurations from the policy's ``calibration`` or a ``probe``; ``help``: the expert
    proportion each probed parameter cost (``{"nh": {p: help}, "mc": ..., "mn": {"MxN": ...},
    "ask4help": ...}``)."""

    cfg: SweepConfig
    split: str
    episodes: int
    configs_from: str
    help: dict

    def describe(self) -> str:
        """One line: what the grid is and what it was fitted on."""
        c = self.cfg

        def nums(xs):
            return ", ".join(f"{x:g}" for x in xs)

        return (
            f"reduced grid fitted on {self.episodes} {self.split} episodes: Ask4Help configurations "
            f"{', '.join(map(str, c.reward_configs))} (from the {self.configs_from}), Naive Helper p {nums(c.nh_p)}, "
            f"Model Confusion eps {nums(c.mc_eps)}, M x N over {nums(c.mn)}"
        )


def spread_by_help(helps: dict, k: int) -> tuple:
    """Up to ``k`` parameters of ``helps`` (parameter -> the help it cost, in candidate order)
    spread over the help levels: the levels strictly between 0 and 1 (all of them when none is),
    one parameter per level (the first candidate with it), the nearest to ``k`` evenly spaced levels
    from the least help to the most; sorted."""
    inside = {p: h for p, h in helps.items() if 0.0 < h < 1.0} or dict(helps)
    first: dict[float, object] = {}
    for p, h in inside.items():
        first.setdefault(round(h, 4), p)
    levels = sorted(first)
    if len(levels) > k:
        lo, hi = levels[0], levels[-1]
        chosen: list[float] = []
        for j in range(k):
            target = lo + (hi - lo) * j / max(1, k - 1)
            chosen.append(min((x for x in levels if x not in chosen), key=lambda x: abs(x - target)))
        levels = chosen
    return tuple(sorted(first[x] for x in levels))


def _mn_values(helps: dict[tuple[int, int], float], values: list[int], k: int) -> tuple[int, ...]:
    """The ``k`` of ``values`` whose M x N pairs (M and N both among them) spread the most over the
    help levels strictly between 0 and 1: the most distinct levels, then the smallest widest gap
    between neighbouring levels (0 and 1 included), then the smaller values."""

    def score(chosen):
        hs = sorted({round(helps[(m, n)], 4) for m in chosen for n in chosen if 0.0 < helps[(m, n)] < 1.0})
        edges = [0.0, *hs, 1.0]
        return (len(hs), -max(b - a for a, b in zip(edges, edges[1:])), [-v for v in chosen])

    return tuple(max(combinations(values, min(k, len(values))), key=score))


def _asking_configs(calibration: dict) -> dict:
    """``calibration`` without its configurations that never asked, where some did."""
    rows = [r for r in calibration["configs"] if "ask_threshold" not in r]
    asking = [r for r in rows if r["expert_proportion"] > 0.0]
    return {**calibration, "configs": asking or rows}


def _refined(helps: dict, k: int) -> list[float]:
    """Up to ``k`` new parameters: the midpoints between neighbouring candidates (by value) whose
    help differs the most, where it jumps by more than ``1 / (k + 1)`` (a grid spread over help
    needs a point in there)."""
    ps = sorted(helps)
    jumps = sorted(((abs(helps[b] - helps[a]), a, b) for a, b in zip(ps, ps[1:])), reverse=True)
    new = [round((a + b) / 2, 4) for jump, a, b in jumps[:k] if jump > 1 / (k + 1)]
    return [p for p in dict.fromkeys(new) if p not in helps]


def _probe_baselines(cost, probe: GridProbe, cfg: SweepConfig, lengths: tuple[float, float]) -> dict[str, dict]:
    """The help of every candidate parameter: Naive Helper's p and Model Confusion's eps (refined
    where the help jumps between candidates), M x N over the fractions of the agent's and the
    expert's mean episode lengths (``lengths``)."""
    values = sorted({max(1, round(length * f)) for length in lengths for f in probe.mn_fractions})
    helps: dict[str, dict] = {"nh": {}, "mc": {}, "mn": {}}
    make = {"nh": H.NaiveHelper, "mc": H.ModelConfusion}
    todo = {"nh": list(probe.nh_p), "mc": list(probe.mc_eps)}
    mn = [Point("points", "mn", (m, n), partial(H.HeuristicMN, m, n)) for m in values for n in values]
    for round_ in range(probe.refine_rounds + 1):
        points = [Point("points", k, p, partial(make[k], p)) for k, ps in todo.items() for p in ps]
        points += mn if round_ == 0 else []
        for pt, row in zip(points, cost(points)):
            helps[pt.method][pt.param] = row["expert_proportion"]
        todo = {"nh": _refined(helps["nh"], len(cfg.nh_p)), "mc": _refined(helps["mc"], len(cfg.mc_eps))}
        if not any(todo.values()):
            break
    helps["mn_values"] = values
    return helps


def fit_grid(inputs: SweepInputs, cfg: SweepConfig, probe: GridProbe = GridProbe(), workers: int = 1) -> FittedGrid:
    """``cfg`` (a reduced grid: its sizes are kept) fitted to ``inputs``' policy and agent (see the
    module docstring), probed on ``probe.episodes`` episodes of the calibration's split (no more than
    the sweep has of its own: a quick sweep of a few episodes gets a quick probe)."""
    from ask4help.evaluation.calibration import calibration_episodes, calibration_split, spread_configs

    task, cal = inputs.problem.task, inputs.calibration
    split = cal["split"] if cal is not None and cal["split"] in task.splits else calibration_split(task)
    episodes = calibration_episodes(task, min(probe.episodes, max(1, len(inputs.episodes))), cfg.seed, split)
    at = replace(inputs, episodes=episodes, split=split, deploy_episodes={}, progress=lambda label: None)
    once = replace(cfg, repeats=1)
    executor = make_executor(workers)

    # the points as lanes of one loop per kind: a forked worker would run the agent alone on the probe's
    # episodes again (kept per process), which is most of a probe, so a kind is not split over workers
    def cost(points: list[Point]) -> list[dict]:
        jobs = lane_jobs(points, once)
        rows = {}
        for job, got in zip(jobs, executor.map(partial(measure_job, at, once), jobs)):
            rows.update(zip(map(id, job), got))
        return [rows[id(pt)] for pt in points]

    ends = cost([Point("points", "none", None, H.NoHelp), Point("points", "expert", None, H.ExpertOnly)])
    helps = _probe_baselines(cost, probe, cfg, tuple(max(1.0, r["episode_length"]) for r in ends))
    values = helps.pop("mn_values")
    if cal is None:  # each configuration once, on the same episodes
        configs = range(len(inputs.problem.setup.rewards.fail_costs))
        points = [Point("points", "ask4help", i, partial(H.Ask4HelpHelper, inputs.policy, i), reward_config=i,
                        lane=(inputs.policy, AskPoint(i))) for i in configs]  # fmt: skip
        rows = [
            {"reward_config": i, "success": r["success"], "expert_proportion": r["expert_proportion"]}
            for i, r in zip(configs, cost(points))
        ]
        helps["ask4help"] = {r["reward_config"]: r["expert_proportion"] for r in rows}
        cal, how = {"configs": rows}, f"probe of its {len(rows)} configurations"
    else:
        how = "calibration"
    fitted = replace(
        cfg,
        reward_configs=spread_configs(_asking_configs(cal), len(cfg.reward_configs)),
        nh_p=spread_by_help(helps["nh"], len(cfg.nh_p)),
        mc_eps=spread_by_help(helps["mc"], len(cfg.mc_eps)),
        mn=_mn_values(helps["mn"], values, len(cfg.mn)),
    )
    helps["mn"] = {f"{m}x{n}": h for (m, n), h in helps["mn"].items()}
    return FittedGrid(fitted, split, len(episodes), how, helps)


__all__ = ["FittedGrid", "fit_grid", "spread_by_help"]
