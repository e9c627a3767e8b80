"""Operating points of one Ask4Help policy: a reward configuration, and optionally an ask threshold.

The policy is conditioned on a reward configuration ``i`` and outputs, at each step, the
probability ``P(expert)`` of asking. The paper samples its decision from it. With an **ask
threshold** ``t`` in (0, 1) the decision is deterministic instead: ask exactly when
``P(expert) > t``. For one configuration, lowering ``t`` asks in more of the states the policy
ranks as needing help, so success and help grow together, continuously: a dial between the
configurations, with no retraining (measured on train-ask, the shipped ObjectNav policy's
configurations jump from 71% to 91% success with nothing between; configuration 13 over
thresholds covers 62-99%).

An operating point is named by a *label*, the identity every table, calibration file and
selection uses: the configuration's index (an ``int``) for a sampled configuration, as before
thresholds existed, and ``"i@t"`` (a string, e.g. ``"13@0.88"``) for configuration ``i`` at
threshold ``t``.
"""

from __future__ import annotations

from ask4help.errors import InvalidValueError

Label = int | str


def point_label(reward_config: int, ask_threshold: float | None = None) -> Label:
    """The label of configuration ``reward_config`` (sampled decisions) or of it at ``ask_threshold``."""
    if ask_threshold is None:
        return int(reward_config)
    check_threshold(ask_threshold)
    return f"{int(reward_config)}@{float(ask_threshold):g}"


def parse_point(label: Label) -> tuple[int, float | None]:
    """``(reward_config, ask_threshold or None)`` of a label; a one-line error for a malformed one."""
    if isinstance(label, bool):
        raise InvalidValueError(f"operating point {label!r}: expected a configuration index or 'i@t'")
    if isinstance(label, int):
        return label, None
    config, sep, threshold = str(label).partition("@")
    try:
        i = int(config)
        t = float(threshold) if sep else None
    except ValueError:
        raise InvalidValueError(
            f"operating point {label!r}: expected a configuration index or 'i@t' "
            "(configuration i at ask threshold t, e.g. 13@0.88)"
        ) from None
    if i < 0:
        raise InvalidValueError(f"operating point {label!r}: the configuration index must be >= 0")
    if t is not None:
        check_threshold(t)
    return i, t


def check_threshold(t: float, flag: str = "--ask-threshold") -> float:
    if not 0.0 < float(t) < 1.0:
        raise InvalidValueError(f"{flag} must be a probability strictly between 0 and 1, got {t:g}")
    return float(t)


def describe(label: Label) -> str:
    """``configuration 13`` or ``configuration 13 at ask threshold 0.88``."""
    i, t = parse_point(label)
    return f"configuration {i}" + ("" if t is None else f" at ask threshold {t:g}")


def sort_key(label: Label) -> tuple[int, float]:
    """Configurations in order, each sampled first, then by threshold."""
    i, t = parse_point(label)
    return (i, -1.0 if t is None else t)


# the thresholds `calibrate --thresholds` measures by default: P(expert) = sigmoid(b) for the policy's
# logit margin b = -4..4 (0.98 .. 0.018), so every configuration's dial is traced evenly in its logits
DEFAULT_THRESHOLDS = (0.982, 0.953, 0.881, 0.731, 0.5, 0.269, 0.119, 0.047, 0.018)


def row_label(row: dict):
    """The operating point a calibration row measured (``i`` or ``"i@t"``)."""
    return point_label(row["reward_config"], row.get("ask_threshold"))


__all__ = [
    "row_label",
    "DEFAULT_THRESHOLDS",
    "Label",
    "check_threshold",
    "describe",
    "parse_point",
    "point_label",
    "sort_key",
]
