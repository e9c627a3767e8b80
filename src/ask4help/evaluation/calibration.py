"""Deployment by help budget: pick the reward configuration for a target expert proportion.

Each configuration's expert proportion is measured on calibration episodes from the
``train-ask`` scenes (never val); ``--max-help F`` picks the configuration whose measured
proportion is the largest not above F. The calibration is stored next to the policy as
``<policy>.calibration.json`` by ``ask4help calibrate``.
"""

from __future__ import annotations

import json
from pathlib import Path

from ask4help.envs.objectnav.episodes import generate_episodes
from ask4help.envs.registry import task_config
from ask4help.errors import Ask4HelpError
from ask4help.evaluation.evaluate import evaluate_helper
from ask4help.evaluation.helpers import Ask4HelpHelper
from ask4help.help.rewards import mean_episode_return

CALIBRATION_SPLIT = "train-ask"


def calibration_path(policy_path: str | Path) -> Path:
    p = Path(policy_path)
    return p.with_name(p.name.removesuffix(".safetensors") + ".calibration.json")


def calibrate(setup, agent, policy, episodes: int = 150, seed: int = 0, envs: int = 16, progress=None,
              success_predictor=None) -> dict:
    """Expert proportion and success of every reward configuration on train-ask episodes (with the
    success predictor the policy reads, if it was trained with one)."""
    pool = generate_episodes(CALIBRATION_SPLIT, task_config(setup.task))
    chosen = pool[:: max(1, len(pool) // episodes)][:episodes]
    rows = []
    for i in range(len(setup.rewards.fail_costs)):
        if progress:
            progress(i)
        m = evaluate_helper(setup, agent, Ask4HelpHelper(policy, i), chosen, CALIBRATION_SPLIT, num_envs=envs,
                            seed=seed, reward_config=i, success_predictor=success_predictor)
        rows.append({"reward_config": i, "expert_proportion": m["expert_proportion"], "success": m["success"],
                     "asked_at_all": m["asked_at_all"], "expert_actions": m["expert_actions"],
                     "return": mean_episode_return(setup.rewards, i, m)})
    return {"split": CALIBRATION_SPLIT, "episodes": len(chosen), "seed": seed, "configs": rows}


def select_config(calibration: dict, max_help: float) -> int:
    """The configuration with the largest calibrated expert proportion not above ``max_help``."""
    if not 0.0 <= max_help <= 1.0:
        raise Ask4HelpError(f"--max-help must be a fraction in [0, 1], got {max_help}")
    ok = [r for r in calibration["configs"] if r["expert_proportion"] <= max_help]
    if not ok:
        least = min(r["expert_proportion"] for r in calibration["configs"])
        raise Ask4HelpError(f"no reward configuration asks for at most {max_help:.3f} help (the least is {least:.3f})")
    return max(ok, key=lambda r: (r["expert_proportion"], -r["reward_config"]))["reward_config"]


def load_calibration(policy_path: str | Path) -> dict | None:
    path = calibration_path(policy_path)
    if not path.exists():
        return None
    try:
        return json.loads(path.read_text())
    except (ValueError, OSError) as e:
        raise Ask4HelpError(f"unreadable calibration file {path} ({e})") from None
