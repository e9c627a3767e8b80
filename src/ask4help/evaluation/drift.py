"""The drift alarm: anytime-valid confidence sequences of deployment success and help, checked
against what the calibration it deployed promised.

A calibration promises, for episodes like its own, a success of at least ``S`` (``--target-success
S``, or the deployed point's calibrated lower bound) and an expert proportion of at most ``H`` (the
point's calibrated upper bound, or ``--max-help F``). Deployment watches both, episode by episode,
with a **confidence sequence**: intervals ``[L_t, U_t]`` that hold the true mean *simultaneously for
every episode count t* with probability at least ``1 - alpha``, so they may be looked at after each
episode and a run may stop the first time they exclude the promise (a fixed-n interval checked after
every episode would not keep its level: ``benchmarks/drift_alarm.py`` measures both).

**The sequence.** The hedged betting confidence sequence of Waudby-Smith & Ramdas (2023,
"Estimating means of bounded random variables by betting", JRSS-B), for values in [0, 1] (success
in {0, 1}, the expert proportion in [0, 1]). For each candidate mean ``m`` two gamblers bet on
``X_t - m`` with capital ``K+_t(m) = prod (1 + l+_i (X_i - m))`` and ``K-_t(m) = prod (1 - l-_i (X_i
- m))``; ``m`` is rejected once ``max(K+, K-) / 2 >= 1 / alpha``, i.e. either capital reaches ``2 /
alpha``. The bets are the predictable plug-in ones, ``l_t = sqrt(2 log(2 / alpha) / (s2_{t-1} t
log(1 + t)))`` with the regularised running variance ``s2_t = (1/4 + sum_i (X_i - mu_i)^2) / (t +
1)`` and mean ``mu_t = (1/2 + sum_i X_i) / (t + 1)``, truncated to ``c / m`` (``K+``) and ``c / (1 -
m)`` (``K-``) with ``c = 1/2`` so capital stays positive. The sets are intersected over time (a
candidate once rejected stays rejected), on a grid of ``grid + 1`` candidates plus the promised
values; ``K+`` falls and ``K-`` grows with ``m``, so the set is an interval and the reported bounds
are its hull, widened to the neighbouring rejected grid points (conservative).

**What it assumes.** Each episode's value ``X_t`` lies in [0, 1] and has the same conditional mean
``mu`` given the episodes before it (i.i.d. or exchangeable-then-shuffled episodes, or any
martingale with a constant conditional mean); then ``P(exists t: mu not in [L_t, U_t]) <= alpha``
(Ville's inequality on the capital, a nonnegative martingale at ``m = mu``). For the alarm less is
needed: ``K-_t(S)`` is a nonnegative *super*martingale whenever every episode's conditional mean is
at least ``S`` (episodes may differ, e.g. participants or houses, so long as none is expected below
the promise), so the success alarm fires falsely with probability at most ``alpha / 2``, and the help
alarm (``K+_t(H)``, every episode's conditional expert proportion at most ``H``) too: a run with both
promises holding raises either alarm with probability at most ``alpha``, at whatever episode it is
checked or stopped. It is one-sided per promise (``success >= S`` rejected when the whole sequence
lies below ``S``; ``help <= H`` when it lies above ``H``); the interval reported is two-sided.

:class:`ConfidenceSequence` is the stateful form (``update(x)`` per episode), :func:`confidence_sequence`
the pure one over a sequence (the same numbers), :func:`first_rejection` the test at one value,
vectorised over many sequences (for simulation); :class:`DriftMonitor` watches success and help
against a :class:`Promise`, and :func:`drift_report` is the pure form a caller with a round of
episodes (the learning loop) calls.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ask4help.errors import Ask4HelpError

ALARM_LEVEL = 0.05  # alpha of the drift alarm's confidence sequences (evaluate / human report --alarm-level)
GRID = 1000  # candidate means 0, 1/GRID, ..., 1 (plus the promised values)
TRUNCATION = 0.5  # c: bets at most c / m (K+) and c / (1 - m) (K-)
_CHUNK = 256  # episodes per block in the vectorised sequence (bounds memory at _CHUNK x grid)


def check_level(alpha: float, flag: str = "--alarm-level") -> float:
    if not 0.0 < float(alpha) < 1.0:
        raise Ask4HelpError(f"{flag} must be in (0, 1), got {alpha:g}")
    return float(alpha)


def _check_values(x: np.ndarray) -> np.ndarray:
    if x.size and (not np.isfinite(x).all() or x.min() < 0.0 or x.max() > 1.0):
        raise Ask4HelpError("a confidence sequence of a bounded mean needs values in [0, 1]")
    return x


def plugin_bets(x, alpha: float = ALARM_LEVEL) -> np.ndarray:
    """The predictable plug-in bets ``l_t`` (before truncation) for the values ``x`` (``(..., T)``):
    ``l_t`` uses ``x_1 .. x_{t-1}`` only."""
    x = np.asarray(x, dtype=np.float64)
    t = np.arange(1, x.shape[-1] + 1, dtype=np.float64)  # as ConfidenceSequence.update computes them, bit for bit
    mu = (0.5 + np.cumsum(x, axis=-1)) / (t + 1)
    s2 = (0.25 + np.cumsum((x - mu) ** 2, axis=-1)) / (t + 1)
    s2_before = np.concatenate([np.full(x.shape[:-1] + (1,), 0.25), s2[..., :-1]], axis=-1)
    return np.sqrt(2.0 * math.log(2.0 / alpha) / (s2_before * t * np.log1p(t)))


def _log_factors(x: np.ndarray, bets: np.ndarray, m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """log(1 + l+ (x - m)) and log(1 - l- (x - m)), broadcast over x / bets (..., T, 1) and m (G,)."""
    with np.errstate(divide="ignore"):
        up = np.minimum(bets, TRUNCATION / m)
        down = np.minimum(bets, TRUNCATION / (1.0 - m))
    d = x - m
    return np.log1p(up * d), np.log1p(-down * d)


def first_rejection(x, m: float, alpha: float = ALARM_LEVEL, side: str = "below") -> np.ndarray:
    """For each sequence of ``x`` (``(..., T)``), the first episode count ``t`` (1-based) at which
    the confidence sequence lies wholly below ``m`` (``side="below"``: the capital ``K-_t(m)``
    reaches ``2 / alpha``) or wholly above it (``"above"``: ``K+_t(m)``); 0 where it never does."""
    if side not in ("below", "above"):
        raise Ask4HelpError(f"side must be 'below' or 'above', got {side!r}")
    x = _check_values(np.asarray(x, dtype=np.float64))
    up, down = _log_factors(x, plugin_bets(x, check_level(alpha, "alpha")), np.float64(m))
    log_k = np.cumsum(down if side == "below" else up, axis=-1)
    hit = log_k >= math.log(2.0 / alpha)
    return np.where(hit.any(axis=-1), hit.argmax(axis=-1) + 1, 0)


def _grid(grid: int, watch) -> np.ndarray:
    points = np.linspace(0.0, 1.0, grid + 1)
    extra = np.array([float(w) for w in watch if w is not None], dtype=np.float64)
    if extra.size and (extra.min() < 0.0 or extra.max() > 1.0):
        raise Ask4HelpError(f"a promised value must be in [0, 1], got {extra.tolist()}")
    return np.unique(np.concatenate([points, extra]))


def _hull(grid: np.ndarray, rejected: np.ndarray) -> tuple[float, float]:
    """The conservative bounds of the candidates not rejected (``rejected``: (..., G)); NaN when
    every candidate is (no constant mean fits the episodes)."""
    accepted = ~rejected
    some = accepted.any(axis=-1)
    first = accepted.argmax(axis=-1)
    last = grid.size - 1 - accepted[..., ::-1].argmax(axis=-1)
    lower = np.where(first > 0, grid[np.maximum(first - 1, 0)], 0.0)
    upper = np.where(last < grid.size - 1, grid[np.minimum(last + 1, grid.size - 1)], 1.0)
    return np.where(some, lower, np.nan), np.where(some, upper, np.nan)


class ConfidenceSequence:
    """The hedged betting confidence sequence (module docstring) of one stream of values in [0, 1],
    updated one value at a time. ``lower`` / ``upper``: the bounds after the values so far (0 and 1
    before any); ``below(m)`` / ``above(m)``: whether the sequence has lain wholly below / above
    ``m`` at some count so far (``m`` among the ``watch`` values, tested exactly; others to the grid)."""

    def __init__(self, alpha: float = ALARM_LEVEL, grid: int = GRID, watch: tuple = ()):
        self.alpha = check_level(alpha, "alpha")
        self.points = _grid(grid, watch)
        self.threshold = math.log(2.0 / self.alpha)
        self.log_up = np.zeros(self.points.size)
        self.log_down = np.zeros(self.points.size)
        self.rejected_low = np.zeros(self.points.size, dtype=bool)  # m below the mean: K+ crossed
        self.rejected_high = np.zeros(self.points.size, dtype=bool)  # m above the mean: K- crossed
        self.n, self.total, self.squares = 0, 0.0, 0.0

    def update(self, x: float) -> ConfidenceSequence:
        x = float(_check_values(np.asarray([x], dtype=np.float64))[0])
        t = self.n + 1
        s2_before = (0.25 + self.squares) / t  # the regularised variance of the values before this one
        bet = np.sqrt(2.0 * math.log(2.0 / self.alpha) / (np.float64(s2_before) * t * np.log1p(np.float64(t))))
        up, down = _log_factors(np.float64(x), bet, self.points)
        self.log_up += up
        self.log_down += down
        self.rejected_low |= self.log_up >= self.threshold
        self.rejected_high |= self.log_down >= self.threshold
        self.n, self.total = t, self.total + x
        self.squares += (x - (0.5 + self.total) / (t + 1)) ** 2
        return self

    def extend(self, xs) -> ConfidenceSequence:
        for x in xs:
            self.update(x)
        return self

    @property
    def mean(self) -> float:
        return self.total / self.n if self.n else math.nan

    @property
    def bounds(self) -> tuple[float, float]:
        lower, upper = _hull(self.points, self.rejected_low | self.rejected_high)
        return float(lower), float(upper)

    @property
    def lower(self) -> float:
        return self.bounds[0]

    @property
    def upper(self) -> float:
        return self.bounds[1]

    def below(self, m: float) -> bool:
        """Whether the sequence has excluded every mean >= ``m`` (``K-(m)`` reached ``2 / alpha``)."""
        k = int(np.searchsorted(self.points, m, side="right")) - 1  # the last point <= m: m itself if watched
        return bool(k >= 0 and self.rejected_high[k])

    def above(self, m: float) -> bool:
        """Whether the sequence has excluded every mean <= ``m`` (``K+(m)`` reached ``2 / alpha``)."""
        k = int(np.searchsorted(self.points, m))  # the first point >= m: m itself if watched
        return bool(k < self.points.size and self.rejected_low[k])


def confidence_sequence(x, alpha: float = ALARM_LEVEL, grid: int = GRID, watch: tuple = ()):
    """``(lower, upper)``, arrays of the bounds after each of the values ``x`` (the running
    intersection, as :class:`ConfidenceSequence` reports them), computed in blocks of episodes."""
    x = _check_values(np.asarray(x, dtype=np.float64).reshape(-1))
    alpha = check_level(alpha, "alpha")
    points = _grid(grid, watch)
    bets = plugin_bets(x, alpha)
    threshold = math.log(2.0 / alpha)
    log_up, log_down = np.zeros(points.size), np.zeros(points.size)
    rejected = np.zeros(points.size, dtype=bool)
    lower, upper = np.empty(x.size), np.empty(x.size)
    for start in range(0, x.size, _CHUNK):
        block = slice(start, start + _CHUNK)
        up, down = _log_factors(x[block, None], bets[block, None], points)
        # summed in the order ConfidenceSequence.update adds them (the same floats)
        cum_up = np.cumsum(np.vstack([log_up, up]), axis=0)[1:]
        cum_down = np.cumsum(np.vstack([log_down, down]), axis=0)[1:]
        ever = rejected | np.logical_or.accumulate((cum_up >= threshold) | (cum_down >= threshold), axis=0)
        lower[block], upper[block] = _hull(points, ever)
        log_up, log_down, rejected = cum_up[-1], cum_down[-1], ever[-1]
    return lower, upper


@dataclass(frozen=True)
class Promise:
    """What a deployment was promised, as the drift alarm checks it: success at least ``success``
    and an expert proportion at most ``help`` (None: not checked), each with where it came from."""

    success: float | None = None
    help: float | None = None
    success_source: str = ""
    help_source: str = ""


class DriftMonitor:
    """Success and help of deployment episodes, in the order they are played, against a
    :class:`Promise`: each a two-sided confidence sequence at level ``alpha`` (module docstring),
    the success alarm one-sided (the sequence wholly below ``promise.success``), the help alarm too
    (wholly above ``promise.help``). ``update`` returns whether the promise is rejected (from the
    first episode it is, on: ``rejected_at``)."""

    def __init__(self, promise: Promise, alpha: float = ALARM_LEVEL, grid: int = GRID):
        self.promise, self.alpha = promise, check_level(alpha)
        self.success = ConfidenceSequence(alpha, grid, (promise.success,))
        self.help = ConfidenceSequence(alpha, grid, (promise.help,))
        self.rejected_at: dict[str, int] = {}

    def update(self, success: float, help_: float) -> bool:
        self.success.update(success)
        self.help.update(help_)
        n = self.success.n
        if "success" not in self.rejected_at and self.promise.success is not None:
            if self.success.below(self.promise.success):
                self.rejected_at["success"] = n
        if "help" not in self.rejected_at and self.promise.help is not None:
            if self.help.above(self.promise.help):
                self.rejected_at["help"] = n
        return self.rejected

    def update_row(self, row: dict) -> bool:
        """:meth:`update` with an episode's metrics (``success``, ``expert_proportion``)."""
        return self.update(row["success"], row["expert_proportion"])

    @property
    def rejected(self) -> bool:
        return bool(self.rejected_at)

    def report(self) -> dict:
        """The sequences' final intervals, the promises and where (if anywhere) each was rejected."""

        def part(cs: ConfidenceSequence, promised, source, key) -> dict:
            lower, upper = cs.bounds
            return {
                "mean": cs.mean,
                "lower": lower,
                "upper": upper,
                "promised": promised,
                "source": source,
                "rejected_at": self.rejected_at.get(key),
            }

        first = min(self.rejected_at.items(), key=lambda kv: (kv[1], kv[0]), default=(None, None))
        return {
            "alpha": self.alpha,
            "episodes": self.success.n,
            "success": part(self.success, self.promise.success, self.promise.success_source, "success"),
            "help": part(self.help, self.promise.help, self.promise.help_source, "help"),
            "rejected": self.rejected,
            "rejected_at": first[1],
            "rejected_what": first[0],
        }


