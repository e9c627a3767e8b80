"""The rearrangement expert: THOR's greedy unshuffle expert, exact where a grid allows.

From privileged state (the env's object cells, openness and goals), at every query:

* **Holding an object**: the first action of a shortest path (breadth-first search over poses
  ``(x, y, heading)`` on the current free floor, so exact) to a pose from which Drop snaps it to
  its goal (``rules.snap_cells``), then Drop. When no such pose can be reached (the goal cell is
  taken by another object, or walled off by dropped objects), that counts as a failure for the
  object and the expert *parks* it instead: the nearest pose whose front cell is free, no object's
  goal, not where it was picked up, and whose occupation keeps the free floor in one piece, then
  Drop (THOR's expert drops at once; parking well matters here, where a wrongly placed object can
  be the very thing that walls off another's goal).
* **Hands empty**: among the misplaced objects (energy > 0) not given up, the one with the least
  ``(priority, path length to face it + L1 distance from it to its goal)``, the current target
  winning ties; walk to face it, then PickUp (pickupable) or OpenClose (openable). An object that
  cannot be faced from the agent's free region now is skipped (moving others may free it).
* An object's ``priority`` is its failures; after 3 (THOR's ``max_priority_per_object``) it is
  given up. A failure is a pick-up that had to be parked, so the expert always ends: each pick-up
  either fixes an object for good (it never moves a fixed one) or counts a failure.
* **Done** when nothing is left to fix (or nothing left can be reached, or the held object cannot
  be put down anywhere).

It works from any state mid-episode: everything but the failure counts is read from the env at
each query. The counts are kept per env and episode, and forgotten when the env's step count goes
back (a restored state).
"""

from __future__ import annotations

from collections import OrderedDict, deque
from dataclasses import dataclass, field
from functools import lru_cache

import gymnasium as gym
import numpy as np

from ask4help.envs.grids import connected
from ask4help.envs.rearrangement import rules
from ask4help.envs.rearrangement.env import (
    DONE,
    DROP,
    EMPTY,
    MOVE_AHEAD,
    OPEN_CLOSE,
    PICKUP,
    ROTATE_LEFT,
    ROTATE_RIGHT,
)
from ask4help.experts.base import Expert

MAX_PRIORITY = 3
_UNREACHED = 1 << 30


def pose_bfs(walk: np.ndarray, x0: int, y0: int, d0: int) -> tuple[np.ndarray, np.ndarray]:
    """Shortest paths from pose (x0, y0, d0) over the free cells ``walk`` (S, S): ``(dist, first)``
    (S, S, 4) arrays, the number of actions to each pose and the first action of a shortest path
    (MoveAhead preferred to rotations on ties); unreachable poses have dist ``2**30``."""
    s = walk.shape[0]
    free = walk.ravel().tolist()
    dist = [_UNREACHED] * (s * s * 4)
    first = [-1] * (s * s * 4)
    start = (x0 * s + y0) * 4 + d0
    dist[start] = 0
    step = [(dx * s + dy) for dx, dy in rules.DIR_VEC]
    queue = deque([start])
    while queue:
        p = queue.popleft()
        cell, d = divmod(p, 4)
        nd = dist[p] + 1
        fa = first[p]
        nxt = cell + step[d]
        for q, a in (
            ((nxt * 4 + d) if free[nxt] else -1, MOVE_AHEAD),
            (cell * 4 + (d - 1) % 4, ROTATE_LEFT),
            (cell * 4 + (d + 1) % 4, ROTATE_RIGHT),
        ):
            if q >= 0 and dist[q] == _UNREACHED:
                dist[q] = nd
                first[q] = a if fa < 0 else fa
                queue.append(q)
    return np.array(dist).reshape(s, s, 4), np.array(first).reshape(s, s, 4)


@lru_cache(maxsize=16)
def _pose_successors(s: int) -> tuple[list[int], list[int], list[int], list[int]]:
    """Per flat pose ``(x * s + y) * 4 + d`` of an s x s room: the pose a MoveAhead leads to and
    its cell (a corner, always a wall, where that would leave the room), and the poses after a
    RotateLeft and a RotateRight."""
    move, cell, left, right = [], [], [], []
    for x in range(s):
        for y in range(s):
            for d, (dx, dy) in enumerate(rules.DIR_VEC):
                nx, ny = x + dx, y + dy
                inside = 0 <= nx < s and 0 <= ny < s
                move.append((nx * s + ny) * 4 + d if inside else 0)
                cell.append(nx * s + ny if inside else 0)
                left.append((x * s + y) * 4 + (d - 1) % 4)
                right.append((x * s + y) * 4 + (d + 1) % 4)
    return move, cell, left, right


