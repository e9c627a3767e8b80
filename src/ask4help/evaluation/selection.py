"""Picking an operating point from a calibration for what the user needs (``--target-success`` /
``--max-help``), with the bound it states.

- ``--target-success S --confidence C``: the configuration with the least calibrated help whose
  success has an exact (Clopper-Pearson) lower confidence bound >= S: if the calibration
  episodes are a fair sample of the deployment episodes, the chosen configuration's success falls
  below S with probability at most 1 - C (see :mod:`ask4help.evaluation.bounds`).
- ``--max-help F [--confidence C]`` (``--max-help-rule bound``, the default; C = 0.9 unless
  given): the configuration with the most calibrated help whose mean expert proportion (a mean of
  per-episode proportions in [0, 1]) has an upper confidence bound <= F: empirical Bernstein from
  the stored sample variance, or Hoeffding from the mean alone for a calibration that stored no
  variance. If the calibration and deployment episodes are i.i.d. draws of one distribution
  (exchangeable), the chosen configuration's expected help per episode exceeds F with probability
  at most 1 - C (per candidate, as below). ``--max-help-rule estimate``: the point estimate (the
  largest measured proportion not above F), which unseen episodes exceed about half the time.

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

from dataclasses import dataclass

import numpy as np

from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.evaluation.bounds import hoeffding_upper_bound, mean_upper_bound, success_lower_bound
from ask4help.evaluation.operating_points import Label, describe, row_label, sort_key

DEFAULT_CONFIDENCE = 0.9  # of the deployment bounds (--target-success, --max-help) without --confidence
MAX_HELP_RULES = ("bound", "estimate")  # --max-help-rule: an upper confidence bound <= F, or the point estimate


def has_counts(calibration: dict) -> bool:
    """Whether every row holds the success count and proportion variance the bounds need (files
    written before bounds existed do not)."""
    return all("successes" in r and "expert_proportion_var" in r for r in calibration["configs"])


def _needs_counts(calibration: dict, what: str) -> None:
    if not has_counts(calibration):
        raise Ask4HelpError(
            f"{what} with a bound needs a calibration with success counts and variances (written "
            "before bounds existed); recalibrate with ask4help calibrate"
        )


def help_bound_name(row: dict) -> str:
    """The bound :func:`help_upper_bound` uses for ``row``."""
    return "empirical Bernstein" if "expert_proportion_var" in row else "Hoeffding"


def help_upper_bound(calibration: dict, row: dict, confidence: float) -> float:
    """The upper confidence bound of a row's mean expert proportion: empirical Bernstein from its
    sample variance, or Hoeffding from the mean alone for a row that stored no variance."""
    n = calibration["episodes"]
    if "expert_proportion_var" in row:
        return mean_upper_bound(row["expert_proportion"], row["expert_proportion_var"], n, confidence)
    return hoeffding_upper_bound(row["expert_proportion"], n, confidence)


def resolve_max_help_rule(rule: str, confidence: float | None) -> float | None:
    """The confidence a ``--max-help-rule`` bounds the help at (:data:`DEFAULT_CONFIDENCE` unless
    ``confidence``); None for ``estimate``, which takes no ``--confidence``."""
    if rule not in MAX_HELP_RULES:
        raise UnknownChoiceError("--max-help-rule", rule, MAX_HELP_RULES)
    if rule == "estimate":
        if confidence is not None:
            raise Ask4HelpError("--confidence goes with --max-help-rule bound (the estimate rule states no bound)")
        return None
    return DEFAULT_CONFIDENCE if confidence is None else confidence


@dataclass(frozen=True)
class HelpPick:
    """What ``--max-help`` picked: the operating point, the calibrated help the rule read (held
    out: on the tested half) and, for the bound rule, its upper bound, confidence and episodes."""

    label: Label
    max_help: float
    help: float
    upper: float | None = None  # None: the estimate rule
    confidence: float | None = None
    bound: str = ""  # which bound (help_bound_name; held out: on the tested half)
    episodes: int = 0  # the calibration episodes the help was measured on

    def describe(self) -> str:
        """One line: ``help <= 0.3 at 90%: configuration 5, calibrated help 0.262 (upper bound 0.287: ...)``."""
        what = f"{describe(self.label)}, calibrated help {self.help:.4f}"
        if self.upper is None:
            return f"help <= {self.max_help:g} by the point estimate (--max-help-rule estimate): {what}"
        return (
            f"help <= {self.max_help:g} at {100 * self.confidence:g}%: {what} (upper bound {self.upper:.4f}: "
            f"{self.bound} over {self.episodes} calibration episodes)"
        )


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
        raise Ask4HelpError(
            f"{what} with --selection held-out needs a calibration with per-episode outcomes "
            "(written before they were stored); recalibrate with ask4help calibrate"
        )
    wins = np.array([[c == "1" for c in r["outcomes"]] for r in rows], dtype=np.int64).reshape(len(rows), n)
    return wins, np.array([r["proportions"] for r in rows], dtype=np.float64).reshape(len(rows), n)


def _candidates(calibration: dict, thresholds: bool) -> list[dict]:
    """The rows a selection picks from: every operating point, or (``thresholds=False``) only the
    configurations with sampled decisions."""
    return [r for r in calibration["configs"] if thresholds or "ask_threshold" not in r]


def pick_max_help(
    calibration: dict,
    max_help: float,
    confidence: float | None = None,
    thresholds: bool = False,
    selection: str = "auto",
    rule: str = "bound",
) -> HelpPick:
    """The operating point with the largest calibrated expert proportion whose upper confidence
    bound (:func:`help_upper_bound`, at ``confidence``, default :data:`DEFAULT_CONFIDENCE`) is not
    above ``max_help``; ``rule="estimate"``: whose proportion itself is not above it. Among the
    sampled configurations, or with ``thresholds`` among every calibrated operating point;
    ``selection`` as in the module's docstring (held-out: the first half's frontier walked from the
    least help up, each point's help on the second half, its bound or mean, at most ``max_help``)."""
    if not 0.0 <= max_help <= 1.0:
        raise Ask4HelpError(f"--max-help must be a fraction in [0, 1], got {max_help}")
    level = resolve_max_help_rule(rule, confidence)
    rows = _candidates(calibration, thresholds)
    if resolve_selection(selection, thresholds) == "held-out":
        return _held_out_max_help(calibration, rows, max_help, level)
    if level is None:
        help_of = [r["expert_proportion"] for r in rows]
    else:
        help_of = [help_upper_bound(calibration, r, level) for r in rows]
    ok = [k for k, r in enumerate(rows) if help_of[k] <= max_help]
    if not ok:
        raise Ask4HelpError(
            f"no reward configuration {_help_what(level)} at most {max_help:.3f} help (the least is "
            f"{min(help_of):.3f}){_help_hint(level)}"
        )
    best = max(ok, key=lambda k: (rows[k]["expert_proportion"], tuple(-x for x in sort_key(row_label(rows[k])))))
    row = rows[best]
    if level is None:
        return HelpPick(row_label(row), max_help, row["expert_proportion"], episodes=calibration["episodes"])
    return HelpPick(
        row_label(row),
        max_help,
        row["expert_proportion"],
        help_of[best],
        level,
        help_bound_name(row),
        calibration["episodes"],
    )


