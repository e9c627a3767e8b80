"""The success-versus-help sweep: Ask4Help over its reward configurations, NH over p, MC over eps,
plus the agent alone and the expert alone; every point the mean of R repeats with std.

Also the report's extra tables: CE-eps (noisy experts), the M x N heuristic, the budget-20
comparison, and ablations: other Ask4Help policies (trained with the success predictor, or with
other inputs) over the same configurations.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

from ask4help.config import AskRewardConfig
from ask4help.errors import Ask4HelpError
from ask4help.evaluation import helpers as H
from ask4help.evaluation.evaluate import run_helper
from ask4help.evaluation.metrics import aggregate, aggregate_repeats
from ask4help.help.train import HelpSetup
from ask4help.tasks import get_task


@dataclass(frozen=True)
class SweepConfig:
    reward_configs: tuple[int, ...] = tuple(range(30))
    nh_p: tuple[float, ...] = (0.02, 0.05, 0.1, 0.15, 0.2, 0.3, 0.4, 0.5, 0.6, 0.8)
    mc_eps: tuple[float, ...] = (0.05, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9)
    ce_eps: tuple[float, ...] = (0.0, 0.2, 0.4, 0.6, 0.8)
    mn: tuple[int, ...] = (10, 20, 30, 40)
    budget: int = 20
    report_config: int | None = None  # the Ask4Help configuration used in the extra tables
    max_help_targets: tuple[float, ...] = (0.05, 0.1, 0.15, 0.2)
    # configurations swept for each ablation policy (None: reward_configs); a subset keeps the
    # paper-size sweep affordable with several ablations
    ablation_configs: tuple[int, ...] | None = (0, 1, 3, 6, 9, 14, 19, 29)
    repeats: int = 5
    seed: int = 0
    envs: int = 16


DEMO_SWEEP = SweepConfig(
    reward_configs=(0, 1, 3, 6, 9, 14, 19, 29),
    nh_p=(0.05, 0.1, 0.2, 0.4, 0.6),
    mc_eps=(0.1, 0.3, 0.5, 0.7, 0.9),
    ce_eps=(0.0, 0.4, 0.8),
    mn=(10, 40),
    ablation_configs=None,
    repeats=2,
)


@dataclass
class Ablation:
    """Another Ask4Help policy (other inputs) swept over the same reward configurations."""

    label: str
    policy: object
    setup: HelpSetup
    success_predictor: object = None  # the predictor the policy reads, if it was trained with one


def describe_inputs(setup: HelpSetup) -> str:
    """What an Ask4Help policy reads beyond the official inputs, and how its rewards differ from the
    default recipe (graded fail costs, scaled), as a short label."""
    extra = []
    if setup.policy.success_prob_repeat > 0:
        extra.append("success predictor")
    if setup.loop.progress_obs:
        extra.append("elapsed" + (" + budget left" if setup.loop.budget is not None else ""))
    if setup.loop.action_obs:
        extra.append("proposed action")
    label = "ask4help, official inputs" if not extra else "ask4help + " + " + ".join(extra)
    costs = setup.rewards.fail_costs
    if costs == AskRewardConfig.paper().fail_costs:
        label += ", fail costs 1..30"
    elif costs != AskRewardConfig().fail_costs:
        label += f", fail costs {min(costs):g}..{max(costs):g}"
    return label + ("" if setup.rewards.scale_by_fail_cost else ", unscaled")


@dataclass
class SweepInputs:
    setup: HelpSetup
    agent: object
    policy: object
    episodes: Sequence  # fixed episodes of the task, or drawn seeds
    split: str
    ablations: list[Ablation] = field(default_factory=list)  # e.g. trained with the success predictor
    budget_policy: object = None  # an Ask4Help policy trained under the help budget
    budget_setup: HelpSetup | None = None
    calibration: dict | None = None  # train-ask calibration of ``policy`` (for --max-help targets)
    progress: Callable[[str], None] = field(default=lambda label: None)


def _point(inputs: SweepInputs, cfg: SweepConfig, make_helper, setup=None, expert_eps=None, reward_config=0,
           success_predictor=None) -> dict:
    runs = []
    for r in range(cfg.repeats):
        seed = cfg.seed + r
        task = get_task((setup or inputs.setup).task)
        expert = task.make_expert() if expert_eps is None else task.corrupted_expert(expert_eps, seed=seed)
        metrics = run_helper(
            setup or inputs.setup, inputs.agent, make_helper(), inputs.episodes, inputs.split, expert=expert,
            num_envs=cfg.envs, seed=seed, reward_config=reward_config, success_predictor=success_predictor,
        )
        runs.append(aggregate(metrics))
    return aggregate_repeats(runs)


def count_points(inputs: SweepInputs, cfg: SweepConfig) -> int:
    n = len(cfg.reward_configs) + len(cfg.nh_p) + len(cfg.mc_eps) + 2
    n += len(cfg.ce_eps) + len(cfg.mn) ** 2 + 2
    if inputs.budget_policy is not None:
        n += 1
    n += len(inputs.ablations) * len(_ablation_configs(cfg))
    if inputs.calibration is not None:
        n += len(cfg.max_help_targets)
    return n


def run_sweep(inputs: SweepInputs, cfg: SweepConfig, workers: int = 1) -> dict:
    """Every point of the report; ``{"points": [...], "ce": [...], "mn": [...], "budget": [...],
    "ablation": [...], "deploy": [...]}``, each entry ``{"method", "param", <metrics>}``.

    Points are independent and seeded, so ``workers > 1`` evaluates them in forked processes
    (one torch thread each) with identical results, in the same order."""
    if workers < 1:
        raise Ask4HelpError(f"--workers must be at least 1, got {workers}")
    out = {"points": [], "ce": [], "mn": [], "budget": [], "ablation": [], "deploy": []}
    jobs: list[tuple[str, str, object, dict]] = []  # (table, method, param, _point kwargs)

    def add(table, method, param, **kw):
        jobs.append((table, method, param, kw))

    for i in cfg.reward_configs:
        add("points", "ask4help", i, make_helper=lambda i=i: H.Ask4HelpHelper(inputs.policy, i), reward_config=i)
    for p in cfg.nh_p:
        add("points", "nh", p, make_helper=lambda p=p: H.NaiveHelper(p))
    for e in cfg.mc_eps:
        add("points", "mc", e, make_helper=lambda e=e: H.ModelConfusion(e))
    add("points", "none", None, make_helper=H.NoHelp)
    add("points", "expert", None, make_helper=H.ExpertOnly)

    chosen = cfg.report_config if cfg.report_config is not None else cfg.reward_configs[len(cfg.reward_configs) // 2]
    for e in cfg.ce_eps:
        add("ce", "ask4help", e, make_helper=lambda: H.Ask4HelpHelper(inputs.policy, chosen), expert_eps=e,
            reward_config=chosen)
    for m in cfg.mn:
        for n in cfg.mn:
            add("mn", "mn", f"{m}x{n}", make_helper=lambda m=m, n=n: H.HeuristicMN(m, n))

    budget_setup = replace(inputs.setup, loop=replace(inputs.setup.loop, budget=cfg.budget))
    add("budget", "ask4help (trained without budget)", chosen,
        make_helper=lambda: H.Ask4HelpHelper(inputs.policy, chosen), setup=budget_setup, reward_config=chosen)
    if inputs.budget_policy is not None:
        bs = replace(inputs.budget_setup, loop=replace(inputs.budget_setup.loop, budget=cfg.budget))
        add("budget", "ask4help (trained with budget)", chosen,
            make_helper=lambda: H.Ask4HelpHelper(inputs.budget_policy, chosen), setup=bs, reward_config=chosen)
    for ab in inputs.ablations:
        for i in _ablation_configs(cfg):
            add("ablation", ab.label, i, make_helper=lambda i=i, ab=ab: H.Ask4HelpHelper(ab.policy, i),
                setup=ab.setup, reward_config=i, success_predictor=ab.success_predictor)
    _run_jobs(inputs, cfg, jobs, out, workers)

    # second phase: what depends on the first (the budget row of the best MC margin; deployment
    # targets whose configuration was not swept)
    jobs = []
    mc_eps = best_mc_eps(out["points"])
    add("budget", "mc", mc_eps, make_helper=lambda: H.ModelConfusion(mc_eps), setup=budget_setup)
    deploy: list[tuple[float, int]] = []
    if inputs.calibration is not None:
        from ask4help.evaluation.calibration import select_config

        swept = {p["param"] for p in out["points"] if p["method"] == "ask4help"}
        for target in cfg.max_help_targets:
            try:
                i = select_config(inputs.calibration, target)
            except Ask4HelpError:  # no configuration asks that little
                continue
            deploy.append((target, i))
            if i not in swept:
                swept.add(i)
                add("extra", "ask4help", i, make_helper=lambda i=i: H.Ask4HelpHelper(inputs.policy, i), reward_config=i)
    out["extra"] = []
    _run_jobs(inputs, cfg, jobs, out, workers)
    extra = out.pop("extra")
    for target, i in deploy:
        row = next(p for p in out["points"] + extra if p["method"] == "ask4help" and p["param"] == i)
        inputs.progress(f"deploy: max help {target}")
        out["deploy"].append({**row, "method": f"--max-help {target}", "param": i})
    return out


def _ablation_configs(cfg: SweepConfig) -> tuple[int, ...]:
    return cfg.reward_configs if cfg.ablation_configs is None else cfg.ablation_configs


_FORKED: tuple | None = None  # (inputs, cfg, jobs) inherited by forked sweep workers


def _job_result(k: int) -> dict:
    import torch

    torch.set_num_threads(1)
    inputs, cfg, jobs = _FORKED
    return _point(inputs, cfg, **jobs[k][3])


def _run_jobs(inputs: SweepInputs, cfg: SweepConfig, jobs: list, out: dict, workers: int) -> None:
    global _FORKED
    if workers == 1 or len(jobs) < 2:
        results = (_point(inputs, cfg, **job[3]) for job in jobs)
        for (table, method, param, _), metrics in zip(jobs, results):
            _record(inputs, out, table, method, param, metrics)
        return
    import multiprocessing as mp

    if "fork" not in mp.get_all_start_methods():
        raise Ask4HelpError("--workers > 1 needs the 'fork' start method (Linux, macOS); use --workers 1 here")
    _FORKED = (inputs, cfg, jobs)
    try:
        with mp.get_context("fork").Pool(min(workers, len(jobs))) as pool:
            for (table, method, param, _), metrics in zip(jobs, pool.imap(_job_result, range(len(jobs)))):
                _record(inputs, out, table, method, param, metrics)
    finally:
        _FORKED = None


def _record(inputs: SweepInputs, out: dict, table: str, method: str, param, metrics: dict) -> None:
    out[table].append({"method": method, "param": param, **metrics})
    if table != "extra":  # extra points are ticked as their deployment rows
        inputs.progress(f"{table}: {method} {param}")


def best_mc_eps(points: list[dict]) -> float:
    """The MC margin with the highest success among those using at most 50% expert help."""
    mc = [p for p in points if p["method"] == "mc" and p["expert_proportion"] <= 0.5] or [
        p for p in points if p["method"] == "mc"
    ]
    return max(mc, key=lambda p: p["success"])["param"]
