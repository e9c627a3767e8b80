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

from collections import deque
from dataclasses import dataclass, field

import gymnasium as gym
import numpy as np

from ask4help.envs.rearrangement import rules
from ask4help.envs.rearrangement.env import (DONE, DROP, EMPTY, MOVE_AHEAD, OPEN_CLOSE, PICKUP, ROTATE_LEFT,
                                             ROTATE_RIGHT)
from ask4help.envs.rearrangement.scenes import connected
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
        for q, a in (((nxt * 4 + d) if free[nxt] else -1, MOVE_AHEAD),
                     (cell * 4 + (d - 1) % 4, ROTATE_LEFT), (cell * 4 + (d + 1) % 4, ROTATE_RIGHT)):
            if q >= 0 and dist[q] == _UNREACHED:
                dist[q] = nd
                first[q] = a if fa < 0 else fa
                queue.append(q)
    return np.array(dist).reshape(s, s, 4), np.array(first).reshape(s, s, 4)


_RANK_ACTION = np.array([MOVE_AHEAD, ROTATE_LEFT, ROTATE_RIGHT, -1], dtype=np.int64)
_DX = np.array([v[0] for v in rules.DIR_VEC])
_DY = np.array([v[1] for v in rules.DIR_VEC])


def pose_bfs_batch(walk: np.ndarray, x0: np.ndarray, y0: np.ndarray, d0: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """:func:`pose_bfs` for M searches at once, one breadth-first layer per iteration as array
    operations: ``walk`` (M, S, S), start poses (M,); returns ``(dist, first)`` (M, S, S, 4), equal
    to M calls of :func:`pose_bfs`.

    Why the first actions agree: :func:`pose_bfs` queues the start's successors in the order
    MoveAhead, RotateLeft, RotateRight, and a pose's first action is that of the pose that found
    it, so every layer of its queue holds first the poses whose first action is MoveAhead, then
    RotateLeft, then RotateRight. A pose is found by the first of its predecessors in the previous
    layer, i.e. one of the lowest group: its first action is the least, in that order, of its
    predecessors' in the previous layer. That minimum is what each layer here takes."""
    walk = np.asarray(walk, dtype=bool)
    m, s = walk.shape[0], walk.shape[1]
    rows = np.arange(m)
    x0, y0, d0 = (np.asarray(v, dtype=np.int64).reshape(m) for v in (x0, y0, d0))
    # heading-major (M, 4, S, S) internally; rank: 0 MoveAhead, 1 RotateLeft, 2 RotateRight first, 3 none
    layer = np.zeros((m, 4, s, s), dtype=np.int16)  # 1 + distance where reached
    rank = np.full((m, 4, s, s), 3, dtype=np.int8)
    # the last layer's ranks (3 elsewhere), headings padded cyclically: [3, 0, 1, 2, 3, 0], so that
    # the poses a RotateLeft (from heading e + 1) and a RotateRight (from e - 1) come from are views
    src = np.full((m, 6, s, s), 3, dtype=np.int8)
    core, after_left, after_right = src[:, 1:5], src[:, 2:6], src[:, 0:4]
    layer[rows, d0, x0, y0] = 1
    # layer 1: the start's own successors, each its own first action
    fx = x0 + _DX[d0]
    fy = y0 + _DY[d0]
    ok = walk[rows, fx, fy]
    layer[rows[ok], d0[ok], fx[ok], fy[ok]] = 2
    rank[rows[ok], d0[ok], fx[ok], fy[ok]] = 0
    for r, nd in ((1, (d0 - 1) % 4), (2, (d0 + 1) % 4)):
        layer[rows, nd, x0, y0] = 2
        rank[rows, nd, x0, y0] = r
    closed = np.repeat(~walk[:, None], 4, axis=1) | (layer > 0)  # walls and reached poses
    core[...] = np.where(layer == 2, rank, np.int8(3))
    src[:, 0], src[:, 5] = src[:, 4], src[:, 1]
    cand = np.empty((m, 4, s, s), dtype=np.int8)
    new = np.empty((m, 4, s, s), dtype=bool)
    k = 2
    while True:
        np.minimum(after_left, after_right, out=cand)
        # a MoveAhead: east from x - 1, south from y - 1, west from x + 1, north from y + 1
        np.minimum(cand[:, 0, 1:, :], core[:, 0, :-1, :], out=cand[:, 0, 1:, :])
        np.minimum(cand[:, 1, :, 1:], core[:, 1, :, :-1], out=cand[:, 1, :, 1:])
        np.minimum(cand[:, 2, :-1, :], core[:, 2, 1:, :], out=cand[:, 2, :-1, :])
        np.minimum(cand[:, 3, :, :-1], core[:, 3, :, 1:], out=cand[:, 3, :, :-1])
        np.putmask(cand, closed, 3)
        np.less(cand, 3, out=new)
        if not new.any():
            break
        k += 1
        np.putmask(layer, new, k)
        np.putmask(rank, new, cand)
        closed |= new
        core[...] = cand
        src[:, 0], src[:, 5] = src[:, 4], src[:, 1]
    dist = np.where(layer > 0, layer.astype(np.int64) - 1, _UNREACHED).transpose(0, 2, 3, 1)
    return np.ascontiguousarray(dist), np.ascontiguousarray(_RANK_ACTION[rank].transpose(0, 2, 3, 1))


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
        dist, first = pose_bfs(walk, int(x0), int(y0), int(task.agent_dir))
        return self.decide(task, walk, dist, first)

    def decide(self, task, walk: np.ndarray, dist: np.ndarray, first: np.ndarray) -> int:
        """The action for ``task``'s state given its free floor ``walk`` and the shortest paths
        from the agent's pose (:func:`pose_bfs`, or a row of :func:`pose_bfs_batch`): everything
        :meth:`act` does after the search (the batched engine searches for many envs at once)."""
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
        poses = [(x, y, d) for x in range(s) for y in range(s) for d in range(4)
                 if walk[x, y] and dist[x, y, d] < _UNREACHED and ok[rules.front(x, y, d)]]
        keeps: dict[tuple[int, int], bool] = {}
        for x, y, d in poses:
            c = rules.front(x, y, d)
            if c not in keeps:
                rest = walk.copy()
                rest[c] = False
                keeps[c] = connected(rest)
        go = self._go([p for p in poses if keeps[rules.front(*p)]], walk, dist, first, DROP)
        return go if go is not None else self._go(poses, walk, dist, first, DROP)
