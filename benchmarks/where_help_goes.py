"""Where Ask4Help's expert steps go at an operating point, against the takeover oracle's, episode by
episode (issue 16: why the shipped policy needs more than 1.5x the oracle's help at 60-70% success).

Every episode is run with the agent's randomness fixed per episode (``agent_noise="episode"``, the
oracle's own seeding), so "the agent alone would have succeeded" is a fact about the same draw.
For each operating point the expert proportion (the mean over episodes of each one's share) is
split into the part spent on

* episodes the agent alone finishes (over-ask: help that buys nothing),
* failures the help rescues,
* failures it does not rescue (help that buys nothing either),

and set against the oracle: its help for the same success (its cheapest rescues) and its cost of
rescuing exactly the episodes this point rescued (what the same rescues cost with perfect
hindsight). ``ideal`` is the point's help with both kinds of waste removed, over the oracle's at the
same success: how far selection alone could bring the ratio. Optional variants, to test a lever
before training for it: ``--cap K`` (the expert acts at most K steps per episode) and
``--sticky K`` (once asked, the expert keeps acting for K steps).

Run (the committed numbers in docs/findings/oracle-gap.md):

    python benchmarks/where_help_goes.py --split val --workers 2 --json benchmarks/results/where_help_goes_val.json \\
        4@0.881 0@0.881 10@0.982 0@0.731 2@0.731 9@0.953

Prints one line per operating point; ``--json FILE`` writes the rows.
"""

from __future__ import annotations

import argparse
import json
import math
import time
from dataclasses import replace

import numpy as np

from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.evaluate import run_helper
from ask4help.evaluation.executor import make_executor
from ask4help.evaluation.helpers import Ask4HelpHelper, NoHelp
from ask4help.evaluation.operating_points import parse_point
from ask4help.evaluation.oracle import trace_episode
from ask4help.help.loading import load_agent_or_default, load_policy_or_default
from ask4help.help.problem import HelpProblem
from ask4help.tasks import get_task


class StickyAsk(Ask4HelpHelper):
    """Ask4Help whose every ask keeps the expert acting for ``k`` steps (its GRU still steps)."""

    def __init__(self, policy, reward_config: int, ask_threshold: float | None, k: int):
        super().__init__(policy, reward_config, ask_threshold=ask_threshold)
        self.k = k

    def reset(self, num_envs, seed):
        super().reset(num_envs, seed)
        self.left = np.zeros(num_envs, dtype=np.int64)

    def decide(self, inputs, obs, episode_start):
        ask = super().decide(inputs, obs, episode_start)
        self.left[np.asarray(episode_start, dtype=bool)] = 0
        out = np.where(self.left > 0, 1, ask)
        self.left = np.where(self.left > 0, self.left - 1, np.where(ask == 1, self.k - 1, 0))
        return out


