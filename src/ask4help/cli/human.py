"""``ask4help human serve`` and ``ask4help human report``: a person as the expert."""

from __future__ import annotations

import math
from pathlib import Path

import typer

from ask4help.cli.app import app
from ask4help.cli.common import (
    agent_option,
    alarm_level_option,
    confidence_option,
    episodes_option,
    fraction_option,
    max_help_option,
    max_help_rule_of,
    max_help_rule_option,
    path_option,
    policy_option,
    resolve_task,
    reward_config_option,
    seed_option,
    split_option,
    success_predictor_option,
    target_success_option,
    task_option,
)
from ask4help.cli.output import emit_json, json_command, json_option, json_out_option
from ask4help.errors import Ask4HelpError

human_app = typer.Typer(
    help="A person as the expert: a local web page for trials, and their report.",
    no_args_is_help=True,
    rich_markup_mode=None,
)
app.add_typer(human_app, name="human")


@human_app.command("serve")
def serve(
    task: str = task_option(),
    split: str = split_option("Split the episodes come from."),
    agent: Path = agent_option(),
    policy: Path = policy_option(),
    success_predictor: Path = success_predictor_option(),
    reward_config: int = reward_config_option(
        "Reward configuration i of the policy. With none of --reward-config, --max-help and --target-success: "
        "--target-success 0.9."
    ),
    max_help: float = max_help_option("Pick"),
    max_help_rule: str = max_help_rule_option(),
    target_success: float = target_success_option("Pick", " [default: 0.9 when no rule is given]."),
    confidence: float = confidence_option(),
    db: Path = path_option(
        "The SQLite file the trials are recorded in (created; an existing one is continued).", Path("trials.sqlite")
    ),
    host: str = typer.Option(
        "127.0.0.1",
        help="Address to listen on (localhost only by default; any other "
        "address needs each participant's token, by their own link).",
    ),
    port: int = typer.Option(8000, min=1, max=65535, help="Port."),
    episodes: int = episodes_option(
        "Episodes per participant (spread over the split's scenes), the same list for everyone.", 12, max=10_000
    ),
    seed: int = seed_option("Episode k is played with help-loop seed SEED + k."),
    step_delay: float = typer.Option(
        0.3, min=0.0, max=10.0, help="Seconds between the agent's own steps on the page."
    ),
    max_connections: int = typer.Option(32, min=1, max=1000, help="Pages open at once, at most."),
    participants: Path = path_option(
        "Participants file: one 'NAME TOKEN' a line (# comments); each plays by their own link "
        "http://HOST:PORT/#token=TOKEN. Needs tokens on loopback too."
    ),
    new_participants: int = typer.Option(
        None,
        min=1,
        max=1000,
        help="Make N participants p1..pN with fresh tokens "
        "and print their links [default: 8 beyond loopback without --participants].",
    ),
) -> None:
    """Serve the page where a person answers the policy's help requests (one session per participant)."""
    from ask4help.human.access import study_access
    from ask4help.human.serving import banner, base_url, deployment_rule
    from ask4help.outputs import check_output_file

    check_output_file(db, "--db")
    if not host.strip():
        raise Ask4HelpError("--host is empty; expected an address such as 127.0.0.1")
    access = study_access(host, participants, new_participants)
    rule = deployment_rule(
        reward_config, max_help, target_success, confidence, max_help_rule_of(max_help_rule, max_help)
    )
    rule.check()
    try:
        import starlette  # noqa: F401
        import uvicorn
    except ImportError:
        raise Ask4HelpError(
            "ask4help human serve needs the web stack: pip install 'ask4help[human]' "
            "(make test / make demo install it from requirements-lock.txt)"
        ) from None
    from ask4help.help.loading import ModelFiles
    from ask4help.human.study import build_study

    files = ModelFiles(agent, policy, success_predictor)
    study = build_study(resolve_task(task), split, files, rule, episodes, seed, step_delay)

    from ask4help.human.app import create_app
    from ask4help.human.db import TrialDB

    trials = TrialDB(db)
    for line in banner(
        base_url(host, port),
        host,
        rule,
        study.reward_config,
        f"{len(study.episodes)} {study.task.name}/{split}",
        str(db),
        access,
        study.deployment,
    ):
        typer.echo(line)
    try:
        uvicorn.run(
            create_app(study, trials, max_connections, access),
            host=host,
            port=port,
            log_level="warning",
            ws_max_size=65536,
            lifespan="on",
            access_log=False,
        )
    finally:
        trials.close()


@human_app.command("report")
@json_command
def report(
    db: Path = path_option("The trials SQLite file of ask4help human serve.", ...),
    target_success: float = fraction_option(
        "The drift check: the success the study was served for (human serve's banner names its rule) "
        "[default: each configuration's calibrated lower bound, at least the S it was picked for]."
    ),
    confidence: float = confidence_option(),
    alarm_level: float = alarm_level_option("drift check", "it reports a rejection"),
    as_json: bool = json_option(),
    json_out: Path = json_out_option(),
) -> None:
    """The human row: EP, SR, SPL, EL per participant and overall, the algorithmic expert on the same
    episodes, the median response time per help request, and the drift check of the trials against
    the deployed configuration's calibration (anytime-valid confidence sequences of success and help)."""
    from ask4help.human.db import TrialDB
    from ask4help.human.report import human_report, render_table

    trials = TrialDB(db, create=False)
    try:
        result = human_report(trials, target_success, confidence, alarm_level)
    finally:
        trials.close()
    if as_json or json_out is not None:

        def clean(x):
            if isinstance(x, float) and math.isnan(x):
                return None
            if isinstance(x, dict):
                return {k: clean(v) for k, v in x.items()}
            if isinstance(x, list):
                return [clean(v) for v in x]
            return x

        emit_json(clean(result), as_json, json_out)
        if as_json:
            return
    typer.echo(render_table(result))


__all__ = ["human_app"]
