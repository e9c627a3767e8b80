"""The success-versus-help sweep: Ask4Help over its reward configurations, NH over p, MC over eps,
plus the agent alone, the expert alone and the hindsight takeover oracle's frontier
(:mod:`ask4help.evaluation.oracle`); every point the mean of R repeats with std.

A sweep is a plan of :class:`Point` values (:func:`plan`, then :func:`plan_dependent` for what
needs the first results) measured by a serial or forked executor (:func:`run_sweep`).

Also the report's extra tables: CE-eps (noisy experts), the M x N heuristic, the budget-20
comparison, and ablations: other Ask4Help policies (trained with the success predictor, or with
other inputs) over the same configurations.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from functools import partial

from ask4help.config import AskRewardConfig, HelpSetup, SweepConfig
from ask4help.errors import Ask4HelpError
from ask4help.evaluation import helpers as H
from ask4help.evaluation.evaluate import aggregate_with_burden, run_helper_who
from ask4help.evaluation.executor import make_executor, warm_engine
from ask4help.evaluation.lanes import AskPoint, HelperPoint
from ask4help.evaluation.metrics import aggregate_repeats
from ask4help.evaluation.oracle import OracleUnavailable, oracle_points
from ask4help.evaluation.selection import has_counts
from ask4help.help.problem import HelpProblem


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
    default = AskRewardConfig()
    if (setup.rewards.r_init_ask, setup.rewards.r_step_ask) != (default.r_init_ask, default.r_step_ask):
        label += f", ask costs {setup.rewards.r_init_ask:g} + {setup.rewards.r_step_ask:g}/step"
    return label + ("" if setup.rewards.scale_by_fail_cost else ", unscaled")


@dataclass
class SweepInputs:
    problem: HelpProblem  # the task, the policy's help setup and the frozen agent
    policy: object
    episodes: Sequence  # fixed episodes of the task, or drawn seeds
    split: str
    ablations: list[Ablation] = field(default_factory=list)  # e.g. trained with the success predictor
    budget_policy: object = None  # an Ask4Help policy trained under the help budget
    budget_setup: HelpSetup | None = None
    calibration: dict | None = (
        None  # the calibration of ``policy`` (calib or train-ask scenes) (for --max-help targets)
    )
    deploy_episodes: dict[str, Sequence] = field(default_factory=dict)  # episodes of each cfg.deploy_splits split
    progress: Callable[[str], None] = field(default=lambda label: None)


@dataclass(frozen=True)
class Point:
    """One point of the sweep: a helper on the task's episodes, ``repeats`` times, in a table row."""

    table: str  # points, ce, mn, budget, ablation (or extra: a deployment target's configuration)
    method: str
    param: object
    make_helper: Callable[[], object]
    setup: HelpSetup | None = None  # None: the inputs' setup
    expert_eps: float | None = None  # a corrupted expert CE-eps
    reward_config: int = 0
    success_predictor: object = None
    split: str | None = None  # None: the inputs' split (a deployment row on another split names it)
    lane: tuple | None = None  # (policy, AskPoint): an Ask4Help point, measured as lanes with its kind


def measure(inputs: SweepInputs, cfg: SweepConfig, point: Point) -> dict:
    """The mean and std over ``cfg.repeats`` seeded repeats of one point."""
    base = replace(inputs.problem, setup=point.setup or inputs.problem.setup)
    split = point.split or inputs.split
    episodes = inputs.episodes if point.split is None else inputs.deploy_episodes[point.split]
    runs = []
    for r in range(cfg.repeats):
        seed = cfg.seed + r
        # None: the task's own expert (so the point may run on the batched engine)
        expert = None if point.expert_eps is None else base.task.corrupted_expert(point.expert_eps, seed=seed)
        problem = replace(base, expert=expert, success_predictor=point.success_predictor, agent_noise=cfg.agent_noise)
        metrics, who = run_helper_who(
            problem,
            point.make_helper(),
            episodes,
            split,
            num_envs=cfg.envs,
            seed=seed,
            engine=cfg.engine,
        )
        runs.append(aggregate_with_burden(metrics, who, seed))
    return aggregate_repeats(runs)


