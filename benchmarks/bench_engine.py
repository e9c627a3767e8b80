"""The batched ObjectNav engine (envs/objectnav/batched.py) against gymnasium's SyncVectorEnv of
ObjectNavEnv, in the same run: env steps/s with an expert query per env step, autoreset included.
Prints a markdown table; run with `make bench` or directly."""

from __future__ import annotations

import rates
from ask4help.envs.objectnav.batched import BatchedObjectNav
from ask4help.envs.objectnav.env import ObjectNavEnv
from ask4help.envs.objectnav.episodes import load_episodes
from ask4help.experts import ShortestPathExpert

from table import print_table


def sync_rate(n: int, steps: int, episodes) -> float:
    """SyncVectorEnv x n of ObjectNavEnv with one expert query per env step."""
    return rates.sync_rate(lambda eps: ObjectNavEnv("val", episodes=eps), ShortestPathExpert(), n, steps, episodes)


def batched_rate(n: int, steps: int, episodes) -> float:
    engine = BatchedObjectNav([episodes[i % len(episodes) :: n] or [episodes[i % len(episodes)]] for i in range(n)])
    return rates.batched_rate(engine, steps)


def main() -> list[tuple[str, str]]:
    episodes = load_episodes("val")
    BatchedObjectNav([episodes])  # builds the pose tables outside the timing
    sync16 = sync_rate(16, 3000, episodes)
    rows = [("SyncVectorEnv x16 + expert per step, env steps/s", f"{sync16:,.0f}")]
    for n in (16, 256, 4096):
        rate = batched_rate(n, max(200, 400_000 // n), episodes)
        rows.append((f"batched engine x{n} + expert per step, env steps/s", f"{rate:,.0f}"))
        rows.append((f"ratio batched x{n} / SyncVectorEnv x16", f"{rate / sync16:.1f}x"))
    print_table(rows, note="1 process, numpy")
    return rows


if __name__ == "__main__":
    main()
