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
from ask4help.evaluation.sweep import Point, SweepInputs, measure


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


def fit_grid(inputs: SweepInputs, cfg: SweepConfig, probe: GridProbe = GridProbe(), workers: int = 1) -> FittedGrid:
    """``cfg`` (a reduced grid: its sizes are kept) fitted to ``inputs``' policy and agent (see the
    module docstring), probed on ``probe.episodes`` episodes of the calibration's split."""
    from ask4help.evaluation.calibration import calibration_episodes, calibration_split, spread_configs

    task, cal = inputs.problem.task, inputs.calibration
    split = cal["split"] if cal is not None and cal["split"] in task.splits else calibration_split(task)
    episodes = calibration_episodes(task, probe.episodes, cfg.seed, split)
    at = replace(inputs, episodes=episodes, split=split, deploy_episodes={}, progress=lambda label: None)
    once = replace(cfg, repeats=1)
    executor = make_executor(workers)

    def cost(points: list[Point]) -> list[dict]:
        return list(executor.map(partial(measure, at, once), points))

    alone = cost([Point("points", "none", None, H.NoHelp)])[0]
    length = max(1.0, alone["episode_length"])
    values = sorted({max(1, round(length * f)) for f in probe.mn_fractions})
    pairs = [(m, n) for m in values for n in values]
    points = [Point("points", "nh", p, partial(H.NaiveHelper, p)) for p in probe.nh_p]
    points += [Point("points", "mc", e, partial(H.ModelConfusion, e)) for e in probe.mc_eps]
    points += [Point("points", "mn", f"{m}x{n}", partial(H.HeuristicMN, m, n)) for m, n in pairs]
    configs = () if cal is not None else tuple(range(len(inputs.problem.setup.rewards.fail_costs)))
    points += [
        Point("points", "ask4help", i, partial(H.Ask4HelpHelper, inputs.policy, i), reward_config=i) for i in configs
    ]
    rows = cost(points)
    helps: dict[str, dict] = {"nh": {}, "mc": {}, "mn": {}, "ask4help": {}}
    probed = []
    for pt, row in zip(points, rows):
        helps[pt.method][pt.param] = row["expert_proportion"]
        if pt.method == "ask4help":
            probed.append(
                {
                    "reward_config": pt.param,
                    "success": row["success"],
                    "expert_proportion": helps["ask4help"][pt.param],
                }
            )
    frontier_of = cal if cal is not None else {"configs": probed}
    fitted = replace(
        cfg,
        reward_configs=spread_configs(_asking_configs(frontier_of), len(cfg.reward_configs)),
        nh_p=spread_by_help(helps["nh"], len(cfg.nh_p)),
        mc_eps=spread_by_help(helps["mc"], len(cfg.mc_eps)),
        mn=_mn_values({pair: helps["mn"][f"{pair[0]}x{pair[1]}"] for pair in pairs}, values, len(cfg.mn)),
    )
    how = "calibration" if cal is not None else f"probe of its {len(configs)} configurations"
    return FittedGrid(fitted, split, len(episodes), how, helps)


__all__ = ["FittedGrid", "fit_grid", "spread_by_help"]
