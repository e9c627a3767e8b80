"""``ask4help train-success-predictor``: train the frozen success predictor for a frozen agent.

The agent acts alone on ``train-ask`` episodes; the predictor (GRU over the agent's beliefs + MLP)
learns the probability that the episode eventually succeeds; a holdout of those episodes picks the
epoch; AUC, accuracy and base rate are measured on the fixed ``val`` episodes and stored in the
checkpoint. Progress goes to stderr, the metrics to stdout.
"""

from __future__ import annotations

import math
import shlex
import sys
from pathlib import Path

import typer

from ask4help.cli.app import app
from ask4help.cli.common import (
    agent_option,
    config_seed_option,
    envs_option,
    episodes_option,
    path_option,
    task_option,
    with_flags,
)
from ask4help.cli.output import emit_json, json_command, json_option, json_out_option
from ask4help.config import SuccessPredictorConfig
from ask4help.errors import Ask4HelpError
from ask4help.outputs import check_output_file

DEFAULTS = SuccessPredictorConfig()


def _round(obj):
    if isinstance(obj, dict):
        return {k: _round(v) for k, v in obj.items()}
    if isinstance(obj, float):
        return None if not math.isfinite(obj) else round(obj, 4)
    return obj


@app.command("train-success-predictor")
@json_command
def train_success_predictor_cmd(
    task: str = task_option(),
    agent: Path = agent_option(" [default: the task's shipped one]."),
    out: Path = path_option("Where to write the predictor (FILE.safetensors)."),
    episodes: int = episodes_option(
        f"train-ask episodes to collect [default: {DEFAULTS.episodes}].", min=2, max=1_000_000
    ),
    seed: int = config_seed_option(DEFAULTS.seed),
    envs: int = envs_option(f"Parallel envs for collection [default: {DEFAULTS.num_envs}]."),
    epochs: int = typer.Option(
        None, min=1, max=100_000, help=f"At most this many epochs [default: {DEFAULTS.epochs}]."
    ),
    val_episodes: int = episodes_option("Measure on this many val episodes, spread over the scenes [default: all]."),
    balance: bool = typer.Option(DEFAULTS.balance_classes, help="Class-balanced BCE (pos_weight)."),
    as_json: bool = json_option(),
    json_out: Path = json_out_option(),
) -> None:
    """Train the success predictor (P(episode succeeds) from the frozen agent's beliefs)."""
    from ask4help.agents.registry import load_agent
    from ask4help.cli.common import resolve_task
    from ask4help.evaluation.success_predictor import train_success_predictor
    from ask4help.help.loading import default_agent_path
    from ask4help.help.success_predictor import PredictorRecord, save_success_predictor

    task_obj = resolve_task(task)
    task = task_obj.name
    if out is None:
        raise Ask4HelpError("train-success-predictor needs --out FILE.safetensors")
    check_output_file(out)  # before the collection and training, not after
    if agent is None:
        agent = default_agent_path(task_obj)
        if agent is None or not agent.exists():
            raise Ask4HelpError(
                f"no shipped agent for task {task!r} ({agent}); pass --agent PATH "
                "(train one with `ask4help train-agent`)"
            )
    cfg = with_flags(
        DEFAULTS,
        episodes=episodes,
        seed=seed,
        num_envs=envs,
        epochs=epochs,
        val_episodes=val_episodes,
        balance_classes=balance,
    )

    probe = task_obj.env("train-ask")
    frozen = load_agent(agent, task_obj, probe)
    probe.close()
    model, report = train_success_predictor(frozen, task_obj, cfg, log=lambda s: typer.echo(s, err=True))
    command = "ask4help " + " ".join(shlex.quote(a) for a in sys.argv[1:])
    made = PredictorRecord(agent=frozen, agent_path=agent, metrics=report, steps=report["updates"], command=command)
    save_success_predictor(out, model, task, cfg, made)
    from ask4help.shipped import record_path

    result = _round({"task": task, "out": str(out), "agent": record_path(agent), **report})
    emit_json(result, as_json, json_out)
    if as_json:
        return
    for part in ("val", "holdout"):
        m = result[part]
        typer.echo(
            f"{part:8s} AUC step {m['auc_step']}  AUC episode (last step) {m['auc_episode_last']}  "
            f"acc step {m['accuracy_step']}  acc episode {m['accuracy_episode_last']}  "
            f"base rate {m['base_rate']}  ({m['episodes']} episodes, {m['steps']} steps)"
        )
    typer.echo(f"best epoch {result['best_epoch']} of {result['epochs_run']}; wrote {out}")
