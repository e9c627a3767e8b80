"""Room rearrangement (the paper's second task): a 1-phase gridworld RoomR on MiniGrid.

``scenes`` (single rooms, splits), ``episodes`` (start and goal states, versioned val/test lists),
``rules`` (reach, snap, energy, metrics), ``env`` (the gymnasium env), ``task`` (the registered
``rearrangement`` / ``rearrangement-tiny`` tasks).
"""