def measure_lanes(inputs: SweepInputs, cfg: SweepConfig, points: list[Point]) -> list[dict]:
    """:func:`measure` of each of ``points`` (of one setup, success predictor and split, with the
    task's expert; Ask4Help points of one policy), every repeat of every point a lane of one loop
    (:func:`~ask4help.evaluation.lanes.run_points_repeats`): a repeat is its seed's own draws, so its
    rows are those of its own loop (``tests/test_lanes.py``), and a job of 8 points steps 5 x 128
    envs at once rather than 128 five times (the committed val sweep's time: docs/benchmarks.md)."""
    from ask4help.evaluation.evaluate import evaluation_engine
    from ask4help.evaluation.lanes import LanePlan, run_points_repeats

    first = points[0]
    setup = first.setup or inputs.problem.setup
    base = replace(
        inputs.problem, setup=setup, expert=None, success_predictor=first.success_predictor, agent_noise="episode"
    )
    split = first.split or inputs.split
    episodes = inputs.episodes if first.split is None else inputs.deploy_episodes[first.split]
    engine = evaluation_engine(base.task, cfg.engine, None, split)
    policy = next((p.lane[0] for p in points if p.lane is not None), None)
    lanes = [p.lane[1] if p.lane is not None else HelperPoint(p.make_helper, p.reward_config) for p in points]
    seeds = [cfg.seed + r for r in range(cfg.repeats)]
    plan = LanePlan(envs=cfg.envs, seed=seeds[0], engine=engine, lanes_per_loop=10**9)  # the job is one loop
    per_seed = run_points_repeats(base, policy, lanes, episodes, split, seeds, plan)
    return [
        aggregate_repeats([aggregate_with_burden(*runs[k], seed) for runs, seed in zip(per_seed, seeds, strict=True)])
        for k in range(len(points))
    ]


