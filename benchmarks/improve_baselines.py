"""The baselines of ``ask4help improve`` on the same task and the same expert labels (docs/task-results/improve.md).

Given a finished ``improve`` run (``--run DIR``, its round 0 agent the starting point):

* **Full DAgger**: the expert labels every state the agent visits (what a simulator gives for free and
  a person does not). ``ask4help train-agent --algo dagger --init-from round_00/agent.safetensors
  --teacher-forcing-steps 0`` (the agent acts, the expert labels), a checkpoint every
  ``--dagger-every`` labels; each checkpoint's agent alone on test. Reported: the labels it needs to
  reach the loop's last agent-alone success on test, and the loop's labels over them.
* **Behaviour cloning** on expert demonstrations with as many labels as the loop spent: the expert
  alone on ``train-agent`` episodes (from the first, until the labels reach the loop's), the round 0
  agent fine-tuned on them with the loop's recipe; its agent alone on val and test.

Writes ``DIR/baselines.json``::

    python benchmarks/improve_baselines.py --run docs/results/improve
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _alone(problem, agent, split: str) -> float:
    from ask4help.evaluation.evaluate import run_helper
    from ask4help.evaluation.helpers import NoHelp

    episodes = problem.task.episodes(split)
    rows = run_helper(replace(problem, agent=agent), NoHelp(), episodes, split, engine="cached")
    return float(np.mean([r["success"] for r in rows]))


def _load(task, path):
    from ask4help.agents.registry import load_agent

    return load_agent(path, task, task.env("val"))


def dagger(run: Path, problem, target: float, every: int, most: int, work: Path) -> dict:
    out = work / "dagger"
    cmd = [
        sys.executable, "-m", "ask4help", "train-agent", "--task", problem.task.name, "--algo", "dagger",
        "--init-from", str(run / "round_00" / "agent.safetensors"), "--teacher-forcing-steps", "0",
        "--final-beta", "0", "--steps", str(most), "--checkpoint-every", str(every), "--out", str(out),
        "--no-progress",
    ]  # fmt: skip
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, text=True)
    curve = []
    for ckpt in sorted((out / "checkpoints").glob("step_*/model.safetensors")):
        labels = int(ckpt.parent.name.removeprefix("step_"))
        success = _alone(problem, _load(problem.task, ckpt), "test")
        curve.append({"labels": labels, "agent_success_test": success})
        print(json.dumps({"dagger": curve[-1]}), flush=True)
        if success >= target:
            break
    reached = next((c["labels"] for c in curve if c["agent_success_test"] >= target), None)
    return {"curve": curve, "labels_to_reach": reached, "label_budget": most}


def behaviour_cloning(run: Path, problem, labels: int, recipe) -> dict:
    from ask4help.evaluation.helpers import ExpertOnly
    from ask4help.improve.finetune import finetune_agent
    from ask4help.improve.record import record_episodes

    pool = problem.task.episodes("train-agent")
    demos = record_episodes(problem, ExpertOnly(), pool[:200], "train-agent")
    spent, keep = 0, []
    for e in demos:
        if spent >= labels:
            break
        keep.append(e)
        spent += e.labels
    agent, _ = finetune_agent(problem.agent, keep, recipe, seed=0, obs_to_tensor=problem.task.obs_to_tensor)
    return {
        "episodes": len(keep),
        "labels": spent,
        "agent_success_val": _alone(problem, agent, "val"),
        "agent_success_test": _alone(problem, agent, "test"),
    }


def main(argv=None) -> None:
    from ask4help.config import ImproveConfig, from_dict
    from ask4help.help.loading import load_help_policy
    from ask4help.help.problem import HelpProblem
    from ask4help.tasks import get_task

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--run", type=Path, required=True, help="a finished ask4help improve run directory")
    ap.add_argument("--dagger-every", type=int, default=2048, help="labels between DAgger checkpoints")
    ap.add_argument("--dagger-most", type=int, default=65536, help="the most labels DAgger gets")
    args = ap.parse_args(argv)
    saved = json.loads((args.run / "improve.json").read_text())
    cfg = from_dict(ImproveConfig, saved["config"])
    task = get_task(saved["round_zero"]["task"])
    rounds = json.loads((args.run / "rounds.json").read_text())
    last = rounds[-1]
    agent = _load(task, args.run / "round_00" / "agent.safetensors")
    _, setup, _ = load_help_policy(args.run / "round_00" / "policy.safetensors", task, agent)
    problem = HelpProblem(task, setup, agent)
    result = {"loop": {"labels": last["labels"], "agent_success_test": last["agent_success_test"]}}
    result["behaviour_cloning"] = behaviour_cloning(args.run, problem, last["labels"], cfg.finetune)
    print(json.dumps({"behaviour_cloning": result["behaviour_cloning"]}), flush=True)
    with tempfile.TemporaryDirectory() as tmp:
        d = dagger(args.run, problem, last["agent_success_test"], args.dagger_every, args.dagger_most, Path(tmp))
    result["full_dagger"] = d
    if d["labels_to_reach"]:
        result["loop_labels_over_dagger_labels"] = last["labels"] / d["labels_to_reach"]
    (args.run / "baselines.json").write_text(json.dumps(result, indent=1) + "\n")
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
