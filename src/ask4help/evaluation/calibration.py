"""Deployment by help budget: pick the reward configuration for a target expert proportion.

Each configuration's expert proportion is measured on calibration episodes from the
``train-ask`` scenes (never val); ``--max-help F`` picks the configuration whose measured
proportion is the largest not above F. The calibration is stored next to the policy as
``<policy>.calibration.json`` by ``ask4help calibrate``.
"""

from __future__ import annotations

from pathlib import Path

from pydantic import Field
from typing_extensions import Annotated, NotRequired, TypedDict

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.evaluate import evaluate_helper
from ask4help.evaluation.helpers import Ask4HelpHelper
from ask4help.help.rewards import mean_episode_return
from ask4help.tasks import get_task

CALIBRATION_SPLIT = "train-ask"

_Fraction = Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)]
CalibrationRow = TypedDict("CalibrationRow", {
    "reward_config": Annotated[int, Field(ge=0)],
    "expert_proportion": _Fraction,
    "success": _Fraction,
    "asked_at_all": NotRequired[_Fraction],
    "expert_actions": NotRequired[Annotated[float, Field(ge=0, allow_inf_nan=False)]],
    "return": NotRequired[float],
})


class CalibrationFile(TypedDict):
    """The schema of ``<policy>.calibration.json`` (checked whenever it is read)."""

    split: str
    episodes: Annotated[int, Field(ge=1)]
    seed: int
    configs: Annotated[list[CalibrationRow], Field(min_length=1)]
    success_predictor: NotRequired[str]


def calibration_path(policy_path: str | Path) -> Path:
    p = Path(policy_path)
    return p.with_name(p.name.removesuffix(".safetensors") + ".calibration.json")


def calibrate(setup, agent, policy, episodes: int = 150, seed: int = 0, envs: int = 16, progress=None,
              success_predictor=None) -> dict:
    """Expert proportion and success of every reward configuration on train-ask episodes (with the
    success predictor the policy reads, if it was trained with one)."""
    if episodes < 1:
        raise Ask4HelpError(f"--episodes must be at least 1, got {episodes}")
    task = get_task(setup.task)
    if task.has_fixed_episodes(CALIBRATION_SPLIT):  # spread over the whole list (every scene)
        pool = task.episodes(CALIBRATION_SPLIT)
        chosen = pool[:: max(1, len(pool) // episodes)][:episodes]
    else:
        chosen = task.episodes(CALIBRATION_SPLIT, episodes, seed)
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


def load_calibration(policy_path: str | Path, num_configs: int | None = None) -> dict | None:
    """The calibration stored beside a policy (None when there is none), every field checked
    (with ``num_configs``, also that each row's configuration exists in the policy)."""
    from ask4help.validation import parse, read_json_file

    path = calibration_path(policy_path)
    if not path.exists():
        return None
    where = f"calibration file {path}"
    data = read_json_file(path, where)
    parse(CalibrationFile, data, where)
    if num_configs is not None:
        bad = [r["reward_config"] for r in data["configs"] if r["reward_config"] >= num_configs]
        if bad:
            raise Ask4HelpError(f"{where}: configs: reward_config {bad[0]} does not exist in the policy "
                                f"(it has 0..{num_configs - 1}); recalibrate with ask4help calibrate")
    return data