def drift_report(success, help_, promise: Promise, alpha: float = ALARM_LEVEL) -> dict:
    """:meth:`DriftMonitor.report` of the episodes whose outcomes (0 / 1) are ``success`` and expert
    proportions ``help_``, in the order played: what a caller with a round of episodes (e.g. the
    learning loop, after each round) calls, with the promise of the calibration it deployed."""
    success, help_ = np.asarray(success, dtype=np.float64), np.asarray(help_, dtype=np.float64)
    if success.shape != help_.shape or success.ndim != 1:
        raise Ask4HelpError(f"drift_report: {success.shape} outcomes but {help_.shape} expert proportions")
    monitor = DriftMonitor(promise, alpha)
    for s, h in zip(success, help_, strict=True):
        monitor.update(s, h)
    return monitor.report()


def describe_drift(report: dict) -> str:
    """One line: the final intervals against the promises, or the alarm and where it fired."""
    level = f"{1 - report['alpha']:.0%}"

    def part(name: str, key: str, relation: str) -> str:
        p = report[key]
        text = f"{name} [{p['lower']:.3f}, {p['upper']:.3f}]"
        if p["promised"] is None:
            return text + " (no promise)"
        verdict = f"REJECTED at episode {p['rejected_at']}" if p["rejected_at"] else "holds"
        return text + f" vs {relation} {p['promised']:.3f} ({p['source']}): {verdict}"

    return (
        f"drift ({level} anytime-valid confidence sequences over {report['episodes']} episodes): "
        f"{part('success', 'success', '>=')}; {part('help', 'help', '<=')}"
    )


def alarm_line(report: dict) -> str:
    """The one-line warning of a run stopped by the alarm."""
    what = report["rejected_what"]
    p = report[what]
    side, relation = ("below", ">=") if what == "success" else ("above", "<=")
    name = "success" if what == "success" else "expert proportion"
    return (
        f"drift alarm: after {report['rejected_at']} episodes the {1 - report['alpha']:.0%} confidence sequence "
        f"of {name}, [{p['lower']:.3f}, {p['upper']:.3f}], lies {side} the promised {relation} {p['promised']:.3f} "
        f"({p['source']}): the calibration no longer holds here; run stopped"
    )


__all__ = [
    "ALARM_LEVEL",
    "ConfidenceSequence",
    "DriftMonitor",
    "Promise",
    "alarm_line",
    "confidence_sequence",
    "describe_drift",
    "drift_report",
    "first_rejection",
    "plugin_bets",
]
