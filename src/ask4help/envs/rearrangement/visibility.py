"""The batched rearrangement engine's view geometry: which cells a view of size ``v`` covers, and
MiniGrid's occlusion (``Grid.process_vis``) for a whole batch of views at once (a table per view
row; cell by cell above 9 x 9), tested equal to MiniGrid's own."""

from __future__ import annotations

from functools import lru_cache

import numpy as np


def view_offsets(v: int) -> tuple[np.ndarray, np.ndarray]:
    """(4, V, V) x and y offsets from the agent of each cell of MiniGrid's egocentric view, per
    heading: ``get_view_exts``'s slice, then ``agent_dir + 1`` left rotations, as ``gen_obs_grid``."""
    ox, oy = np.zeros((4, v, v), dtype=np.int64), np.zeros((4, v, v), dtype=np.int64)
    for d in range(4):
        top = {0: (0, -(v // 2)), 1: (-(v // 2), 0), 2: (-v + 1, -(v // 2)), 3: (-(v // 2), -v + 1)}[d]
        gx = np.array([[top[0] + i for j in range(v)] for i in range(v)])
        gy = np.array([[top[1] + j for j in range(v)] for i in range(v)])
        for _ in range(d + 1):  # Grid.rotate_left: new[j, v - 1 - i] = old[i, j]
            nx, ny = np.empty_like(gx), np.empty_like(gy)
            for i in range(v):
                for j in range(v):
                    nx[j, v - 1 - i], ny[j, v - 1 - i] = gx[i, j], gy[i, j]
            gx, gy = nx, ny
        ox[d], oy[d] = gx, gy
    return ox, oy


def process_vis(see: np.ndarray) -> np.ndarray:
    """MiniGrid's ``Grid.process_vis`` for M views at once: ``see`` (M, V, V) whether each view
    cell lets the eye through (empty, or an object that ``see_behind``), the agent at
    ``(V // 2, V - 1)``; returns the (M, V, V) visibility mask.

    ``process_vis`` sweeps the view row by row (``j`` from the agent's row away), each row left to
    right then right to left, and what a row's sweep leaves depends only on the row's mask and
    see-through flags as it starts; it also marks cells of the next row. So each row is one
    lookup in a table of every (mask, flags) pair of a row (:func:`_row_sweeps`), seven lookups
    for all M views instead of MiniGrid's cell-by-cell loop."""
    m, v = see.shape[0], see.shape[1]
    if v > _TABLE_MAX_VIEW:
        return _process_vis_loop(see)
    final_row, next_row = _row_sweeps(v)
    pow2 = 1 << np.arange(v, dtype=np.int64)
    flags = (see.astype(np.int64) * pow2[None, :, None]).sum(axis=1)  # (M, V): row j's flags as bits over i
    rows = np.zeros((m, v), dtype=np.int64)
    rows[:, v - 1] = 1 << (v // 2)
    for j in range(v - 1, -1, -1):
        key = (rows[:, j] << v) | flags[:, j]
        rows[:, j] = final_row[key]
        if j > 0:
            rows[:, j - 1] |= next_row[key]
    return ((rows[:, None, :] >> np.arange(v)[None, :, None]) & 1).astype(bool)


_TABLE_MAX_VIEW = 9  # a row table has 4^V entries: up to a 9 x 9 view; larger views sweep cell by cell


def _process_vis_loop(see: np.ndarray) -> np.ndarray:
    """:func:`process_vis` cell by cell (MiniGrid's loop, each step over all M views)."""
    m, v = see.shape[0], see.shape[1]
    mask = np.zeros((m, v, v), dtype=bool)
    mask[:, v // 2, v - 1] = True
    for j in range(v - 1, -1, -1):
        for i in range(0, v - 1):
            c = mask[:, i, j] & see[:, i, j]
            mask[:, i + 1, j] |= c
            if j > 0:
                mask[:, i + 1, j - 1] |= c
                mask[:, i, j - 1] |= c
        for i in range(v - 1, 0, -1):
            c = mask[:, i, j] & see[:, i, j]
            mask[:, i - 1, j] |= c
            if j > 0:
                mask[:, i - 1, j - 1] |= c
                mask[:, i, j - 1] |= c
    return mask


@lru_cache(maxsize=8)
def _row_sweeps(v: int) -> tuple[np.ndarray, np.ndarray]:
    """For every row state (mask bits << V | see-through bits, over the row's cells i): the row's
    mask after ``process_vis``'s two sweeps, and the cells of the next row (j - 1) they mark.
    Computed by running exactly those sweeps, for all 4^V states at once."""
    keys = np.arange(1 << (2 * v), dtype=np.int64)
    mask = ((keys[:, None] >> (v + np.arange(v))) & 1).astype(bool)
    see = ((keys[:, None] >> np.arange(v)) & 1).astype(bool)
    nxt = np.zeros_like(mask)
    for i in range(0, v - 1):
        c = mask[:, i] & see[:, i]
        mask[:, i + 1] |= c
        nxt[:, i + 1] |= c
        nxt[:, i] |= c
    for i in range(v - 1, 0, -1):
        c = mask[:, i] & see[:, i]
        mask[:, i - 1] |= c
        nxt[:, i - 1] |= c
        nxt[:, i] |= c
    pow2 = 1 << np.arange(v, dtype=np.int64)
    return (mask * pow2).sum(axis=1), (nxt * pow2).sum(axis=1)


__all__ = ["process_vis", "view_offsets"]
