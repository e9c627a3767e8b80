"""What several commands share: their common flags and help texts, path arguments, and resolving the
task (once, at the edge). The training commands' run directories are in :mod:`ask4help.cli.run_dirs`."""

from __future__ import annotations

from pathlib import Path

from ask4help.tasks import Task, builtin_task_names, check_task, get_task, task_names

MAX_SEED = 2**31 - 1  # every seed flag: numpy, torch and gymnasium all accept 0..2**31 - 1
TASK_HELP = f"Task: {', '.join(task_names())}, or module:attribute (an ask4help.Task, or a function returning one)"
AGENT_HELP = (
    "Frozen agent: a checkpoint of the task's built-in agent, or module:attribute (a FrozenAgent, or a "
    "function returning one)"
)
POLICY_AGENT_DEFAULT = " [default: the agent the --policy checkpoint records, else the task's shipped one]."
ENGINE_HELP = (
    "The help loop: batched (the task's batched engine), reference (its envs one by one) or auto "
    "(batched where the task has one, the expert is its own and the episodes are the split's fixed "
    "ones); the numbers are the same on either, batched is faster. cached: batched with the agent's "
    "encoder features looked up per observation (objectnav, objectnav3d), for tasks whose encoder is "
    "the cost: the same numbers but where float rounding flips a rare sample."
)


_CHECKED: set[str] = set()


def fraction_option(help: str):
    """An optional option in [0, 1] (``--max-help F``, ``--target-success S``) with its ``help``."""
    import typer

    return typer.Option(None, min=0.0, max=1.0, help=help)


def alarm_level_option(help: str):
    """The drift alarm's level A (``evaluate``, ``human report``) with its ``help``."""
    import typer

    from ask4help.evaluation.drift import ALARM_LEVEL

    return typer.Option(ALARM_LEVEL, min=0.001, max=0.5, help=help)


def confidence_option():
    """The ``--confidence`` option of the commands that deploy by target."""
    import typer

    return typer.Option(
        None,
        min=0.5,
        max=0.999,
        help="Confidence of the bound for --target-success and --max-help (its upper bound) [default: 0.9].",
    )


def max_help_rule_option():
    """The ``--max-help-rule`` option of the commands that offer ``--max-help``."""
    import typer

    return typer.Option(
        None,
        help="How --max-help F picks: bound (the most calibrated help whose upper confidence bound, at "
        "--confidence, is <= F: a cap if deployment episodes are like the calibration's) or estimate (the "
        "calibration's point estimate <= F, which deployment may exceed) [default: bound].",
    )


def max_help_rule_of(rule: str | None, max_help: float | None) -> str:
    """The ``--max-help-rule`` given (refused without ``--max-help``), or ``bound``."""
    from ask4help.errors import Ask4HelpError
    from ask4help.evaluation.selection import resolve_max_help_rule

    if rule is None:
        return "bound"
    if max_help is None:
        raise Ask4HelpError("--max-help-rule goes with --max-help")
    resolve_max_help_rule(rule, None)  # an unknown rule fails before any work
    return rule


def resolve_task(ref: str | Task) -> Task:
    """The task a command runs, resolved once at the edge: a registered name or ``module:attribute``.
    A task that is not built in (a user's) is run once per process through
    :func:`ask4help.tasks.check_task` first, so a broken contract is one line before any work starts
    (the built-in tasks are checked by the test suite)."""
    task = get_task(ref)
    if task.name not in _CHECKED:
        if task.name not in builtin_task_names():
            check_task(task)
        _CHECKED.add(task.name)
    return task


def path_arg(value) -> Path:
    """The parser of every path flag: ``''`` is refused (click would turn it into ``.``, the
    current directory, and a run or a sweep would silently write there)."""
    import typer

    if isinstance(value, Path):
        return value
    if not str(value).strip():
        raise typer.BadParameter("is empty; expected a path")
    return Path(value)
