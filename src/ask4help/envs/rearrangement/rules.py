"""The grid rules shared by the env and the expert: headings, reach, snap, energy and metrics.

Pure functions of arrays, so that each rule is tested on constructed states and the expert plans
with exactly the env's rules.

* Headings are MiniGrid's: 0 east (+x), 1 south (+y), 2 west, 3 north.
* **Reach** of PickUp and Open/Close: the cell the agent faces (MiniGrid's own interaction cell).
* **Snap** of Drop: the held object lands exactly on its goal cell when the goal is one of the
  three cells ahead (front, front-left, front-right: adjacent and in the view cone, so always
  visible) and that cell is empty; otherwise it is dropped on the front cell if that is empty, and
  otherwise the drop does nothing. (THOR: within 1.5 m of the goal and facing it.)
* **Energy** of a pickupable: 0 on its goal cell, else ``0.5 + 0.5 * min(d / barrier, 1)`` with
  ``d`` the L1 cell distance to its goal; a held object is at the agent's cell and never at its
  goal. An openable: 1 when its openness differs from the goal, else 0. (THOR: IoU and a 2 m
  barrier for pickupables, 1 for an openness off by more than 0.2.)
"""

from __future__ import annotations

import math

import numpy as np

DIR_VEC = ((1, 0), (0, 1), (-1, 0), (0, -1))


def front(x: int, y: int, d: int) -> tuple[int, int]:
    dx, dy = DIR_VEC[d]
    return x + dx, y + dy


def snap_cells(x: int, y: int, d: int) -> tuple[tuple[int, int], ...]:
    """The cells a Drop from pose (x, y, d) snaps to: front, front-left, front-right."""
    fx, fy = front(x, y, d)
    lx, ly = DIR_VEC[(d - 1) % 4]
    return (fx, fy), (fx + lx, fy + ly), (fx - lx, fy - ly)


def pickup_energies(
    cells: np.ndarray, goals: np.ndarray, held: int, agent: tuple[int, int], barrier: float
) -> np.ndarray:
    """(P,) energies of the pickupables at ``cells`` (P, 2) with goals (P, 2); ``held`` is the
    index of the held object (-1: none), which counts as being at ``agent`` and never at its goal."""
    cells = np.array(cells, dtype=np.int64).reshape(-1, 2)
    goals = np.asarray(goals, dtype=np.int64).reshape(-1, 2)
    if held >= 0:
        cells[held] = agent
    d = np.abs(cells - goals).sum(axis=1).astype(np.float64)
    e = 0.5 + 0.5 * np.minimum(d / barrier, 1.0)
    at_goal = d == 0
    if held >= 0:
        at_goal[held] = False
        e[held] = max(e[held], 0.5)
    return np.where(at_goal, 0.0, e)


def openable_energies(openness: np.ndarray, goal_openness: np.ndarray) -> np.ndarray:
    return (np.asarray(openness, dtype=bool) != np.asarray(goal_openness, dtype=bool)).astype(np.float64)


def episode_metrics(start: np.ndarray, end: np.ndarray) -> dict[str, float]:
    """The original's per-episode metrics from per-object energies at the start and the end.

    ``fixed_strict``: the fraction of initially misplaced objects fixed, 0 if any object that
    started in place is misplaced at the end; ``misplaced``: misplaced at end / at start (may
    exceed 1); ``energy``: end energy / start energy; ``success``: end energy 0."""
    start, end = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    s0, s1 = start > 0, end > 0
    n0, newly = int(s0.sum()), int((s1 & ~s0).sum())
    fixed = int((s0 & ~s1).sum())
    prop_fixed = fixed / n0 if n0 else 1.0
    e0, e1 = float(start.sum()), float(end.sum())
    return {
        "success": float(e1 == 0.0),
        "fixed": prop_fixed,
        "fixed_strict": prop_fixed if newly == 0 else 0.0,
        "misplaced": float(s1.sum()) / n0 if n0 else (0.0 if not s1.any() else math.inf),
        "energy": e1 / e0 if e0 > 0 else (0.0 if e1 == 0 else math.inf),
        "start_energy": e0,
        "end_energy": e1,
        "num_initially_misplaced": float(n0),
        "num_newly_misplaced": float(newly),
    }
