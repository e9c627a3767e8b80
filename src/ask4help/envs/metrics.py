"""SPL, the one metric the worlds compute themselves (and the task contract's default)."""

from __future__ import annotations


def spl(success: bool, shortest_path_length: int, path_length: int) -> float:
    """Success weighted by path length: S * L* / max(L, L*), with lengths counted in actions."""
    if not success:
        return 0.0
    if shortest_path_length <= 0:
        raise ValueError("shortest_path_length must be positive (End counts as an action)")
    return float(shortest_path_length / max(path_length, shortest_path_length))


__all__ = ["spl"]