def _help_what(level: float | None) -> str:
    return "asks for" if level is None else f"has a {level:g}-confidence upper bound of"


def _help_hint(level: float | None) -> str:
    if level is None:
        return ""
    return (
        "; raise --max-help, lower --confidence or calibrate on more episodes (--max-help-rule estimate "
        "picks by the point estimate, with no bound)"
    )


def select_for_success(
    calibration: dict,
    target: float,
    confidence: float = DEFAULT_CONFIDENCE,
    thresholds: bool = False,
    selection: str = "auto",
):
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
        raise Ask4HelpError(
            f"no reward configuration reaches success {target:.3f} at confidence {confidence:g} on "
            f"{calibration['episodes']} calibration episodes (the best lower bound is "
            f"{bound[best]:.3f}, {describe(row_label(rows[best]))}); lower the "
            "target or calibrate on more episodes"
        )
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
        raise Ask4HelpError(
            f"no operating point reaches success {target:.3f} at confidence {confidence:g} on the "
            f"held-out half of the calibration ({m} episodes): the first tested, "
            f"{describe(row_label(rows[first]))}, has a lower bound of {bound[first]:.3f}; lower the "
            "target or calibrate on more episodes"
        )
    return row_label(rows[chosen])


def _held_out_max_help(calibration: dict, rows: list[dict], max_help: float, level: float | None) -> HelpPick:
    _, props, front = _halves(calibration, rows, "--max-help")
    m = props.shape[1]

    def mean_of(k: int) -> float:
        return float(props[k].mean())

    def help_of(k: int) -> float:
        if level is None:
            return mean_of(k)
        return mean_upper_bound(mean_of(k), float(props[k].var(ddof=1)) if m > 1 else 0.0, m, level)

    chosen = fixed_sequence(front, lambda k: help_of(k) <= max_help)  # from the least help up
    if chosen is None:
        raise Ask4HelpError(
            f"no operating point {_help_what(level)} at most {max_help:.3f} help on the held-out half of the "
            f"calibration ({m} episodes): the first tested, {describe(row_label(rows[front[0]]))}, "
            f"gives {help_of(front[0]):.3f}{_help_hint(level)}"
        )
    label = row_label(rows[chosen])
    if level is None:
        return HelpPick(label, max_help, mean_of(chosen), episodes=m)
    bound = "empirical Bernstein on the held-out half"
    return HelpPick(label, max_help, mean_of(chosen), help_of(chosen), level, bound, m)


__all__ = [
    "DEFAULT_CONFIDENCE",
    "MAX_HELP_RULES",
    "SELECTIONS",
    "HelpPick",
    "fixed_sequence",
    "frontier_order",
    "has_counts",
    "held_out_halves",
    "help_bound_name",
    "help_upper_bound",
    "pick_max_help",
    "resolve_max_help_rule",
    "resolve_selection",
    "select_for_success",
    "success_bound",
]
