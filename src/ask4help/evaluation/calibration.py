"""Deployment by target: pick the reward configuration for what the user needs.

Each configuration's success and expert proportion are measured on calibration episodes and
stored next to the policy as ``<policy>.calibration.json`` by ``ask4help calibrate`` (with the
success count and the proportion's sample variance, so bounds can be taken at any confidence
later). The episodes come from the ``calib`` scenes (``--split calib``, the default): unseen
scenes from the val/test generator that no training sees and no result is reported on. A bound
promises nothing for episodes unlike the calibration's, and the policy's own training scenes
(``train-ask``, what calibrations before 2026-12-22 used, still accepted with ``--split
train-ask``) are unlike unseen ones for the policy: on ObjectNav the agent alone succeeds as
often on train-ask as on val (42.3% / 42.7%), but the shipped policy at ``22@0.995`` succeeds in
98.0% of train-ask, 93.5% of calib and 91.5% of val episodes, and the held-out pick on a
train-ask calibration missed ``--target-success 0.95`` on val and test. Never val or test.

How a point is picked from a calibration for a target: :mod:`ask4help.evaluation.selection`.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Annotated, Literal, NotRequired

import numpy as np
from pydantic import Field
from typing_extensions import TypedDict

from ask4help.config import CalibrationPlan
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.evaluation.lanes import LANES_PER_LOOP, AskPoint, LanePlan, run_lanes
from ask4help.evaluation.metrics import aggregate
from ask4help.evaluation.operating_points import check_threshold, point_label, row_label, sort_key
from ask4help.evaluation.selection import frontier_order
from ask4help.help.problem import HelpProblem
from ask4help.help.rewards import mean_episode_return
from ask4help.tasks import Task

CALIBRATION_SPLIT = "calib"  # the default: unseen scenes no training sees (envs/splits.py)
CALIBRATION_SPLITS = ("calib", "train-ask")  # train-ask: what files from before 2026-12-22 were measured on


def calibration_split(task: Task, split: str | None = None) -> str:
    """Where a calibration of ``task`` is measured: ``split`` if a calibration may be (calib or
    train-ask; never val or test, which report results) and the task has it; by default calib, or
    train-ask for a task that defines no calib split (a user's task may not)."""
    if split is None:
        return CALIBRATION_SPLIT if CALIBRATION_SPLIT in task.splits else "train-ask"
    if split not in CALIBRATION_SPLITS:
        raise UnknownChoiceError("calibration split", split, CALIBRATION_SPLITS)
    return task.check_split(split)


_Fraction = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
CalibrationRow = TypedDict(
    "CalibrationRow",
    {
        "reward_config": Annotated[int, Field(ge=0)],
        # decisions: ask exactly when P(expert) > ask_threshold (absent: sampled, the paper's)
        "ask_threshold": NotRequired[Annotated[float, Field(gt=0, lt=1, allow_inf_nan=False)]],
        "expert_proportion": _Fraction,
        "success": _Fraction,
        "successes": NotRequired[Annotated[int, Field(ge=0)]],  # of ``episodes`` (files from before bounds lack it)
        "expert_proportion_var": NotRequired[Annotated[float, Field(ge=0, allow_inf_nan=False)]],  # sample variance
        # per calibration episode, in order: "1" / "0" for success, and the expert proportion (for resampling)
        "outcomes": NotRequired[Annotated[str, Field(pattern=r"^[01]*$")]],
        "proportions": NotRequired[list[_Fraction]],
        "asked_at_all": NotRequired[_Fraction],
        "expert_actions": NotRequired[Annotated[float, Field(ge=0, allow_inf_nan=False)]],
        "return": NotRequired[float],
    },
)


class OracleRow(TypedDict):
    """One point of the takeover oracle's frontier on the calibration episodes (``calibrate --oracle``)."""

    success: _Fraction
    expert_proportion: _Fraction


class CalibrationFile(TypedDict):
    """The schema of ``<policy>.calibration.json`` (checked whenever it is read)."""

    split: Literal["calib", "train-ask"]  # CALIBRATION_SPLITS
    episodes: Annotated[int, Field(ge=1)]
    seed: int
    configs: Annotated[list[CalibrationRow], Field(min_length=1)]
    success_predictor: NotRequired[str]
    oracle: NotRequired[list[OracleRow]]
    # the help loop the rows were measured on (files from before 2026-12-18 lack it); "cached" rows may
    # differ from the others' where float rounding flips a rare sample (evaluation/evaluate.py)
    engine: NotRequired[Literal["batched", "reference", "cached"]]
    # ``weights_checksum`` of what the rows were measured with (files from before 2026-12-19 lack them)
    policy_checksum: NotRequired[str]
    agent_checksum: NotRequired[str]
    success_predictor_checksum: NotRequired[str]


def calibration_path(policy_path: str | Path) -> Path:
    p = Path(policy_path)
    return p.with_name(p.name.removesuffix(".safetensors") + ".calibration.json")


CALIBRATION_EPISODES = CalibrationPlan.episodes


def calibration_episodes(task: Task, episodes: int, seed: int, split: str | None = None) -> list:
    """The calibration's episodes on ``split``: ``episodes`` spread over a fixed list (every scene),
    or drawn by seed."""
    from ask4help.evaluation.episodes import strided_episodes

    return strided_episodes(task, calibration_split(task, split), episodes, seed)


def calibration_oracle(
    problem: HelpProblem, episodes: int, seed: int = 0, executor=None, progress=None, split: str | None = None
) -> list[dict]:
    """The hindsight takeover oracle's frontier (:mod:`ask4help.evaluation.oracle`) on the same
    calibration episodes: ``[{"success", "expert_proportion"}, ...]``, the yardstick a policy's
    calibrated curve is compared with before any val episode is seen (:func:`oracle_ratios`);
    ``progress(i)`` is called as each episode's trace comes back."""
    from ask4help.evaluation.oracle import oracle_points

    split = calibration_split(problem.task, split)
    chosen = calibration_episodes(problem.task, episodes, seed, split)
    rows = oracle_points(problem, chosen, split, seed=seed, executor=executor, progress=progress)
    return [{"success": r["success"], "expert_proportion": r["expert_proportion"]} for r in rows]


RATIO_LEVELS = (0.6, 0.7, 0.8, 0.9, 0.95, 0.99)


def oracle_ratios(calibration: dict, levels=RATIO_LEVELS) -> list[dict]:
    """Per success level: the least calibrated expert proportion of a configuration reaching it,
    the oracle's (from ``calibrate --oracle``) and their ratio (None where either never reaches it)."""

    def least(rows, level):
        ok = [r["expert_proportion"] for r in rows if r["success"] >= level - 1e-12]
        return min(ok) if ok else None

    out = []
    for level in levels:
        ours, oracle = least(calibration["configs"], level), least(calibration.get("oracle", []), level)
        ratio = ours / oracle if ours is not None and oracle else None
        out.append({"success": level, "ask4help": ours, "oracle": oracle, "ratio": ratio})
    return out


def largest_success_gap(calibration: dict) -> tuple[float, float]:
    """The widest gap of success between neighbouring configurations (sorted by success), as
    ``(lower, upper)``: where no configuration offers a success level in between."""
    succ = sorted(r["success"] for r in calibration["configs"])
    if len(succ) < 2:
        return (succ[0], succ[0])
    k = max(range(len(succ) - 1), key=lambda j: succ[j + 1] - succ[j])
    return (succ[k], succ[k + 1])


def calibrate(
    problem: HelpProblem,
    policy,
    plan: CalibrationPlan = CalibrationPlan(),
    executor=None,
    progress=None,
    keep: dict | None = None,
) -> dict:
    """Expert proportion and success of every reward configuration of ``policy`` on the plan's
    episodes (with the problem's success predictor, which the policy reads if it was trained with
    one), and of every configuration at each ask threshold of the plan. A calibration is measured
    with the task's own expert and the loop's batch agent noise, whatever the problem's. The points
    are measured as chunks of lanes, each chunk its own seeded job, so ``executor``
    (:func:`ask4help.evaluation.executor.make_executor`) may spread them over processes with the
    same result; the plan's ``engine`` is the help loop's (the same result on either, but for
    ``cached``: :func:`ask4help.evaluation.evaluate.evaluation_engine`), recorded in the result;
    ``progress(label)`` is called with each row's operating point as it comes back.

    ``keep``: a calibration of the same policy and agent on the same episodes (``calibrate
    --extend``; :func:`check_extendable`): its rows are reused, its thresholds join ``thresholds``
    and only the operating points it lacks are measured. Rows are in a fixed order (the
    configurations, then each configuration's thresholds from the highest), so the result is the
    file one run measuring every point would write.

    The same calibration as jobs that are plain data (checkpoints by path and sha256, the task by
    reference: what a Ray worker can run): :func:`calibration_layout`, then
    :func:`ask4help.evaluation.jobs.calibration_jobs` and :func:`merge_calibration`."""
    from ask4help.evaluation.executor import SerialExecutor, warm_engine

    layout = calibration_layout(problem, plan, keep)
    warm_engine(layout.problem.task, layout.split, layout.engine, executor)  # before the chunks' workers fork
    measure = partial(_measure_rows, layout.problem, policy, layout.episodes, layout.split, plan, layout.engine)
    measured = []
    for rows in (executor or SerialExecutor()).map(measure, layout.chunks):
        measured.append(rows)
        if progress is not None:
            for row in rows:
                progress(row_label(row))
    return merge_calibration(layout, measured)


@dataclass(frozen=True)
class CalibrationLayout:
    """What a calibration measures, resolved: the problem as calibrations measure it, the split, the
    help loop, the episodes, every operating point in the file's order (``points``: ``(i, t)``),
    the rows kept from ``--extend`` by label, and the points still to measure cut into chunks (one
    loop of lanes, one job each)."""

    problem: HelpProblem
    split: str
    engine: str
    episodes: list
    seed: int
    points: list
    kept: dict
    chunks: list


def calibration_layout(problem: HelpProblem, plan: CalibrationPlan, keep: dict | None = None) -> CalibrationLayout:
    """The operating points of a calibration of ``problem``'s setup under ``plan`` and their chunks
    (see :func:`calibrate`, whose checks of ``keep`` these are)."""
    from ask4help.evaluation.evaluate import evaluation_engine

    problem = replace(problem, expert=None, agent_noise="episode")
    task, setup, seed = problem.task, problem.setup, plan.seed
    split = calibration_split(task, plan.split)
    engine = evaluation_engine(task, plan.engine, None, split)
    chosen = calibration_episodes(task, plan.episodes, seed, split)
    kept = {row_label(r): r for r in (keep or {}).get("configs", [])}
    thresholds = [check_threshold(t) for t in plan.thresholds] + [
        r["ask_threshold"] for r in kept.values() if "ask_threshold" in r
    ]
    thresholds = sorted(set(thresholds), reverse=True)
    configs = range(len(setup.rewards.fail_costs))
    jobs = [(i, None) for i in configs] + [(i, t) for i in configs for t in thresholds]
    if keep is not None:
        check_extendable(keep, episodes=len(chosen), seed=seed, engine=engine, split=split)
        unknown = set(kept) - {point_label(i, t) for i, t in jobs}
        if unknown:
            raise Ask4HelpError(
                f"--extend: the calibration beside the policy has operating points the policy lacks "
                f"({', '.join(map(str, sorted(unknown, key=sort_key)[:3]))}): recalibrate without --extend"
            )
    todo = [job for job in jobs if point_label(*job) not in kept]
    # the points as lanes of loops of about LANES_PER_LOOP envs (evaluation/lanes.py); a chunk is a job
    lanes = plan.lanes_per_job or LANES_PER_LOOP
    per_loop = max(1, lanes // max(1, min(plan.envs, len(chosen))))
    chunks = [todo[k : k + per_loop] for k in range(0, len(todo), per_loop)]
    return CalibrationLayout(problem, split, engine, chosen, seed, jobs, kept, chunks)


def merge_calibration(layout: CalibrationLayout, measured: list[list[dict]]) -> dict:
    """The calibration file's content from each chunk's rows (in the order of ``layout.chunks``) and
    the kept rows, in the file's order of points whatever measured which chunk where."""
    if len(measured) != len(layout.chunks):
        raise Ask4HelpError(f"a calibration needs the rows of {len(layout.chunks)} jobs, got {len(measured)}")
    by_label = {row_label(row): row for rows in measured for row in rows}
    rows = [layout.kept.get(point_label(*p)) or by_label[point_label(*p)] for p in layout.points]
    return {
        "split": layout.split,
        "episodes": len(layout.episodes),
        "seed": layout.seed,
        "engine": layout.engine,
        "configs": rows,
    }


def measure_chunk(problem: HelpProblem, policy, plan: CalibrationPlan, points) -> list[dict]:
    """The calibration rows of the operating points ``points`` (one chunk of :func:`calibration_layout`)
    of ``policy`` under ``plan``: what :func:`calibrate` measures for them (a worker's job)."""
    layout = calibration_layout(problem, replace(plan, thresholds=()))
    return _measure_rows(layout.problem, policy, layout.episodes, layout.split, plan, layout.engine, list(points))


def _measure_rows(
    problem: HelpProblem, policy, episodes: list, split: str, plan: CalibrationPlan, engine: str, jobs
) -> list[dict]:
    """The calibration rows of ``jobs`` (``(i, t)``: configuration ``i`` of ``policy`` at ask threshold
    ``t``, or sampled where None), measured as lanes of one loop on ``episodes``."""
    points = [AskPoint(i, t) for i, t in jobs]
    lanes = LanePlan(envs=plan.envs, seed=plan.seed, engine=engine, lanes_per_loop=10**9)  # the chunk is one loop
    per_point = run_lanes(problem, policy, points, episodes, split, lanes)
    return [_row(problem, i, t, rows) for (i, t), (rows, _) in zip(jobs, per_point, strict=True)]


def _row(problem: HelpProblem, i: int, t: float | None, per_episode: list[dict]) -> dict:
    """Configuration ``i`` (at ask threshold ``t``)'s row from its per-episode metrics: success count,
    outcomes and per-episode proportions beside the means."""
    m = aggregate(per_episode)
    ep = np.array([e["expert_proportion"] for e in per_episode])
    return {
        "reward_config": i,
        **({} if t is None else {"ask_threshold": t}),
        "expert_proportion": m["expert_proportion"],
        "success": m["success"],
        "successes": int(sum(e["success"] == 1.0 for e in per_episode)),
        "expert_proportion_var": float(ep.var(ddof=1)) if len(ep) > 1 else 0.0,
        "outcomes": "".join("1" if e["success"] == 1.0 else "0" for e in per_episode),
        "proportions": [round(float(x), 5) for x in ep],
        "asked_at_all": m["asked_at_all"],
        "expert_actions": m["expert_actions"],
        "return": mean_episode_return(problem.setup.rewards, i, m),
    }


def check_extendable(
    calibration: dict, *, episodes: int, seed: int, engine: str, split: str, checksums: dict | None = None
) -> None:
    """Refuse (one line) to extend a calibration measured on other episodes, with another seed or
    engine, or (where it records them: files from 2026-12-19 on) for other weights: its rows would
    not be the rows of this run."""

    def numbers(e: str) -> str:  # batched == reference, tested
        return "cached" if e == "cached" else "exact"

    want = {"split": split, "episodes": episodes, "seed": seed, "engine": engine}
    if checksums is not None and "policy_checksum" in calibration:  # files before 2026-12-19 have none: trusted
        want |= {k: checksums.get(k) for k in ("policy_checksum", "agent_checksum", "success_predictor_checksum")}
    for key, value in want.items():
        have = calibration.get(key)
        if have != value and not (key == "engine" and numbers(have) == numbers(value)):
            raise Ask4HelpError(
                f"--extend: the calibration beside the policy has {key} {have!r}, this run {value!r}: "
                f"extend it with the same settings, or recalibrate without --extend"
            )


def spread_configs(calibration: dict, k: int = 8) -> tuple[int, ...]:
    """``k`` configurations that spread over the calibrated success-versus-help frontier (what
    ``ask4help demo`` sweeps when the policy has a calibration): the configurations no other one
    beats on both success and help (the lowest index among equal points), the nearest to ``k``
    evenly spaced success levels from the least to the most; then, if the frontier has fewer than
    ``k``, the others evenly by calibrated help (rows at an ask threshold are not configurations:
    see :func:`frontier_points`). Chosen on train-ask, so a demo on val peeks at nothing; an
    index-based grid misses the informative configurations of a policy whose configurations are
    not monotone in their index."""
    rows = [r for r in calibration["configs"] if "ask_threshold" not in r]  # the configurations themselves
    key = {r["reward_config"]: (r["expert_proportion"], r["success"]) for r in rows}
    front = []
    for r in rows:
        ep, sr = key[r["reward_config"]]
        beaten = any((e <= ep and s >= sr and (e, s) != (ep, sr)) for e, s in key.values())
        if not beaten and all(key[c] != (ep, sr) for c in front):
            front.append(r["reward_config"])
    lo, hi = min(key[c][1] for c in front), max(key[c][1] for c in front)
    chosen: list[int] = []
    for j in range(min(k, len(front))):
        level = lo + (hi - lo) * j / max(1, k - 1)
        left = [c for c in front if c not in chosen]
        chosen.append(min(left, key=lambda c: (abs(key[c][1] - level), key[c][0], c)))
    rest = sorted((c for c in key if c not in chosen), key=lambda c: (key[c][0], c))
    need = min(k - len(chosen), len(rest))
    if need > 0:
        chosen += [rest[round(j * (len(rest) - 1) / max(1, need - 1))] for j in range(need)]
    return tuple(sorted(set(chosen)))


def frontier_points(calibration: dict, k: int | None = None) -> list:
    """The labels of the calibrated operating points at an ask threshold that no other operating
    point beats on both success and help (the least help for its success), in order of help; with
    ``k``, at most ``k`` of them, the nearest to ``k`` evenly spaced success levels (what a sweep
    adds to the configurations it sweeps: chosen on train-ask; :func:`gap_points` adds more where
    success levels are still far apart)."""
    rows = calibration["configs"]
    order = frontier_order(
        np.array([r["success"] for r in rows]),
        np.array([r["expert_proportion"] for r in rows]),
        [sort_key(row_label(r)) for r in rows],
    )
    front = [rows[j] for j in order if "ask_threshold" in rows[j]]
    if k is not None and len(front) > k:
        lo, hi = front[0]["success"], front[-1]["success"]
        chosen: list[int] = []
        for j in range(k):
            level = lo + (hi - lo) * j / max(1, k - 1)
            left = [n for n in range(len(front)) if n not in chosen]
            chosen.append(min(left, key=lambda n: (abs(front[n]["success"] - level), n)))
        front = [front[n] for n in sorted(chosen)]
    return [row_label(r) for r in front]


def gap_points(calibration: dict, k: int, around=()) -> list:
    """Up to ``k`` more thresholded frontier points (:func:`frontier_points`), each filling the
    widest gap of calibrated success left between the points ``around`` (labels: the
    configurations a sweep sweeps and the points it already adds) and those chosen so far: the
    frontier point nearest the middle of the widest gap that has one inside (then the less help).
    In order of help; fewer than ``k`` when no gap has a frontier point left inside. Points of
    ``around`` the calibration has no row for are left out of the gaps.

    Why both rules (measured on ObjectNav, the paper grid's 30 configurations): the 8 evenly spaced
    points left 12.2 points of success between neighbours on test (72.9 -> 85.1%; on train-ask
    8.7, 82.3 -> 91.0%, besides 9.0 between two configurations with no frontier point inside);
    8 gap-filling points instead left 7.9 on test but were further from the frontier (2.6x the
    oracle's help at 90% success on test against 2.2x). Sweeps take the evenly spaced points,
    then these (4 by default: on train-ask the widest fillable gap is then 4.0 points)."""
    if k < 0:
        raise Ask4HelpError(f"the number of gap points must be >= 0, got {k}")
    rows = calibration["configs"]
    success = {row_label(r): r["success"] for r in rows}
    help_of = {row_label(r): r["expert_proportion"] for r in rows}
    around = [x for x in around if x in success]  # a swept point the calibration lacks has no level to keep apart
    taken = set(around)
    front = [x for x in frontier_points(calibration) if x not in taken]
    chosen: list = []
    while len(chosen) < k:
        levels = sorted({success[x] for x in around} | {success[x] for x in chosen})
        pick = None
        for lo, hi in sorted(zip(levels, levels[1:]), key=lambda g: g[0] - g[1]):  # the widest first
            inside = [x for x in front if x not in chosen and lo < success[x] < hi]
            if inside:
                mid = (lo + hi) / 2
                pick = min(inside, key=lambda x: (abs(success[x] - mid), help_of[x], sort_key(x)))
                break
        if pick is None:
            break
        chosen.append(pick)
    return [x for x in front if x in chosen]


def load_calibration(policy_path: str | Path, num_configs: int | None = None) -> dict | None:
    """The calibration stored beside a policy (None when there is none), every field checked
    (with ``num_configs``, also that each row's configuration exists in the policy)."""
    from ask4help.validation import parse, read_json_file

    path = calibration_path(policy_path)
    if not path.exists():
        return None
    where = f"calibration file {path}"
    data = read_json_file(path, where)
    parse(CalibrationFile, data, where)
    for k, r in enumerate(data["configs"]):
        for key in ("outcomes", "proportions"):
            if key in r and len(r[key]) != data["episodes"]:
                raise Ask4HelpError(
                    f"{where}: configs.{k}.{key}: {len(r[key])} entries, expected one per episode ({data['episodes']})"
                )
    if num_configs is not None:
        bad = [r["reward_config"] for r in data["configs"] if r["reward_config"] >= num_configs]
        if bad:
            raise Ask4HelpError(
                f"{where}: configs: reward_config {bad[0]} does not exist in the policy "
                f"(it has 0..{num_configs - 1}); recalibrate with ask4help calibrate"
            )
    return data
