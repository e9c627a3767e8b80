"""Train the example's frozen agent (``LavaAgent``) with ask4help's recurrent PPO on LavaGap.

    python train_agent.py            # 25k frames, ~30 s: the shipped agent.safetensors

The trainer is the one ``ask4help train-agent`` uses (``ask4help.rl.PPOTrainer``); the weights
are written as an ask4help checkpoint (safetensors + JSON metadata, kind ``agent``, task
``lavagap``) that ``lavagap:make_agent`` loads. Stop early for an agent that still fails often:
that is the regime where asking for help pays.
"""

from __future__ import annotations

import argparse
import json
import shlex
import sys
from dataclasses import replace
from pathlib import Path

import gymnasium as gym

sys.path.insert(0, str(Path(__file__).parent))

from lavagap import TASK, LavaAgent  # noqa: E402

from ask4help.checkpoint import save_checkpoint  # noqa: E402
from ask4help.config import AGENT_PPO  # noqa: E402
from ask4help.rl import PPOTrainer, seed_everything  # noqa: E402


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=25_000)
    ap.add_argument("--envs", type=int, default=16)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", type=Path, default=Path(__file__).with_name("agent.safetensors"))
    args = ap.parse_args(argv)
    seed_everything(args.seed)
    agent = LavaAgent()
    cfg = replace(AGENT_PPO, total_steps=args.steps, num_envs=args.envs, seed=args.seed, checkpoint_every=0)
    make = lambda seed: gym.vector.SyncVectorEnv(  # noqa: E731
        [lambda i=i: TASK.env("train-agent", i) for i in range(args.envs)],
        autoreset_mode=gym.vector.AutoresetMode.SAME_STEP,
    )
    trainer = PPOTrainer(agent, make, cfg)
    stats = trainer.train(progress=False)
    trainer.close()
    save_checkpoint(
        args.out,
        agent.state_dict(),
        {
            "kind": "agent",
            "task": "lavagap",
            "steps": trainer.global_step,
            "command": "python train_agent.py " + " ".join(shlex.quote(a) for a in (argv or sys.argv[1:])),
            "model_config": {"hidden": agent.belief_size},
        },
    )
    out = {
        "steps": trainer.global_step,
        "train_success": round(stats.get("episode/success", float("nan")), 3),
        "out": str(args.out),
    }
    print(json.dumps(out))
    return out


if __name__ == "__main__":
    main()
