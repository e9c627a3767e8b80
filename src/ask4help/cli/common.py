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
POLICY_HELP = "Ask4Help policy checkpoint [default: the shipped one]."
SUCCESS_PREDICTOR_HELP = "The success predictor the policy reads (if it was trained with one)."


_CHECKED: set[str] = set()


# The flags several commands declare, one factory each: a command passes what is its own (the
# default, the help text or the part of it that differs, a bound), so that a flag that means the same
# thing in several commands is declared once, here.


def _option(default, *decls: str, **kw):
    import typer

    return typer.Option(default, *decls, **kw)


def path_option(help: str, default: Path | None = None):
    """A path flag, parsed by :func:`path_arg`; ``default=...``: required."""
    return _option(default, parser=path_arg, help=help)


def task_option(suffix: str = ".", default: str | None = "objectnav", prefix: str = ""):
    """``--task``: :data:`TASK_HELP` between the command's ``prefix`` and ``suffix`` (its default, where it
    says one)."""
    return _option(default, help=prefix + TASK_HELP + suffix)


def agent_option(suffix: str = POLICY_AGENT_DEFAULT):
    """``--agent``: the frozen agent (:data:`AGENT_HELP`), then what the command defaults to."""
    return path_option(AGENT_HELP + suffix)


def policy_option(help: str = POLICY_HELP, default: Path | None = None):
    """``--policy``: the Ask4Help policy checkpoint."""
    return path_option(help, default)


def success_predictor_option(help: str = SUCCESS_PREDICTOR_HELP):
    """``--success-predictor``: the frozen success predictor a policy reads."""
    return path_option(help)


def seed_option(help: str = "Seed.", default: int | None = 0):
    """``--seed``: in 0..:data:`MAX_SEED`; ``default=None``: the command's config's, which ``help`` shows."""
    return _option(default, min=0, max=MAX_SEED, help=help)


def config_seed_option(seed: int):
    """``--seed`` whose default is the command's config's (None: not given), ``seed``."""
    return seed_option(f"Seed [default: {seed}].", None)


def envs_option(help: str, default: int | None = None):
    """``--envs``: envs run side by side (1..4096)."""
    return _option(default, min=1, max=4096, help=help)


def workers_option(help: str, default: int | None = 1):
    """``--workers``: processes working in parallel (1..256)."""
    return _option(default, min=1, max=256, help=help)


def executor_option():
    """``--executor``: where a command's jobs run (``local`` or ``ray``)."""
    return _option(
        "local",
        help="Where the jobs run: local (this machine, in --workers processes) or ray (Ray tasks on a "
        "Ray cluster, see --ray-address; needs pip install 'ask4help[ray]'). The same file either way.",
    )


EXECUTORS = ("local", "ray")


def check_executor(executor: str, ray_address: str | None, workers: int) -> None:
    """Refuse (one line) an unknown executor, --ray-address without Ray, --workers with Ray, and
    --executor ray where Ray is not installed: before any work."""
    from ask4help.errors import Ask4HelpError, UnknownChoiceError

    if executor not in EXECUTORS:
        raise UnknownChoiceError("--executor", executor, EXECUTORS)
    if executor != "ray":
        if ray_address is not None:
            raise Ask4HelpError("--ray-address goes with --executor ray")
        return
    if workers != 1:
        raise Ask4HelpError("--workers is for --executor local; with --executor ray the cluster's CPUs run the jobs")
    from ask4help.evaluation.ray_executor import import_ray

    import_ray()


def ray_address_option():
    """``--ray-address``: the Ray cluster of ``--executor ray``."""
    return _option(
        None,
        help="With --executor ray: auto (the running Ray cluster), HOST:PORT, or none given (start a "
        "local Ray instance).",
    )


def jobs_resume_option(where: str, writes: str):
    """``--resume``: reuse the jobs' results an interrupted run kept in ``where``."""
    return _option(
        False,
        "--resume/--no-resume",
        help=f"Continue an interrupted run: reuse the jobs' results kept in {where} and measure only the jobs "
        f"missing (the same {writes} an uninterrupted run writes).",
    )


def episodes_option(help: str, default: int | None = None, min: int = 1, max: int | None = None):
    """A number of episodes (``--episodes``, ``--calibration-episodes``, ...): at least ``min``."""
    return _option(default, min=min, max=max, help=help)


def split_option(help: str, default: str | None = "val"):
    """``--split``: where the episodes come from."""
    return _option(default, help=help)


def engine_option(help: str = ENGINE_HELP, default: str | None = "auto"):
    """``--engine``: the help loop a command runs (:data:`ENGINE_HELP` for the evaluating commands)."""
    return _option(default, help=help)