def oracle_help_at(costs: np.ndarray, alone: np.ndarray, success: float) -> float:
    """The oracle's expert proportion for ``success`` (its cheapest rescues, the last one in part)."""
    need = success * len(alone) - alone.sum()
    if need <= 0:
        return 0.0
    cheap = np.sort(costs[np.isfinite(costs) & (alone == 0)])
    whole = int(math.floor(need))
    if whole >= len(cheap):
        return math.nan
    return float((cheap[:whole].sum() + (need - whole) * cheap[whole]) / len(alone))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("points", nargs="+", help="operating points: i or i@t")
    ap.add_argument("--task", default="objectnav")
    ap.add_argument("--split", default="calib")
    ap.add_argument("--episodes", type=int, default=None, help="the first N of the split's episodes [default: all]")
    ap.add_argument("--workers", type=int, default=2)
    ap.add_argument("--cap", type=int, default=None, help="the expert acts at most K steps per episode")
    ap.add_argument("--sticky", type=int, default=None, help="each ask keeps the expert for K steps")
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    t0 = time.time()
    task = get_task(args.task)
    frozen, _ = load_agent_or_default(task, None)
    net, setup, _ = load_policy_or_default(task, None, frozen, None)
    chosen = select_episodes(task, args.split, limit=args.episodes)  # calib: the calibration's 400
    run_setup = setup if args.cap is None else replace(setup, loop=replace(setup.loop, budget=args.cap))
    labels = [parse_point(int(p) if p.isdigit() else p) for p in args.points]
    ex = make_executor(args.workers)

    traced = list(
        ex.map(lambda i: trace_episode(HelpProblem(task, setup, frozen), chosen[i], i, args.split), range(len(chosen)))
    )
    alone = np.array([e.alone["success"] for e in traced])
    costs = np.array([e.cost for e in traced])
    single = np.array([e.rescued is not None and e.cost > 0 and e.rescued["expert_actions"] == 1 for e in traced])
    one_step, one_step_help = int(single.sum()), float(costs[single].sum() / len(traced))

    def measure(label):
        i, t = label
        helper = Ask4HelpHelper(net, i, ask_threshold=t) if args.sticky is None else StickyAsk(net, i, t, args.sticky)
        return run_helper(
            HelpProblem(task, run_setup, frozen, agent_noise="episode"),
            helper,
            chosen,
            args.split,
            num_envs=16,
            seed=0,
        )

    check = run_helper(
        HelpProblem(task, setup, frozen, agent_noise="episode"), NoHelp(), chosen, args.split, num_envs=16, seed=0
    )
    assert np.array_equal(alone, [e["success"] for e in check]), "the oracle's draws are not the help loop's"
    rows = []
    n = len(chosen)
    print(
        f"{args.task}/{args.split}, {n} episodes, agent alone {alone.mean():.1%}"
        + (f", cap {args.cap}" if args.cap else "")
        + (f", sticky {args.sticky}" if args.sticky else "")
    )
    print(
        f"the oracle rescues {one_step} failures ({one_step / n:.1%} of episodes) with one expert step (an End "
        f"where the agent already stood at its target), for {one_step_help:.3%} EP in all"
    )
    for (i, t), per in zip(labels, ex.map(measure, labels)):
        s = np.array([e["success"] for e in per])
        ep = np.array([e["expert_proportion"] for e in per])
        rescued = (alone == 0) & (s == 1)
        row = {
            "point": f"{i}" if t is None else f"{i}@{t:g}",
            "success": float(s.mean()),
            "help": float(ep.mean()),
            "over_ask_help": float(ep[alone == 1].sum() / n),
            "rescue_help": float(ep[rescued].sum() / n),
            "unrescued_help": float(ep[(alone == 0) & (s == 0)].sum() / n),
            "rescued": int(rescued.sum()),
            "broken": int(((alone == 1) & (s == 0)).sum()),
            "oracle_help": oracle_help_at(costs, alone, float(s.mean())),
            "oracle_same_rescues": float(costs[rescued].sum() / n),
            "one_step_rescued": int((rescued & single).sum()),
            "one_step_help": float(ep[single].sum() / n),
        }
        row["ratio"] = row["help"] / row["oracle_help"]
        row["ideal"] = row["rescue_help"] / row["oracle_help"]
        rows.append(row)
        print(
            f"{row['point']:>9}: {row['success']:.1%} success at {row['help']:.3%} EP = over-ask "
            f"{row['over_ask_help']:.3%} + rescues {row['rescue_help']:.3%} ({row['rescued']} episodes; the oracle "
            f"would rescue them for {row['oracle_same_rescues']:.3%}; {row['one_step_rescued']} of its one-step ones, "
            "for "
            f"{row['one_step_help']:.3%}) + unrescued {row['unrescued_help']:.3%}; "
            f"oracle {row['oracle_help']:.3%}: {row['ratio']:.2f}x, without waste {row['ideal']:.2f}x"
        )
    print(f"{time.time() - t0:.0f} s")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(
                {
                    "task": args.task,
                    "split": args.split,
                    "episodes": n,
                    "agent_alone": float(alone.mean()),
                    "cap": args.cap,
                    "sticky": args.sticky,
                    "oracle_one_step_rescues": one_step,
                    "oracle_one_step_help": one_step_help,
                    "rows": rows,
                },
                f,
                indent=1,
            )


if __name__ == "__main__":
    main()
