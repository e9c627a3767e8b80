"""Which fine-tuning recipe ``ask4help improve`` uses (docs/findings/learning-from-help.md).

One round's data, recorded as ``improve`` records it: the shipped ObjectNav agent and policy deployed
on the first 300 ``train-agent`` episodes at ``--target-success 0.95`` (its calibration's pick). The
agent is fine-tuned on it with each recipe of the grid, from the same seed, and measured alone on
the 400 ``calib`` episodes (never val or test: they report results). One torch thread.

    python benchmarks/finetune_grid.py            # writes nothing; prints one JSON line per recipe
"""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch

from ask4help.config import FinetuneConfig
from ask4help.evaluation.deploy import DeploymentRule, pick_for_target
from ask4help.evaluation.evaluate import run_helper
from ask4help.evaluation.helpers import Ask4HelpHelper, NoHelp
from ask4help.help.loading import load_deployment
from ask4help.improve.dataset import Provenance, episodes_table, read_round, write_round
from ask4help.improve.finetune import finetune_agent
from ask4help.improve.record import record_episodes
from ask4help.tasks import get_task

GRID = (
    dict(kl_weight=0.0, epochs=8, lr=3e-4),
    dict(kl_weight=0.0, epochs=20, lr=3e-4),
    dict(kl_weight=1.0, epochs=20, lr=3e-4),
    dict(kl_weight=0.1, epochs=20, lr=3e-4),
    dict(kl_weight=0.1, epochs=20, lr=1e-3),
    dict(kl_weight=0.1, epochs=20, lr=3e-4, freeze_encoder=True),
    dict(kl_weight=0.0, epochs=40, lr=1e-3),
)


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=300, help="train-agent episodes deployed")
    args = ap.parse_args(argv)
    torch.set_num_threads(1)
    task = get_task("objectnav")
    problem, policy, _ = load_deployment(task)
    pick = pick_for_target(problem, policy, None, DeploymentRule(target_success=0.95))
    helper = Ask4HelpHelper(policy, pick.reward_config, ask_threshold=pick.ask_threshold)
    recorded = record_episodes(problem, helper, task.episodes("train-agent")[: args.episodes], "train-agent")
    with tempfile.TemporaryDirectory() as tmp:  # through the dataset, as improve reads it back
        path = write_round(
            Path(tmp) / "round_01.parquet",
            episodes_table(recorded, task.name, Provenance(1, "ask4help", "train-agent", "")),
        )
        data = read_round(path, task.name)
    calib = task.episodes("calib")

    def alone(agent) -> float:
        return float(
            np.mean([r["success"] for r in run_helper(replace(problem, agent=agent), NoHelp(), calib, "calib")])
        )

    labels = sum(e.labels for e in data)
    print(json.dumps({"recipe": "no fine-tuning", "labels": labels, "calib_alone": alone(problem.agent)}), flush=True)
    for recipe in GRID:
        t0 = time.time()
        agent, stats = finetune_agent(problem.agent, data, replace(FinetuneConfig(), **recipe), seed=0)
        row = {
            "recipe": recipe,
            "seconds": round(time.time() - t0),
            "label_accuracy": round(stats["label_accuracy"], 3),
        }
        print(json.dumps({**row, "calib_alone": alone(agent)}), flush=True)


if __name__ == "__main__":
    main()
