"""Train an Ask4Help policy with (DD-)PPO on a task's ``train-ask`` scenes, for a frozen agent.

The frozen agent and the expert live inside the help loop (:class:`HelpVectorEnv`, over the task's
envs through :class:`PerEnvEngine`, the ``reference`` engine, or over the task's batched engine,
``batched``); the trainer only ever sees the Ask4Help policy's parameters, so the agent cannot
change (its checksum is stored in the checkpoint and checked by the tests). Both engines give the
trainer the same observations, rewards and episode metrics (``tests/test_batched_help_loop.py``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

from ask4help.agents.base import weights_checksum
from ask4help.config import ENGINES, HelpSetup, to_dict
from ask4help.errors import Ask4HelpError, UnknownChoiceError
from ask4help.help.corrupted_engine import CorruptedEngine, corrupts_engine_expert
from ask4help.help.loop import HelpVectorEnv
from ask4help.help.noise import episode_identity
from ask4help.help.per_env_engine import PerEnvEngine
from ask4help.help.policy import Ask4HelpPolicy
from ask4help.help.problem import HelpProblem
from ask4help.help.terms import LoopOptions
from ask4help.rl.deals import Deal, RowsDealt, as_deal
from ask4help.rl.ppo import PPOConfig, PPOTrainer
from ask4help.rl.torch_helpers import seed_everything
from ask4help.shipped import record_path

POLICY_KIND = "ask4help-policy"
TRAIN_SPLIT = "train-ask"


@dataclass(frozen=True)
class TrainedFrom:
    """What a policy checkpoint records of where its inputs came from: the agent's and the success
    predictor's files, the initial weights (``init_from``), the command line, and how the task was
    given (``task_ref``: ``module:attribute`` for a user's task; default: the task's name)."""

    agent: str = ""
    success_predictor: str = ""
    init_from: str | Path | None = None
    command: str = ""
    task_ref: str | None = None


def make_help_env(
    problem: HelpProblem,
    split: str,
    num_envs: int,
    episodes: Sequence | None = None,
    fixed_reward_config: int | None = None,
    engine: str = "reference",
    feature_cache: bool = False,
    episode_ids: Sequence[str] | None = None,
    shared: bool = False,
) -> HelpVectorEnv:
    """``num_envs`` envs of ``problem``'s task in the help loop; with ``episodes`` (the split's fixed
    episodes, or drawn seeds: :meth:`Task.episodes`), env i runs episodes i::num_envs in order.
    ``engine``: ``reference`` (the task's envs, one by one, through :class:`PerEnvEngine`, with the
    problem's expert) or ``batched`` (the task's batched engine, with the agent on the problem's
    device; the task's own expert). ``feature_cache`` (batched only): look the agent's encoder
    features up per observation id where the engine names its observations
    (:mod:`ask4help.agents.feature_cache`). ``episode_ids``: what keys each episode's draws under episode
    noise (default: :func:`~ask4help.help.noise.episode_identity` of each, by its place in ``episodes``).
    ``shared``: an env that finishes takes the next of ``episodes`` instead (:meth:`Deal.shared`;
    the same numbers under episode noise, where an episode's draws are its own)."""
    if episodes is None:
        lanes = Lanes(None, None, fixed_reward_config)
        return make_lane_env(problem, split, lanes, engine, feature_cache, num_envs=num_envs)
    identities = (
        list(episode_ids) if episode_ids is not None else [episode_identity(e, k) for k, e in enumerate(episodes)]
    )
    episodes = list(episodes)
    deal = Deal.shared(episodes, range(len(episodes)), num_envs) if shared else Deal.strided(episodes, num_envs)
    return make_lane_env(problem, split, Lanes(deal, identities, fixed_reward_config), engine, feature_cache)


@dataclass(frozen=True)
class Lanes:
    """What the envs of a help loop play: the tickets of ``deal`` (a
    :class:`~ask4help.rl.deals.Deal`, or one episode list per env: :meth:`Deal.rows`; None:
    the envs pick their own episodes) and, per
    ticket, ``ids`` (what keys its draws), ``reward_configs`` (one for every episode, one per ticket,
    or None: drawn per episode), ``step_limits`` (the loop's own step limit: the M x N heuristic) and
    ``noise_seeds`` (the seed of its episode key; None: the loop's reset seed). The envs of one loop
    may so play *lanes* of several operating points, a ticket being one point's episode."""

    deal: Deal | Sequence[Sequence] | None
    ids: Sequence[str] | None
    reward_configs: int | Sequence[int] | None = None
    step_limits: Sequence[int | None] | None = None
    noise_seeds: Sequence[int] | None = None


def make_lane_env(
    problem: HelpProblem,
    split: str,
    lanes: Lanes,
    engine: str = "reference",
    feature_cache: bool = False,
    num_envs: int | None = None,
) -> HelpVectorEnv:
    """The help loop of ``problem`` whose envs play ``lanes`` (``num_envs`` of them where the lanes
    name no deal); ``engine`` and ``feature_cache`` as in :func:`make_help_env`. A task's batched
    engine that plays only rows of episodes (``EngineSpec.deals`` False) plays the deal's tickets
    round-robin (:meth:`Deal.as_strided`): each ticket the same episode, with the same numbers."""
    task, setup, expert = problem.task, problem.setup, problem.expert
    deal = None if lanes.deal is None else as_deal(lanes.deal)
    num_envs = deal.num_envs if deal is not None else int(num_envs)
    configs = lanes.reward_configs
    if configs is not None and not isinstance(configs, int):
        configs = tuple(int(c) for c in configs)
    if engine not in ENGINES:
        raise UnknownChoiceError("--engine", engine, ENGINES)
    options = LoopOptions(
        obs_to_tensor=task.obs_to_tensor,
        fixed_reward_config=configs,
        agent_noise=problem.agent_noise,
        split=split,
        episode_ids=None if lanes.ids is None else tuple(lanes.ids),
        step_limits=None if lanes.step_limits is None else tuple(lanes.step_limits),
        noise_seeds=None if lanes.noise_seeds is None else tuple(int(x) for x in lanes.noise_seeds),
    )
    if engine == "batched":
        if expert is not None and not corrupts_engine_expert(task, expert):
            raise Ask4HelpError(
                "the batched engine answers with the task's own expert (or CE-eps over it); another expert "
                "needs the reference engine"
            )
        if deal is None or task.engine.deals:
            batch = task.batched_engine(split, num_envs, deal)
        else:
            rows = deal if deal.one_env_per_group else deal.as_strided()
            batch = RowsDealt(task.batched_engine(split, rows.num_envs, rows.as_rows()), rows)
        if expert is not None:
            batch = CorruptedEngine(batch, expert)
        given = tuple(getattr(batch, "metric_keys", ()))
        if set(given) != set(task.metric_keys):
            raise Ask4HelpError(
                f"task {task.name!r} reports its own episode metrics "
                f"({', '.join(task.metric_keys) or 'none'}) but its batched engine gives "
                f"{', '.join(given) or 'none'}: they must be the same (or use the reference engine)"
            )
        options = replace(options, device=problem.device, feature_cache=feature_cache)
    else:
        batch = PerEnvEngine(
            [task.env(split, i) for i in range(num_envs)],
            expert or task.make_expert(),
            _scene_keyed(deal),
            task.episode_resetter(split),
            task.metric_keys,
        )
    return HelpVectorEnv(batch, problem.agent, setup.rewards, setup.loop, problem.success_predictor, options)


def _scene_keyed(deal: Deal | None) -> Deal | None:
    """A shared deal for per-env envs, each env preferring tickets of the scene it is in (where every
    episode names its ``scene_id``): a per-env env loads a new scene at a cost (a 3D house: about
    125 ms), a batched engine holds every scene's tables at once. The numbers do not change (the
    deal is shared only under episode noise)."""
    if deal is None or deal.one_env_per_group or deal.ticket_keys is not None:
        return deal
    scenes = [getattr(deal.episodes[k], "scene_id", None) for k in deal.ticket_episode]
    return deal if None in scenes else deal.keyed(scenes)


def help_policy_trainer(
    problem: HelpProblem,
    ppo: PPOConfig,
    out_dir: Path | None,
    files: TrainedFrom = TrainedFrom(),
    trainer_factory=PPOTrainer,
    run=None,
    engine: str = "reference",
    feature_cache: bool = False,
    **trainer_kwargs,
) -> PPOTrainer:
    """A PPO trainer for a fresh Ask4Help policy of ``problem``, or (``files.init_from``) one whose
    initial weights are another Ask4Help checkpoint's (fine-tuning: same inputs and sizes, a new
    optimizer; the reward setup may differ, e.g. other fail costs for the same number of
    configurations). ``files`` says where the agent and predictor came from (recorded in the
    checkpoint); ``engine``: the help loop it collects with (:data:`ENGINES`); the problem's
    ``device`` is where the batched loop runs the frozen agent (the trainer's ``device`` is where
    the policy runs); ``feature_cache``: see :func:`make_help_env`."""
    setup, agent, success_predictor = problem.setup, problem.agent, problem.success_predictor
    init_from = files.init_from
    seed_everything(ppo.seed)
    probe = make_help_env(problem, TRAIN_SPLIT, 1)
    policy = Ask4HelpPolicy(probe.single_observation_space, setup.policy)
    if init_from is not None:
        from ask4help.shipped import resolve_recorded

        _load_initial_weights(policy, resolve_recorded(str(init_from)), setup.task)  # as recorded: shipped:NAME
    meta = {
        "kind": POLICY_KIND,
        "task": setup.task,
        "model_config": {"help_setup": to_dict(setup)},
        "command": files.command,
        "extra": {
            "agent": files.agent,
            "agent_checksum": weights_checksum(agent),
            "success_predictor": files.success_predictor,
            "success_predictor_checksum": None if success_predictor is None else weights_checksum(success_predictor),
            "train_split": TRAIN_SPLIT,
            "init_from": record_path(init_from),
            "task_ref": files.task_ref or setup.task,  # how the task was given (module:attribute for a user's)
            "run": _run_record(run),  # the whole run (ask4help.runs.HelpRun), to resume it from any checkpoint
        },
    }
    return trainer_factory(
        policy,
        lambda seed: make_help_env(problem, TRAIN_SPLIT, ppo.num_envs, engine=engine, feature_cache=feature_cache),
        ppo,
        out_dir=out_dir,
        run_metadata=meta,
        **trainer_kwargs,
    )


def _run_record(run) -> dict | None:
    if run is None:
        return None
    from ask4help.runs import run_to_dict

    return run_to_dict(run)


def _load_initial_weights(policy: Ask4HelpPolicy, path: str | Path, task: str) -> None:
    from ask4help.checkpoint import load_checkpoint
    from ask4help.errors import CheckpointError

    state, _ = load_checkpoint(path, expect_kind=POLICY_KIND, expect_task=task)
    try:
        policy.load_state_dict(state)
    except RuntimeError as e:
        raise CheckpointError(
            f"--init-from {path}: its weights do not fit this policy's inputs and sizes "
            f"({' '.join(str(e).split())[:160]})"
        ) from None


def setup_from_meta(meta: dict, where: str = "checkpoint") -> HelpSetup:
    """Rebuild the :class:`HelpSetup` stored in an Ask4Help checkpoint's (or run's) metadata, every
    field validated (one-line :class:`CheckpointError` naming the field otherwise; metadata an older
    ask4help wrote is refused when it is read, :func:`ask4help.checkpoint.read_checkpoint_meta`)."""
    from ask4help.errors import CheckpointError
    from ask4help.validation import parse

    raw = (meta.get("model_config") or {}).get("help_setup") if isinstance(meta.get("model_config"), dict) else None
    if not isinstance(raw, dict):
        raise CheckpointError(f"{where}: model_config.help_setup is missing or not an object")
    setup = parse(HelpSetup, raw, where, CheckpointError, "model_config.help_setup")
    if meta.get("task") is not None and setup.task != meta["task"]:
        raise CheckpointError(
            f"{where}: model_config.help_setup.task {setup.task!r} differs from the checkpoint's task {meta['task']!r}"
        )
    return setup


__all__ = [
    "ENGINES",
    "POLICY_KIND",
    "HelpProblem",
    "HelpSetup",
    "Lanes",
    "TrainedFrom",
    "help_policy_trainer",
    "make_help_env",
    "make_lane_env",
    "setup_from_meta",
]
