"""``ask4help evaluate``: run a helper on a split and print its metrics."""

from __future__ import annotations

import json

import typer
from rich.console import Console
from rich.table import Table

from ask4help.cli.app import app
from ask4help.envs import make_task_env
from ask4help.envs.registry import task_config
from ask4help.errors import UnknownChoiceError
from ask4help.evaluation.episodes import select_episodes
from ask4help.evaluation.metrics import aggregate
from ask4help.evaluation.runner import run_episodes
from ask4help.experts import ShortestPathExpert

HELPERS = ("expert",)


@app.command()
def evaluate(
    task: str = typer.Option("objectnav", help="Task: objectnav or objectnav-tiny."),
    split: str = typer.Option("val", help="Split: train-agent, train-ask, val or test."),
    helper: str = typer.Option("expert", help=f"Who acts: {', '.join(HELPERS)}."),
    scene: str = typer.Option(None, help="Only episodes in this scene id (e.g. val-3)."),
    category: str = typer.Option(None, help="Only episodes with this target category (e.g. 'red ball')."),
    episodes: int = typer.Option(None, help="Evaluate only the first N episodes."),
    as_json: bool = typer.Option(False, "--json", help="Print one JSON object instead of a table."),
) -> None:
    """Evaluate a helper on a split's episodes: success, SPL, episode length, distance to target."""
    cfg = task_config(task)
    if helper not in HELPERS:
        raise UnknownChoiceError("helper", helper, HELPERS)
    chosen = select_episodes(split, cfg, scene=scene, category=category, limit=episodes)
    env = make_task_env(task, split)
    expert = ShortestPathExpert()
    results = aggregate(run_episodes(env, chosen, expert.act))
    results = {"task": task, "split": split, "helper": helper, **results}
    if as_json:
        typer.echo(json.dumps(results))
        return
    keys = ("success", "spl", "episode_length", "dist_to_target", "episodes")
    table = Table(title=f"{helper} on {task}/{split}")
    for key in keys:
        table.add_column(key)
    table.add_row(*(f"{results[k]:.3f}" if isinstance(results[k], float) else str(results[k]) for k in keys))
    Console().print(table)
