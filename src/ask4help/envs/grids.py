"""Grid helpers the worlds share."""

from __future__ import annotations

from collections import deque

import numpy as np


def connected(free: np.ndarray) -> bool:
    """Whether the True cells of ``free`` form one 4-connected region (and there is one)."""
    cells = np.argwhere(free)
    if len(cells) == 0:
        return False
    seen = np.zeros_like(free, dtype=bool)
    start = tuple(cells[0])
    seen[start] = True
    queue, n = deque([start]), 1
    w, d = free.shape
    while queue:
        x, z = queue.popleft()
        for nx, nz in ((x + 1, z), (x - 1, z), (x, z + 1), (x, z - 1)):
            if 0 <= nx < w and 0 <= nz < d and free[nx, nz] and not seen[nx, nz]:
                seen[nx, nz] = True
                n += 1
                queue.append((nx, nz))
    return n == len(cells)


__all__ = ["connected"]