def pose_bfs_fast(walk: np.ndarray, x0: int, y0: int, d0: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`pose_bfs`, the same search in the same order (so the same ``dist`` and ``first``),
    layer by layer over precomputed successor lists: about twice as fast in Python. The expert
    searches with it; :func:`pose_bfs` states the search plainly (the test holds them equal)."""
    s = walk.shape[0]
    free = walk.ravel().tolist()
    move, cell, left, right = _pose_successors(s)
    n = s * s * 4
    dist = [_UNREACHED] * n
    first = [-1] * n
    start = (x0 * s + y0) * 4 + d0
    dist[start] = 0
    frontier = []
    for q, ok, a in (
        (move[start], free[cell[start]], MOVE_AHEAD),
        (left[start], True, ROTATE_LEFT),
        (right[start], True, ROTATE_RIGHT),
    ):
        if ok:
            dist[q], first[q] = 1, a
            frontier.append(q)
    k = 1
    while frontier:
        k += 1
        found = []
        for p in frontier:
            fa = first[p]
            q = move[p]
            if free[cell[p]] and dist[q] == _UNREACHED:
                dist[q], first[q] = k, fa
                found.append(q)
            q = left[p]
            if dist[q] == _UNREACHED:
                dist[q], first[q] = k, fa
                found.append(q)
            q = right[p]
            if dist[q] == _UNREACHED:
                dist[q], first[q] = k, fa
                found.append(q)
        frontier = found
    return np.array(dist).reshape(s, s, 4), np.array(first).reshape(s, s, 4)


_SEARCHES: OrderedDict[tuple, tuple[np.ndarray, np.ndarray]] = OrderedDict()  # least recently used first
_KEEP_SEARCHES = 8192  # (free floor, pose) states kept per process: about 3 kB each in a 12 x 12 room


def pose_search(walk: np.ndarray, x0: int, y0: int, d0: int) -> tuple[np.ndarray, np.ndarray]:
    """:func:`pose_bfs_fast`'s ``(dist, first)`` (as int32 and int8, read-only), kept for the
    process: the lanes of a sweep play the same episodes, so the expert meets the same free floor
    and pose again and again (96% of a rearrangement demo's searches were repeats)."""
    key = (walk.tobytes(), walk.shape[0], x0, y0, d0)
    found = _SEARCHES.get(key)
    if found is not None:
        _SEARCHES.move_to_end(key)
        return found
    dist, first = pose_bfs_fast(walk, x0, y0, d0)
    found = (dist.astype(np.int32), first.astype(np.int8))
    for a in found:
        a.setflags(write=False)
    _SEARCHES[key] = found
    if len(_SEARCHES) > _KEEP_SEARCHES:
        _SEARCHES.popitem(last=False)
    return found


def facing_poses(cell: tuple[int, int]) -> list[tuple[int, int, int]]:
    """The poses whose front cell is ``cell``."""
    x, y = cell
    return [(x - dx, y - dy, d) for d, (dx, dy) in enumerate(rules.DIR_VEC)]


def snap_poses(goal: tuple[int, int]) -> list[tuple[int, int, int]]:
    """The poses from which a Drop can snap to ``goal`` (``goal`` among their ``snap_cells``)."""
    gx, gy = goal
    out = []
    for d, (fx, fy) in enumerate(rules.DIR_VEC):
        lx, ly = rules.DIR_VEC[(d - 1) % 4]
        for ox, oy in ((0, 0), (lx, ly), (-lx, -ly)):
            out.append((gx - fx - ox, gy - fy - oy, d))
    return out


@dataclass
class _Memory:
    episode_id: str
    last_step: int = -1
    priority: dict[int, int] = field(default_factory=dict)
    target: int | None = None
    parking: bool = False
    picked_from: tuple[int, int] | None = None


class RearrangementExpert(Expert):
    name = "rearrangement-greedy"

    def __init__(self):
        self._memory: dict[int, _Memory] = {}

    def _mem(self, task) -> _Memory:
        m = self._memory.get(id(task))
        if m is None or m.episode_id != task.episode.episode_id or task.step_count < m.last_step:
            m = self._memory[id(task)] = _Memory(task.episode.episode_id)
        m.last_step = task.step_count
        return m

    def given_up(self, env: gym.Env) -> list[int]:
        """The objects (pickupables, then openables) the expert has given up in ``env``'s episode."""
        m = self._memory.get(id(env.unwrapped))
        return sorted(i for i, p in (m.priority.items() if m else ()) if p >= MAX_PRIORITY)

    @staticmethod
    def _fail(m: _Memory, i: int) -> None:
        m.priority[i] = m.priority.get(i, 0) + 1

    @staticmethod
    def _go(poses, walk, dist, first, final: int) -> tuple[int, int] | None:
        """``(cost, action)`` towards the nearest reachable pose of ``poses`` (``final`` when
        there), None when none is reachable."""
        s = walk.shape[0]
        best = None
        for x, y, d in poses:
            if 0 <= x < s and 0 <= y < s and walk[x, y] and dist[x, y, d] < _UNREACHED:
                if best is None or dist[x, y, d] < best[0]:
                    best = (int(dist[x, y, d]), final if dist[x, y, d] == 0 else int(first[x, y, d]))
        return best

    def act(self, env: gym.Env) -> int:
        task = env.unwrapped
        walk = task.cell_kind == EMPTY
        x0, y0 = task.agent_pos
        dist, first = pose_search(walk, int(x0), int(y0), int(task.agent_dir))  # pose_bfs's, faster
        return self.decide(task, walk, dist, first)

    def decide(self, task, walk: np.ndarray, dist: np.ndarray, first: np.ndarray) -> int:
        """The action for ``task``'s state given its free floor ``walk`` and the shortest paths
        from the agent's pose (:func:`pose_bfs`, :func:`pose_bfs_fast` or :func:`pose_search`, equal): everything
        :meth:`act` does after the search (the batched engine searches with the faster one)."""
        m = self._mem(task)
        goals = task.goal_cells
        if task.held >= 0:
            j = task.held
            if not m.parking and m.priority.get(j, 0) < MAX_PRIORITY:
                free_goal = task.cell_kind[goals[j]] == EMPTY
                go = self._go(snap_poses(goals[j]), walk, dist, first, DROP) if free_goal else None
                if go is not None:
                    return go[1]
                self._fail(m, j)  # one failure per pick-up that cannot be placed
                m.parking = True
            go = self._park(task, m, walk, dist, first)
            return DONE if go is None else go[1]
        m.parking = False
        energies = task.energies()
        n_pick = len(task.cells)
        best = None
        for i in np.flatnonzero(energies > 0).tolist():
            if m.priority.get(i, 0) >= MAX_PRIORITY:
                continue
            if i < n_pick:
                cell = tuple(int(v) for v in task.cells[i])
                extra = abs(cell[0] - goals[i][0]) + abs(cell[1] - goals[i][1])
                final = PICKUP
            else:
                cell = tuple(task.scene.openables[i - n_pick][:2])
                extra, final = 0, OPEN_CLOSE
            go = self._go(facing_poses(cell), walk, dist, first, final)
            if go is None:  # walled off for now: skipped, not a failure (nothing was tried)
                continue
            rank = (m.priority.get(i, 0), go[0] + extra, 0 if i == m.target else 1, i)
            if best is None or rank < best[0]:
                best = (rank, i, go[1])
        if best is None:
            return DONE
        m.target = best[1]
        if best[2] == PICKUP:
            m.picked_from = tuple(int(v) for v in task.cells[best[1]])
        return best[2]

    def _park(self, task, m: _Memory, walk, dist, first):
        """Towards the nearest pose whose Drop puts the held object on a free cell that is no
        object's goal, not where it was picked up, and leaves the free floor in one piece (the
        first two rules alone where no such cell is reachable)."""
        s = walk.shape[0]
        ok = walk.copy()
        ok[tuple(task.agent_pos)] = False
        for g in task.goal_cells:
            ok[g] = False
        if m.picked_from is not None:
            ok[m.picked_from] = False
        poses = [
            (x, y, d)
            for x in range(s)
            for y in range(s)
            for d in range(4)
            if walk[x, y] and dist[x, y, d] < _UNREACHED and ok[rules.front(x, y, d)]
        ]
        keeps: dict[tuple[int, int], bool] = {}
        for x, y, d in poses:
            c = rules.front(x, y, d)
            if c not in keeps:
                rest = walk.copy()
                rest[c] = False
                keeps[c] = connected(rest)
        go = self._go([p for p in poses if keeps[rules.front(*p)]], walk, dist, first, DROP)
        return go if go is not None else self._go(poses, walk, dist, first, DROP)
