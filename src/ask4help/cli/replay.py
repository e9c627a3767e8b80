"""``ask4help replay``: watch a helper's episodes as GIFs (the expert's steps framed red)."""

from __future__ import annotations

from pathlib import Path

import typer

from ask4help.cli.app import app
from ask4help.cli.common import AGENT_HELP, MAX_SEED, TASK_HELP, load_agent_or_default, path_arg
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.tasks import get_task


def write_helper_replays(out: Path, task_obj, split: str, helper: str, frozen, agent_path: str, net, setup,
                         predictor, reward_config: int, episodes: list, seed: int, make_helper_fn, make_expert_fn,
                         title: str) -> list[dict]:
    """GIFs of ``episodes`` (episode k with help-loop seed ``seed + k``, as ``human serve`` plays
    them), ``index.html`` and ``replays.json`` in ``out``."""
    from ask4help.evaluation.replay import write_replays
    from ask4help.evaluation.stepper import EpisodeStepper

    def stepper(k):
        return EpisodeStepper(task_obj, setup, frozen, make_helper_fn(), make_expert_fn(seed + k), split, episodes[k],
                              seed + k, reward_config, predictor)

    about = {"task": task_obj.name, "split": split, "helper": helper, "agent": agent_path, "seed": seed,
             "reward_config": reward_config if helper == "ask4help" else None}
    return write_replays(out, episodes, stepper, title, about)


DEMO_REPLAYS = 3
DEMO_TARGET = 0.9  # the replays' deployment: --target-success 0.9 (calibrated, confidence 0.9)


def demo_replays(out: Path, task: str = "objectnav", episodes: int = DEMO_REPLAYS) -> Path:
    """``ask4help demo``'s replays: the task's shipped policy at the calibrated configuration for
    ``--target-success 0.9`` on ``episodes`` val episodes spread over the scenes, in ``out``."""
    from ask4help.cli.evaluate import make_expert
    from ask4help.cli.human import load_ask4help, study_episodes
    from ask4help.evaluation.helpers import Ask4HelpHelper
    from ask4help.outputs import check_output_dir

    task_obj = get_task(task)
    check_output_dir(out)
    loaded = load_ask4help(task_obj, None, None, None, None, None, target_success=DEMO_TARGET)
    chosen, _ = study_episodes(task_obj, "val", episodes, 0)
    config = loaded["reward_config"]
    write_helper_replays(out, task_obj, "val", "ask4help", loaded["agent"], loaded["agent_path"], loaded["policy"],
                         loaded["setup"], None, config, chosen, 0, lambda: Ask4HelpHelper(loaded["policy"], config),
                         lambda s: make_expert("shortest-path", None, s, task_obj.name),
                         f"ask4help (reward configuration {config}, --target-success {DEMO_TARGET}) on {task_obj.name}/val")
    return out / "index.html"


@app.command("replay")
def replay(
    task: str = typer.Option("objectnav", help=TASK_HELP + "."),
    split: str = typer.Option("val", help="Split."),
    helper: str = typer.Option("ask4help", help="Who acts: ask4help, none, expert, nh, mc, mn."),
    agent: Path = typer.Option(None, parser=path_arg, help=AGENT_HELP + " [default: the task's shipped one]."),
    policy: Path = typer.Option(None, parser=path_arg, help="Ask4Help policy checkpoint [default: the shipped one]."),
    success_predictor: Path = typer.Option(None, parser=path_arg, help="The success predictor the policy reads."),
    reward_config: int = typer.Option(None, min=0, help="Ask4Help reward configuration i."),
    max_help: float = typer.Option(None, min=0.0, max=1.0, help="Ask4Help: the calibrated configuration for F."),
    p: float = typer.Option(None, min=0.0, max=1.0, help="Naive Helper: probability of expert help per step."),
    eps: float = typer.Option(None, min=0.0, max=1.0, help="Model Confusion: top-2 probability margin."),
    m: int = typer.Option(None, min=0, max=100_000, help="M x N heuristic: agent steps."),
    n: int = typer.Option(None, min=1, max=100_000, help="M x N heuristic: expert steps."),
    expert: str = typer.Option("shortest-path", help="Expert: shortest-path or corrupted."),
    expert_eps: float = typer.Option(None, min=0.0, max=1.0, help="Corrupted expert: probability of a random action."),
    episodes: int = typer.Option(5, min=1, max=1000, help="Episodes (spread over the split's scenes)."),
    seed: int = typer.Option(0, min=0, max=MAX_SEED, help="Episode k is played with seed SEED + k."),
    out: Path = typer.Option(..., parser=path_arg, help="Output directory (GIFs, index.html, replays.json)."),
) -> None:
    """Write one GIF per episode (egocentric view and map, the expert's steps framed red) and an index.html."""
    from ask4help.cli.evaluate import HELPERS, make_expert, make_helper
    from ask4help.cli.human import load_ask4help, study_episodes
    from ask4help.help.train import HelpSetup
    from ask4help.outputs import check_output_dir

    if helper not in HELPERS:
        raise UnknownChoiceError("helper", helper, HELPERS)
    task_obj = get_task(task)
    chosen, _ = study_episodes(task_obj, split, episodes, seed)
    make_helper(helper, p, eps, m, n, None, 0) if helper != "ask4help" else None  # flags checked before the work
    make_expert(expert, expert_eps, seed, task_obj.name)
    if helper != "ask4help" and (reward_config is not None or max_help is not None):
        raise Ask4HelpError("--reward-config and --max-help are for --helper ask4help")
    check_output_dir(out)
    if helper == "ask4help":
        loaded = load_ask4help(task_obj, agent, policy, success_predictor, reward_config, max_help)
        frozen, agent_path, net, setup = loaded["agent"], loaded["agent_path"], loaded["policy"], loaded["setup"]
        predictor, config = loaded["predictor"], loaded["reward_config"]
    else:
        frozen, agent_path = load_agent_or_default(task_obj, agent, allow_random=helper == "expert")
        net, setup, predictor, config = None, HelpSetup(task=task_obj.name), None, 0
    rows = write_helper_replays(out, task_obj, split, helper, frozen, agent_path, net, setup, predictor, config, chosen,
                                seed, lambda: make_helper(helper, p, eps, m, n, net, config),
                                lambda s: make_expert(expert, expert_eps, s, task_obj.name),
                                f"{helper} on {task_obj.name}/{split}")
    ok = sum(r["success"] for r in rows)
    typer.echo(f"wrote {len(rows)} replays ({ok:.0f} successes) and {out}/index.html")


__all__ = ["demo_replays", "replay", "write_helper_replays"]
