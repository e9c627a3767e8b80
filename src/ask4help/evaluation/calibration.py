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

- ``--target-success S --confidence C``: the configuration with the least calibrated help whose
  success has an exact (Clopper-Pearson) lower confidence bound >= S: if the calibration
  episodes are a fair sample of the deployment episodes, the chosen configuration's success falls
  below S with probability at most 1 - C (see :mod:`ask4help.evaluation.bounds`).
- ``--max-help F --confidence C``: the configuration with the most calibrated help whose expert
  proportion has an empirical-Bernstein upper bound <= F. Without ``--confidence`` the point
  estimate is used (the largest measured proportion not above F), as before bounds existed.

Rows are operating points (:mod:`ask4help.evaluation.operating_points`): every configuration with
sampled decisions, and, with ``calibrate --thresholds``, every configuration at each ask threshold
(a row with ``ask_threshold``). A selection returns the point's label (``i`` or ``"i@t"``); it
picks among the configurations, or, asked to (``--pick-thresholds``), among all rows.

Two ways to select (``--selection``):

- ``bound``: one bound per candidate, and the least help whose bound clears the target. Each
  bound holds at its confidence on its own, but the cheapest of many candidates that clear is the
  one the calibration episodes flatter most (the winner's curse): with K candidates the chance
  that the chosen one is below the target can approach K times ``1 - confidence``. Fine for the
  30 configurations (measured on ObjectNav val and test: every target met), not for 300 points.
- ``held-out``: the calibration episodes are split in two halves (even and odd positions; the
  episodes are spread over every calibration scene in order, so both halves cover every scene).
  The first half only *orders* the candidates: its success-versus-help frontier, from the most
  help to the least (``--max-help``: from the least to the most). The second half *tests* them in
  that order, each at level ``1 - confidence``, and the walk stops at the first that fails; the
  pick is the last that passed. This is fixed-sequence testing (the ordering does not depend on
  the tested half), as in Learn then Test (Angelopoulos et al., 2021): with probability at least
  ``confidence`` *every* point that passed is at the target, so the pick is too, however many
  candidates there are. It costs half the episodes for each bound.

``auto`` (the default) is ``held-out`` when picking among thresholded points and ``bound`` among
the configurations.

How many episodes: with no failure at all, the lower bound at 90% confidence reaches 0.95 only from
45 episodes and 0.99 from 230; a configuration with true success 0.97 needs about 400 for its
bound to clear 0.95, hence ``calibrate --episodes 400`` by default (KnowNo used ~400 too).
"""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path

from pydantic import Field
from typing_extensions import Annotated, Literal, NotRequired, TypedDict

import numpy as np

from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.evaluation.bounds import mean_upper_bound, success_lower_bound
from ask4help.evaluation.evaluate import run_helper
from ask4help.evaluation.helpers import Ask4HelpHelper
from ask4help.evaluation.metrics import aggregate
from ask4help.evaluation.operating_points import check_threshold, describe, point_label, sort_key
from ask4help.help.rewards import mean_episode_return
from ask4help.config import CalibrationPlan
from ask4help.help.problem import HelpProblem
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
CalibrationRow = TypedDict("CalibrationRow", {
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
})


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
    """The calibration's episodes on ``split``: ``episodes`` spread over a fixed list (every scene), or drawn by seed."""
    if episodes < 1:
        raise Ask4HelpError(f"--episodes must be at least 1, got {episodes}")
    split = calibration_split(task, split)
    if task.has_fixed_episodes(split):
        pool = task.episodes(split)
        return pool[:: max(1, len(pool) // episodes)][:episodes]
    return task.episodes(split, episodes, seed)


def calibration_oracle(problem: HelpProblem, episodes: int, seed: int = 0, executor=None, progress=None,
                       split: str | None = None) -> list[dict]:
    """The hindsight takeover oracle's frontier (:mod:`ask4help.evaluation.oracle`) on the same
    calibration episodes: ``[{"success", "expert_proportion"}, ...]``, the yardstick a policy's
    calibrated curve is compared with before any val episode is seen (:func:`oracle_ratios`);
    ``progress(i)`` is called as each episode's trace comes back."""
    from ask4help.evaluation.oracle import oracle_points

    split = calibration_split(problem.task, split)
    chosen = calibration_episodes(problem.task, episodes, seed, split)
    rows = oracle_points(problem, chosen, split, 1, seed, executor=executor, progress=progress)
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


def row_label(row: dict):
    """The operating point a calibration row measured (``i`` or ``"i@t"``)."""
    return point_label(row["reward_config"], row.get("ask_threshold"))


def largest_success_gap(calibration: dict) -> tuple[float, float]:
    """The widest gap of success between neighbouring configurations (sorted by success), as
    ``(lower, upper)``: where no configuration offers a success level in between."""
    succ = sorted(r["success"] for r in calibration["configs"])
    if len(succ) < 2:
        return (succ[0], succ[0])
    k = max(range(len(succ) - 1), key=lambda j: succ[j + 1] - succ[j])
    return (succ[k], succ[k + 1])


def calibrate(problem: HelpProblem, policy, plan: CalibrationPlan = CalibrationPlan(), executor=None,
              progress=None, keep: dict | None = None) -> dict:
    """Expert proportion and success of every reward configuration of ``policy`` on the plan's
    episodes (with the problem's success predictor, which the policy reads if it was trained with
    one), and of every configuration at each ask threshold of the plan. A calibration is measured
    with the task's own expert and the loop's batch agent noise, whatever the problem's. Each row is
    its own seeded job, so ``executor`` (:func:`ask4help.evaluation.executor.make_executor`) may
    spread them over processes with the same result; the plan's ``engine`` is the help loop's (the
    same result on either, but for ``cached``: :func:`ask4help.evaluation.evaluate.evaluation_engine`),
    recorded in the result; ``progress(label)`` is called with each row's operating point as it
    comes back.

    ``keep``: a calibration of the same policy and agent on the same episodes (``calibrate
    --extend``; :func:`check_extendable`): its rows are reused, its thresholds join ``thresholds``
    and only the operating points it lacks are measured. Rows are in a fixed order (the
    configurations, then each configuration's thresholds from the highest), so the result is the
    file one run measuring every point would write."""
    from ask4help.evaluation.evaluate import evaluation_engine
    from ask4help.evaluation.executor import SerialExecutor

    problem = replace(problem, expert=None, agent_noise="batch")
    task, setup, seed = problem.task, problem.setup, plan.seed
    split = calibration_split(task, plan.split)
    engine = evaluation_engine(task, plan.engine, None, split)
    chosen = calibration_episodes(task, plan.episodes, seed, split)
    kept = {row_label(r): r for r in (keep or {}).get("configs", [])}
    thresholds = [check_threshold(t) for t in plan.thresholds] + [r["ask_threshold"] for r in kept.values()
                                                              if "ask_threshold" in r]
    thresholds = sorted(set(thresholds), reverse=True)
    configs = range(len(setup.rewards.fail_costs))
    jobs = [(i, None) for i in configs] + [(i, t) for i in configs for t in thresholds]
    if keep is not None:
        check_extendable(keep, episodes=len(chosen), seed=seed, engine=engine, split=split)
        unknown = set(kept) - {point_label(i, t) for i, t in jobs}
        if unknown:
            raise Ask4HelpError(f"--extend: the calibration beside the policy has operating points the policy lacks "
                                f"({', '.join(map(str, sorted(unknown, key=sort_key)[:3]))}): recalibrate without --extend")

    def measure(job: tuple[int, float | None]) -> dict:
        i, t = job
        per_episode = run_helper(problem, Ask4HelpHelper(policy, i, ask_threshold=t), chosen, split,
                                 num_envs=plan.envs, seed=seed, reward_config=i, engine=engine)
        m = aggregate(per_episode)
        ep = np.array([e["expert_proportion"] for e in per_episode])
        return {"reward_config": i, **({} if t is None else {"ask_threshold": t}),
                "expert_proportion": m["expert_proportion"], "success": m["success"],
                "successes": int(sum(e["success"] == 1.0 for e in per_episode)),
                "expert_proportion_var": float(ep.var(ddof=1)) if len(ep) > 1 else 0.0,
                "outcomes": "".join("1" if e["success"] == 1.0 else "0" for e in per_episode),
                "proportions": [round(float(x), 5) for x in ep],
                "asked_at_all": m["asked_at_all"], "expert_actions": m["expert_actions"],
                "return": mean_episode_return(setup.rewards, i, m)}

    todo = [job for job in jobs if point_label(*job) not in kept]
    measured = {}
    for row in (executor or SerialExecutor()).map(measure, todo):
        measured[row_label(row)] = row
        if progress is not None:
            progress(row_label(row))
    rows = [kept.get(point_label(*job)) or measured[point_label(*job)] for job in jobs]
    return {"split": split, "episodes": len(chosen), "seed": seed, "engine": engine, "configs": rows}


def check_extendable(calibration: dict, *, episodes: int, seed: int, engine: str, split: str,
                     checksums: dict | None = None) -> None:
    """Refuse (one line) to extend a calibration measured on other episodes, with another seed or
    engine, or (where it records them: files from 2026-12-19 on) for other weights: its rows would
    not be the rows of this run."""
    numbers = lambda e: "cached" if e == "cached" else "exact"  # noqa: E731: batched == reference, tested
    want = {"split": split, "episodes": episodes, "seed": seed, "engine": engine}
    if checksums is not None and "policy_checksum" in calibration:  # files before 2026-12-19 have none: trusted
        want |= {k: checksums.get(k) for k in ("policy_checksum", "agent_checksum", "success_predictor_checksum")}
    for key, value in want.items():
        have = calibration.get(key)
        if have != value and not (key == "engine" and numbers(have) == numbers(value)):
            raise Ask4HelpError(f"--extend: the calibration beside the policy has {key} {have!r}, this run {value!r}: "
                                f"extend it with the same settings, or recalibrate without --extend")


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
    order = frontier_order(np.array([r["success"] for r in rows]), np.array([r["expert_proportion"] for r in rows]),
                           [sort_key(row_label(r)) for r in rows])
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


def has_counts(calibration: dict) -> bool:
    """Whether every row holds the success count and proportion variance the bounds need (files
    written before bounds existed do not)."""
    return all("successes" in r and "expert_proportion_var" in r for r in calibration["configs"])


def _needs_counts(calibration: dict, what: str) -> None:
    if not has_counts(calibration):
        raise Ask4HelpError(f"{what} with a bound needs a calibration with success counts and variances (written "
                            "before bounds existed); recalibrate with ask4help calibrate")


def help_upper_bound(calibration: dict, row: dict, confidence: float) -> float:
    """The empirical-Bernstein upper bound of a row's expert proportion."""
    return mean_upper_bound(row["expert_proportion"], row["expert_proportion_var"], calibration["episodes"], confidence)


def success_bound(calibration: dict, row: dict, confidence: float) -> float:
    """The Clopper-Pearson lower bound of a row's success."""
    return success_lower_bound(row["successes"], calibration["episodes"], confidence)


SELECTIONS = ("auto", "bound", "held-out")


def resolve_selection(selection: str, thresholds: bool) -> str:
    """``bound`` or ``held-out`` for a ``--selection`` value (``auto``: held-out among thresholded points)."""
    if selection not in SELECTIONS:
        raise UnknownChoiceError("--selection", selection, SELECTIONS)
    if selection == "auto":
        return "held-out" if thresholds else "bound"
    return selection


def held_out_halves(n: int) -> tuple[np.ndarray, np.ndarray]:
    """The calibration episodes that order the candidates (even positions) and those that test them (odd)."""
    if n < 2:
        raise Ask4HelpError(f"the held-out selection needs at least 2 calibration episodes, got {n}")
    idx = np.arange(n)
    return idx[0::2], idx[1::2]


def frontier_order(success: np.ndarray, help_: np.ndarray, keys: list) -> list[int]:
    """The indices no other beats on both success and help, in increasing help (and success): the
    least help first, a tie to the lower ``keys`` entry (the operating points' sort keys)."""
    front: list[int] = []
    for k in sorted(range(len(keys)), key=lambda k: (help_[k], -success[k], keys[k])):
        if not front or success[k] > success[front[-1]]:
            front.append(k)
    return front


def fixed_sequence(order: list[int], passes) -> int | None:
    """The last index of ``order`` that ``passes``, walking from the first and stopping at the
    first that does not (None when the first fails)."""
    last = None
    for k in order:
        if not passes(k):
            break
        last = k
    return last


def _per_episode(rows: list[dict], n: int, what: str) -> tuple[np.ndarray, np.ndarray]:
    """The rows' per-episode outcomes ``(rows, n)`` as 0/1 and their expert proportions."""
    if not all("outcomes" in r and "proportions" in r for r in rows):
        raise Ask4HelpError(f"{what} with --selection held-out needs a calibration with per-episode outcomes "
                            "(written before they were stored); recalibrate with ask4help calibrate")
    wins = np.array([[c == "1" for c in r["outcomes"]] for r in rows], dtype=np.int64).reshape(len(rows), n)
    return wins, np.array([r["proportions"] for r in rows], dtype=np.float64).reshape(len(rows), n)


def _candidates(calibration: dict, thresholds: bool) -> list[dict]:
    """The rows a selection picks from: every operating point, or (``thresholds=False``) only the
    configurations with sampled decisions."""
    return [r for r in calibration["configs"] if thresholds or "ask_threshold" not in r]


def select_config(calibration: dict, max_help: float, confidence: float | None = None, thresholds: bool = False,
                  selection: str = "auto"):
    """The operating point (label) with the largest calibrated expert proportion not above
    ``max_help``; with ``confidence``, whose upper confidence bound is not above it. Among the
    sampled configurations, or with ``thresholds`` among every calibrated operating point;
    ``selection`` as in the module's docstring (held-out: the first half's frontier walked from the
    least help up, each point's help on the second half, its mean or bound, at most ``max_help``)."""
    if not 0.0 <= max_help <= 1.0:
        raise Ask4HelpError(f"--max-help must be a fraction in [0, 1], got {max_help}")
    rows = _candidates(calibration, thresholds)
    if resolve_selection(selection, thresholds) == "held-out":
        return _held_out_max_help(calibration, rows, max_help, confidence)
    if confidence is None:
        help_of = [r["expert_proportion"] for r in rows]
    else:
        _needs_counts(calibration, "--max-help")
        help_of = [help_upper_bound(calibration, r, confidence) for r in rows]
    ok = [k for k, r in enumerate(rows) if help_of[k] <= max_help]
    if not ok:
        what = "asks for" if confidence is None else f"has a {confidence:g}-confidence upper bound of"
        raise Ask4HelpError(f"no reward configuration {what} at most {max_help:.3f} help (the least is "
                            f"{min(help_of):.3f})")
    best = max(ok, key=lambda k: (rows[k]["expert_proportion"], tuple(-x for x in sort_key(row_label(rows[k])))))
    return row_label(rows[best])


def select_for_success(calibration: dict, target: float, confidence: float = 0.9, thresholds: bool = False,
                       selection: str = "auto"):
    """The operating point (label) with the least calibrated expert proportion whose success has a
    ``confidence`` lower bound of at least ``target``. Among the sampled configurations, or with
    ``thresholds`` among every calibrated operating point; ``selection`` as in the module's
    docstring (``auto``: held-out among thresholded points, whose single bounds the cheapest
    candidate flatters: measured on ObjectNav val, README "Between configurations")."""
    if not 0.0 <= target <= 1.0:
        raise Ask4HelpError(f"--target-success must be a fraction in [0, 1], got {target}")
    _needs_counts(calibration, "--target-success")
    rows = _candidates(calibration, thresholds)
    if resolve_selection(selection, thresholds) == "held-out":
        return _held_out_success(calibration, rows, target, confidence)
    bound = [success_bound(calibration, r, confidence) for r in rows]
    ok = [k for k in range(len(rows)) if bound[k] >= target]
    if not ok:
        best = max(range(len(rows)), key=lambda k: bound[k])
        raise Ask4HelpError(f"no reward configuration reaches success {target:.3f} at confidence {confidence:g} on "
                            f"{calibration['episodes']} calibration episodes (the best lower bound is "
                            f"{bound[best]:.3f}, {describe(row_label(rows[best]))}); lower the "
                            "target or calibrate on more episodes")
    chosen = min(ok, key=lambda k: (rows[k]["expert_proportion"], sort_key(row_label(rows[k]))))
    return row_label(rows[chosen])


def _halves(calibration: dict, rows: list[dict], what: str):
    n = calibration["episodes"]
    wins, props = _per_episode(rows, n, what)
    order_half, test_half = held_out_halves(n)
    keys = [sort_key(row_label(r)) for r in rows]
    front = frontier_order(wins[:, order_half].mean(axis=1), props[:, order_half].mean(axis=1), keys)
    return wins[:, test_half], props[:, test_half], front


def _held_out_success(calibration: dict, rows: list[dict], target: float, confidence: float):
    wins, _, front = _halves(calibration, rows, "--target-success")
    m = wins.shape[1]
    bound = {k: success_lower_bound(int(wins[k].sum()), m, confidence) for k in front}
    chosen = fixed_sequence(front[::-1], lambda k: bound[k] >= target)  # from the most help down
    if chosen is None:
        first = front[-1]
        raise Ask4HelpError(f"no operating point reaches success {target:.3f} at confidence {confidence:g} on the "
                            f"held-out half of the calibration ({m} episodes): the first tested, "
                            f"{describe(row_label(rows[first]))}, has a lower bound of {bound[first]:.3f}; lower the "
                            "target or calibrate on more episodes")
    return row_label(rows[chosen])


def _held_out_max_help(calibration: dict, rows: list[dict], max_help: float, confidence: float | None):
    _, props, front = _halves(calibration, rows, "--max-help")
    m = props.shape[1]

    def help_of(k: int) -> float:
        mean = float(props[k].mean())
        if confidence is None:
            return mean
        return mean_upper_bound(mean, float(props[k].var(ddof=1)) if m > 1 else 0.0, m, confidence)

    chosen = fixed_sequence(front, lambda k: help_of(k) <= max_help)  # from the least help up
    if chosen is None:
        what = "asks for" if confidence is None else f"has a {confidence:g}-confidence upper bound of"
        raise Ask4HelpError(f"no operating point {what} at most {max_help:.3f} help on the held-out half of the "
                            f"calibration ({m} episodes): the first tested, {describe(row_label(rows[front[0]]))}, "
                            f"gives {help_of(front[0]):.3f}")
    return row_label(rows[chosen])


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
                raise Ask4HelpError(f"{where}: configs.{k}.{key}: {len(r[key])} entries, expected one per episode "
                                    f"({data['episodes']})")
    if num_configs is not None:
        bad = [r["reward_config"] for r in data["configs"] if r["reward_config"] >= num_configs]
        if bad:
            raise Ask4HelpError(f"{where}: configs: reward_config {bad[0]} does not exist in the policy "
                                f"(it has 0..{num_configs - 1}); recalibrate with ask4help calibrate")
    return data
