"""How many intra-op threads torch uses: decided here, for every command, trainer and worker.

The models are small and the machines this runs on are often 2-core laptops: with two threads
on a busy 2-core machine torch ran up to 50x slower (measured), so the default is one thread.
A user who sets ``OMP_NUM_THREADS`` keeps their choice; a config may ask for a number
(``PPOConfig.torch_threads``, 0 = leave it), and a forked worker always uses one.
"""

from __future__ import annotations

import os


def limit_torch_threads(n: int | None = None) -> None:
    """``n`` threads when given (> 0); else one, unless the user set ``OMP_NUM_THREADS``."""
    import torch

    if n is not None:
        if n > 0:
            torch.set_num_threads(n)
    elif "OMP_NUM_THREADS" not in os.environ:
        torch.set_num_threads(1)


__all__ = ["limit_torch_threads"]