def lane_jobs(points: list[Point], cfg: SweepConfig) -> list[list[Point]]:
    """``points`` as jobs, in order of their first point: points that can share a loop (the same
    setup, success predictor and split, the task's expert, common random numbers; Ask4Help points
    of one policy, other helpers together) in chunks of about
    :data:`~ask4help.evaluation.lanes.LANES_PER_LOOP` envs per repeat (a job's loop holds every
    repeat: ``repeats`` times as many envs); a point with a corrupted expert alone."""
    from ask4help.evaluation.lanes import LANES_PER_LOOP

    per_loop = max(1, LANES_PER_LOOP // max(1, cfg.envs))
    jobs: list[list[Point]] = []
    open_jobs: dict[tuple, list[Point]] = {}
    for pt in points:
        if pt.expert_eps is not None or cfg.agent_noise != "episode":
            jobs.append([pt])
            continue
        policy = None if pt.lane is None else id(pt.lane[0])
        key = (policy, id(pt.setup), id(pt.success_predictor), pt.split)
        job = open_jobs.get(key)
        if job is None or len(job) >= per_loop:
            job = open_jobs[key] = []
            jobs.append(job)
        job.append(pt)
    return jobs


def measure_job(inputs: SweepInputs, cfg: SweepConfig, job: list[Point]) -> list[dict]:
    laned = job[0].expert_eps is None and cfg.agent_noise == "episode"
    return measure_lanes(inputs, cfg, job) if laned else [measure(inputs, cfg, job[0])]


def _chosen(cfg: SweepConfig) -> int:
    return cfg.report_config if cfg.report_config is not None else cfg.reward_configs[len(cfg.reward_configs) // 2]


def _budget_setup(inputs: SweepInputs, cfg: SweepConfig) -> HelpSetup:
    setup = inputs.problem.setup
    return replace(setup, loop=replace(setup.loop, budget=cfg.budget))


def plan(inputs: SweepInputs, cfg: SweepConfig) -> list[Point]:
    """Every point that depends on nothing else, in report order."""
    pol, chosen = inputs.policy, _chosen(cfg)
    pts = [
        Point("points", "ask4help", i, partial(H.Ask4HelpHelper, pol, i), reward_config=i, lane=(pol, AskPoint(i)))
        for i in cfg.reward_configs
    ]
    if inputs.calibration is not None and cfg.threshold_points > 0:
        from ask4help.evaluation.calibration import frontier_points, gap_points

        even = frontier_points(inputs.calibration, cfg.threshold_points)
        fill = gap_points(inputs.calibration, cfg.gap_points, (*cfg.reward_configs, *even))
        pts += [_at(pol, label) for label in even + fill]
    pts += [Point("points", "nh", p, partial(H.NaiveHelper, p)) for p in cfg.nh_p]
    pts += [Point("points", "mc", e, partial(H.ModelConfusion, e)) for e in cfg.mc_eps]
    pts += [Point("points", "none", None, H.NoHelp), Point("points", "expert", None, H.ExpertOnly)]
    pts += [
        Point("ce", "ask4help", e, partial(H.Ask4HelpHelper, pol, chosen), expert_eps=e, reward_config=chosen)
        for e in cfg.ce_eps
    ]
    pts += [Point("mn", "mn", f"{m}x{n}", partial(H.HeuristicMN, m, n)) for m in cfg.mn for n in cfg.mn]
    pts.append(
        Point(
            "budget",
            "ask4help (trained without budget)",
            chosen,
            partial(H.Ask4HelpHelper, pol, chosen),
            setup=_budget_setup(inputs, cfg),
            reward_config=chosen,
            lane=(pol, AskPoint(chosen)),
        )
    )
    if inputs.budget_policy is not None:
        bs = replace(inputs.budget_setup, loop=replace(inputs.budget_setup.loop, budget=cfg.budget))
        pts.append(
            Point(
                "budget",
                "ask4help (trained with budget)",
                chosen,
                partial(H.Ask4HelpHelper, inputs.budget_policy, chosen),
                setup=bs,
                reward_config=chosen,
                lane=(inputs.budget_policy, AskPoint(chosen)),
            )
        )
    pts += [
        Point(
            "ablation",
            ab.label,
            i,
            partial(H.Ask4HelpHelper, ab.policy, i),
            setup=ab.setup,
            reward_config=i,
            success_predictor=ab.success_predictor,
            lane=(ab.policy, AskPoint(i)),
        )
        for ab in inputs.ablations
        for i in _ablation_configs(cfg)
    ]
    return pts


def _at(policy, label, table: str = "points", split: str | None = None) -> Point:
    """The Ask4Help point at an operating point's label (a configuration ``i``, or ``"i@t"``)."""
    from ask4help.evaluation.operating_points import parse_point

    i, t = parse_point(label)
    return Point(
        table,
        "ask4help",
        label,
        partial(H.ask4help_at, policy, label),
        reward_config=i,
        split=split,
        lane=(policy, AskPoint(i, t)),
    )


def deploy_picks(inputs: SweepInputs, cfg: SweepConfig) -> list[tuple[str, float, object]]:
    """The deployment rows' ``(flag, target, operating point label)``: each ``--max-help`` target
    (by ``cfg.max_help_rule``) and, for a calibration with counts, each ``--target-success`` one, picked
    on the calibration; a target no operating point meets (or whose bound none clears) has no row."""
    if inputs.calibration is None:
        return []
    from ask4help.evaluation.selection import pick_max_help, select_for_success

    cal, pick, how = inputs.calibration, cfg.deploy_thresholds, cfg.deploy_selection
    level = None if cfg.max_help_rule == "estimate" else cfg.confidence
    wanted = [
        ("--max-help", t, lambda t: pick_max_help(cal, t, level, pick, how, cfg.max_help_rule).label)
        for t in cfg.max_help_targets
    ]
    if has_counts(cal):
        wanted += [
            ("--target-success", t, lambda t: select_for_success(cal, t, cfg.confidence, pick, how))
            for t in cfg.success_targets
        ]
    deploy = []
    for flag, target, select in wanted:
        try:
            deploy.append((flag, target, select(target)))
        except Ask4HelpError:  # no configuration asks that little (or reaches that success)
            continue
    return deploy


def plan_dependent(inputs: SweepInputs, cfg: SweepConfig, out: dict) -> tuple[list[Point], list[tuple], tuple]:
    """The points that depend on the first results: the budget row of the best MC margin, and the
    configurations of deployment targets (``--max-help``, ``--target-success``) that were not
    swept; with the ``(flag, target, configuration)`` of the deployment rows (:func:`deploy_picks`)
    and the stage that names these points as data (:func:`stage_points` rebuilds them from it)."""
    from ask4help.evaluation.operating_points import sort_key

    deploy = deploy_picks(inputs, cfg)
    swept = {p["param"] for p in out["points"] if p["method"] == "ask4help"}
    new = tuple(dict.fromkeys(i for _, _, i in deploy if i not in swept))
    on_splits = tuple(sorted({i for _, _, i in deploy}, key=sort_key)) if cfg.deploy_splits else ()
    stage = ("dependent", best_mc_eps(out["points"]), new, on_splits)
    return stage_points(inputs, cfg, stage), deploy, stage


def stage_points(inputs: SweepInputs, cfg: SweepConfig, stage: tuple) -> list[Point]:
    """The points of a stage of the sweep, from the stage as data: ``("plan",)``, every point of
    :func:`plan`; ``("dependent", mc_eps, labels, split_labels)``, the budget row of MC at
    ``mc_eps``, the Ask4Help points at ``labels`` (deployment targets not swept) and those at
    ``split_labels`` on each of ``cfg.deploy_splits``. The same inputs give the same points in the
    same order, so a job names its points by their index here (:mod:`ask4help.evaluation.sweep_jobs`)."""
    if stage[0] == "plan":
        return plan(inputs, cfg)
    _, mc_eps, labels, split_labels = stage
    pts = [Point("budget", "mc", mc_eps, partial(H.ModelConfusion, mc_eps), setup=_budget_setup(inputs, cfg))]
    pts += [_at(inputs.policy, i, "extra") for i in labels]
    pts += [_at(inputs.policy, i, "extra", split) for split in cfg.deploy_splits for i in split_labels]
    return pts


def count_points(inputs: SweepInputs, cfg: SweepConfig) -> int:
    """How many progress ticks :func:`run_sweep` gives (for a progress bar)."""
    n = len(plan(inputs, cfg)) + 1 + int(cfg.oracle)
    return n + len(deploy_picks(inputs, cfg)) * (1 + len(cfg.deploy_splits))


#: How a sweep's jobs are measured: ``(stage, points, jobs, done)`` -> each job's metrics (one dict
#: per point), in the order of ``jobs``, calling ``done(k)`` as ``jobs[k]`` comes back; ``jobs`` are
#: :func:`lane_jobs` of the stage's ``points``.
MeasureJobs = Callable[[tuple, list[Point], list[list[Point]], Callable[[int], None]], Sequence[list[dict]]]


def run_sweep(
    inputs: SweepInputs, cfg: SweepConfig, workers: int = 1, measure_jobs: MeasureJobs | None = None
) -> dict:
    """Every point of the report; ``{"points": [...], "ce": [...], "mn": [...], "budget": [...],
    "ablation": [...], "deploy": [...], "deploy_other": [...]}``, each entry ``{"method", "param",
    <metrics>}``; ``deploy_other`` holds the deployment rows measured on ``cfg.deploy_splits``, each
    with its ``split``.

    Points are independent and seeded, so ``workers > 1`` measures them in forked processes
    (:mod:`ask4help.evaluation.executor`) with identical results, in the same order;
    ``measure_jobs`` measures the jobs elsewhere instead (e.g. as data on Ray:
    :func:`ask4help.evaluation.sweep_jobs.job_measure`); the oracle's traces stay here."""
    from ask4help.evaluation.evaluate import evaluation_engine, warm_agent_alone

    executor = make_executor(workers)
    # what every worker of every stage would build again, built once here before they fork: the
    # frames the split's engine looks up (3D), and the agent alone at each repeat's seed
    engine = evaluation_engine(inputs.problem.task, cfg.engine, None, inputs.split)
    warm_engine(inputs.problem.task, inputs.split, engine, executor)
    seeds = [cfg.seed + r for r in range(cfg.repeats)]
    warm_agent_alone(inputs.problem, inputs.episodes, inputs.split, cfg.envs, seeds, engine, executor)
    tables = ("points", "ce", "mn", "budget", "ablation", "deploy", "deploy_other", "extra")
    out: dict[str, list] = {table: [] for table in tables}

    def local(stage, points, jobs, done) -> list[list[dict]]:
        results = []
        for k, metrics in enumerate(executor.map(partial(measure_job, inputs, cfg), jobs)):
            results.append(metrics)
            done(k)
        return results

    def execute(stage: tuple, points: list[Point]) -> None:
        jobs = lane_jobs(points, cfg)  # rows are written in plan order, whatever order jobs end in

        def done(k: int) -> None:
            for pt in jobs[k]:
                if pt.table != "extra":  # extra points are ticked as their deployment rows
                    inputs.progress(f"{pt.table}: {pt.method} {pt.param}")

        measured = {}
        for job, results in zip(jobs, (measure_jobs or local)(stage, points, jobs, done), strict=True):
            for pt, metrics in zip(job, results, strict=True):
                measured[id(pt)] = metrics
        for pt in points:
            extra = {} if pt.split is None else {"split": pt.split}
            out[pt.table].append({"method": pt.method, "param": pt.param, **measured[id(pt)], **extra})

    execute(("plan",), plan(inputs, cfg))
    if cfg.oracle:
        try:
            out["points"] += oracle_points(
                inputs.problem, inputs.episodes, inputs.split, repeats=cfg.repeats, seed=cfg.seed, executor=executor
            )
            inputs.progress("points: oracle")
        except OracleUnavailable as e:  # a task whose env has no get_state / set_state
            inputs.progress(f"points: oracle skipped ({e})")
    dependent, deploy, stage = plan_dependent(inputs, cfg, out)
    execute(stage, dependent)
    extra = out.pop("extra")
    for flag, target, i in deploy:
        row = next(
            p for p in out["points"] + extra if p["method"] == "ask4help" and p["param"] == i and "split" not in p
        )
        inputs.progress(f"deploy: {flag} {target}")
        out["deploy"].append({**row, "method": f"{flag} {target}", "param": i})
    for split in cfg.deploy_splits:
        for flag, target, i in deploy:
            row = next(p for p in extra if p["param"] == i and p.get("split") == split)
            inputs.progress(f"deploy on {split}: {flag} {target}")
            out["deploy_other"].append({**row, "method": f"{flag} {target}", "param": i})
    if not cfg.deploy_splits:
        del out["deploy_other"]
    return out


def _ablation_configs(cfg: SweepConfig) -> tuple[int, ...]:
    return cfg.reward_configs if cfg.ablation_configs is None else cfg.ablation_configs


def best_mc_eps(points: list[dict]) -> float:
    """The MC margin with the highest success among those using at most 50% expert help."""
    mc = [p for p in points if p["method"] == "mc" and p["expert_proportion"] <= 0.5] or [
        p for p in points if p["method"] == "mc"
    ]
    return max(mc, key=lambda p: p["success"])["param"]