def progress_option(suffix: str = "."):
    """``--progress/--no-progress``: "Show a progress bar", then the command's ``suffix``."""
    return _option(True, help="Show a progress bar" + suffix)


def thresholds_option(help: str, default: bool | None = False):
    """``--thresholds/--no-thresholds``: the operating points at the ask thresholds too."""
    return _option(default, "--thresholds/--no-thresholds", help=help)


def oracle_option(help: str, default: bool | None = False):
    """``--oracle/--no-oracle``: trace the hindsight takeover oracle too."""
    return _option(default, "--oracle/--no-oracle", help=help)


def reward_config_option(help: str):
    """``--reward-config I``: the policy's reward configuration i (>= 0)."""
    return _option(None, min=0, help=help)


def repeats_option(help: str, default: int = 1):
    """``--repeats``: runs of the same episodes with other seeds (1..1000)."""
    return _option(default, min=1, max=1000, help=help)


def agent_noise_option(help: str):
    """``--agent-noise``: how the agent's actions are drawn (episode or batch)."""
    return _option("episode", help=help)


def pick_thresholds_option(help: str):
    """``--pick-thresholds/--no-pick-thresholds``: a deployment by target may pick thresholded points."""
    return _option(False, "--pick-thresholds/--no-pick-thresholds", help=help)


def selection_option(help: str):
    """``--selection``: how a deployment by target picks (bound, held-out or auto)."""
    return _option("auto", help=help)


# who acts (evaluate, replay): the helper and the parameters of the baselines and of the expert


def helper_option(default: str):
    """``--helper``: who acts."""
    from ask4help.evaluation.helpers import HELPERS

    return _option(default, help=f"Who acts: {', '.join(HELPERS)}.")


def p_option():
    """``--p``: Naive Helper's probability."""
    return _option(None, min=0.0, max=1.0, help="Naive Helper: probability of expert help per step.")


def eps_option():
    """``--eps``: Model Confusion's margin."""
    return _option(None, min=0.0, max=1.0, help="Model Confusion: top-2 probability margin.")


def m_option():
    """``--m``: the M x N heuristic's agent steps."""
    return _option(None, min=0, max=100_000, help="M x N heuristic: agent steps.")


def n_option():
    """``--n``: the M x N heuristic's expert steps."""
    return _option(None, min=1, max=100_000, help="M x N heuristic: expert steps (then the episode ends).")


def expert_option():
    """``--expert``: the task's own expert or the corrupted one."""
    return _option(
        "shortest-path",
        help="Expert: shortest-path (the task's own expert) or corrupted "
        "(CE-eps: a random action with probability --expert-eps).",
    )


def expert_eps_option():
    """``--expert-eps``: the corrupted expert's probability of a random action."""
    return _option(None, min=0.0, max=1.0, help="Corrupted expert: probability of a random non-End action.")


def fraction_option(help: str):
    """An optional option in [0, 1] (``--max-help F``, ``--target-success S``) with its ``help``."""
    return _option(None, min=0.0, max=1.0, help=help)


def max_help_option(lead: str = "Ask4Help: pick"):
    """``--max-help F`` of a deployment by target (evaluate, replay, human serve)."""
    return fraction_option(
        f"{lead} the configuration with the most calibrated help whose expert proportion has an upper confidence "
        f"bound (at --confidence) <= F (--max-help-rule estimate: whose calibrated proportion itself is <= F)."
    )


def target_success_option(lead: str = "Ask4Help: pick", suffix: str = "."):
    """``--target-success S`` of a deployment by target (evaluate, replay, human serve)."""
    return fraction_option(
        f"{lead} the configuration with the least calibrated help whose calibration success has a lower "
        f"confidence bound (exact binomial) of at least S{suffix}"
    )


def alarm_level_option(what: str, outcome: str):
    """The drift alarm's level A (``evaluate``, ``human report``): ``what`` watches, and the ``outcome`` of a
    rejection."""
    from ask4help.evaluation.drift import ALARM_LEVEL

    return _option(
        ALARM_LEVEL,
        min=0.001,
        max=0.5,
        help=f"Level A of the {what}'s anytime-valid confidence sequences of success and help: where the "
        f"calibration's promises hold, {outcome} with probability at most A.",
    )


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


def with_flags(config, **fields):
    """``config`` (a dataclass) with the ``fields`` whose flags were given (not None)."""
    import dataclasses

    return dataclasses.replace(config, **{k: v for k, v in fields.items() if v is not None})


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
