"""``ask4help improve``: rounds of deploy -> record -> fine-tune the agent -> re-fit the asker ->
re-calibrate -> measure (the phases: :mod:`ask4help.improve.phases`).

The run directory::

    improve.json                 the run: its config, the task, round 0's agent and policy, the command
    data/round_RR.parquet        round RR's deployment data (recorded with round RR-1's agent and asker)
    round_RR/                    agent.safetensors, policy.safetensors (+ .calibration.json), measure.json,
                                 finetune.json, asker/ (the re-fit's PPO run) and round.json: written last,
                                 it marks the round finished, with the sha256 of each of its files
    rounds.json, report.md, help_over_rounds.png    the report (:mod:`ask4help.improve.report`) of the
                                 finished rounds, written again after each

``--resume DIR`` checks every finished round's files against their sha256 (a changed file is refused
in one line), then continues at the first phase whose file is missing: each phase is seeded, so the
files are the ones an uninterrupted run writes. ``--rounds`` may grow on resume; every other setting
is the run's.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass
from pathlib import Path

from ask4help.agents.base import weights_checksum
from ask4help.config import ImproveConfig, from_dict, to_dict
from ask4help.errors import Ask4HelpError
from ask4help.evaluation.operating_points import point_label
from ask4help.help.problem import HelpProblem
from ask4help.improve import phases
from ask4help.improve.dataset import Provenance
from ask4help.improve.phases import RoundFiles, sha256_file, write_json

RUN_FILE = "improve.json"
RUN_KIND = "improve-run"


@dataclass(frozen=True)
class RoundZero:
    """Where round 0 starts: the task as given, the agent and policy as given (as recorded: a path,
    ``shipped:NAME``, ``module:attribute``; "" for the task's shipped one, or, for the policy of a task
    that ships none, one trained by round 0), and where round 1's data comes from: a deployment, or
    (``from_trials``) the trials of a human study (:mod:`ask4help.improve.trials`)."""

    task: str
    agent: str = ""
    policy: str = ""
    from_trials: str = ""  # round 1's data from these human trials (a study's SQLite file) instead of a deployment
    success_predictor: str = ""  # the predictor round 0's policy reads (re-fitted each round after)


@dataclass(frozen=True)
class Hooks:
    """How a run runs (none of it changes a number): ``phase(round, name)`` is called before each
    phase, ``progress`` shows the PPO re-fit's own bar, ``workers`` processes calibrate and measure."""

    phase: object = None
    progress: bool = False
    workers: int = 1  # processes of the calibration and the measurements (the same numbers as 1)

    def executor(self):
        from ask4help.evaluation.executor import make_executor

        return make_executor(self.workers)


def _run_record(cfg: ImproveConfig, zero: RoundZero, command: str) -> dict:
    return {"kind": RUN_KIND, "config": to_dict(cfg), "round_zero": to_dict(zero), "command": command}


def load_run(out: Path) -> tuple[ImproveConfig, RoundZero]:
    """The config and round-0 inputs ``improve.json`` records (one-line error otherwise)."""
    path = out / RUN_FILE
    try:
        saved = json.loads(path.read_text())
    except FileNotFoundError:
        raise Ask4HelpError(f"--resume {out}: no {RUN_FILE} there (not an ask4help improve run)") from None
    except (OSError, ValueError) as e:
        raise Ask4HelpError(f"--resume {out}: {RUN_FILE} is not readable JSON ({e})") from None
    if not isinstance(saved, dict) or saved.get("kind") != RUN_KIND:
        raise Ask4HelpError(f"--resume {out}: {RUN_FILE} is not an ask4help improve run")
    cfg = from_dict(ImproveConfig, saved.get("config"), str(path), field="config")
    zero = from_dict(RoundZero, saved.get("round_zero"), str(path), field="round_zero")
    return cfg, zero


def check_finished(out: Path, r: int) -> dict | None:
    """Round ``r``'s record when it finished (its files checked against their sha256), else None."""
    files = RoundFiles(out, r)
    if not files.done.exists():
        return None
    record = json.loads(files.done.read_text())
    for name, digest in record["sha256"].items():
        path = out / name
        if not path.exists() or sha256_file(path) != digest:
            raise Ask4HelpError(
                f"--resume {out}: round {r}'s {name} is {'missing' if not path.exists() else 'changed'} since the "
                "round finished (sha256 recorded in round.json); restore it, or start a new run in another --out"
            )
    return record


# --------------------------------------------------------------------------- loading a round's models
def _load_round(task, out: Path, r: int):
    """``(problem, policy, calibration)`` of finished phases of round ``r``: its agent, asker and calibration."""
    from ask4help.agents.registry import load_agent
    from ask4help.help.loading import load_help_policy

    files = RoundFiles(out, r)
    env = task.env("val")
    try:
        agent = load_agent(files.agent, task, env)
    finally:
        env.close()
    predictor = _predictor(task, files, agent)
    policy, setup, _ = load_help_policy(files.policy, task, agent, predictor)
    calibration = json.loads(files.calibration.read_text()) if files.calibration.exists() else None
    return HelpProblem(task, setup, agent, success_predictor=predictor), policy, calibration


def _predictor(task, files: RoundFiles, agent):
    """Round's success predictor (checked to read this agent's beliefs), or None where it has none."""
    from ask4help.help.success_predictor import load_success_predictor

    if not files.predictor.exists():
        return None
    return load_success_predictor(files.predictor, task.name, agent.belief_size, agent)


def _pick(problem, policy, files: RoundFiles, cfg: ImproveConfig):
    from ask4help.evaluation.deploy import DeploymentRule, pick_for_target

    rule = DeploymentRule(max_help=cfg.max_help, target_success=cfg.target_success, confidence=cfg.confidence)
    return pick_for_target(problem, policy, files.policy, rule)


def _helper(policy, pick, cfg: ImproveConfig, help_level: float):
    from ask4help.evaluation.helpers import Ask4HelpHelper, NaiveHelper

    if cfg.asker == "nh":
        return NaiveHelper(help_level)
    return Ask4HelpHelper(policy, pick.reward_config, ask_threshold=pick.ask_threshold)


# --------------------------------------------------------------------------- round 0
def _round_zero_models(task, zero: RoundZero, files: RoundFiles, cfg: ImproveConfig, hooks: Hooks):
    """Round 0's agent and policy in its folder: the given (or shipped) ones, or a policy trained now."""
    from ask4help.help.loading import default_policy_path, load_agent_or_default
    from ask4help.shipped import resolve_recorded

    agent, recorded = load_agent_or_default(
        task, Path(zero.agent) if zero.agent else None, policy=_policy0(task, zero)
    )
    ref = _agent_ref(zero)
    if not files.agent.exists():
        phases.save_agent(agent, files.agent, task, {"improve_round": 0, "agent": recorded, "agent_ref": ref})
    if zero.success_predictor and not files.predictor.exists():
        _copy(resolve_recorded(zero.success_predictor), files.predictor)
    if files.policy.exists():
        return
    source = _policy0(task, zero) or default_policy_path(task)
    if source is not None and Path(resolve_recorded(str(source))).exists():
        _copy(resolve_recorded(str(source)), files.policy)
        return
    _phase(hooks, 0, "train")
    problem = HelpProblem(task, _fresh_setup(task), _reload_agent(task, files))
    phases.refit_asker(problem, files.out, cfg, 0, None, hooks.progress)


def _copy(source: Path, path: Path) -> None:
    """``source``'s bytes to ``path``, atomically (a killed copy leaves no file to resume from)."""
    from ask4help.checkpoint import atomic_write_bytes

    atomic_write_bytes(path, Path(source).read_bytes())


def _agent_ref(zero: RoundZero) -> str:
    """Round 0's agent as ``module:attribute`` (a user's agent, saved with its reference), else ""."""
    return zero.agent if zero.agent and ":" in zero.agent and not Path(zero.agent).exists() else ""


def _policy0(task, zero: RoundZero) -> Path | None:
    return Path(zero.policy) if zero.policy else None


def _reload_agent(task, files: RoundFiles):
    from ask4help.agents.registry import load_agent

    env = task.env("val")
    try:
        return load_agent(files.agent, task, env)
    finally:
        env.close()


def _fresh_setup(task):
    """The Ask4Help setup ``ask4help train`` gives a new policy of ``task`` by default."""
    from ask4help.config import HelpLoopConfig, HelpPolicyConfig, HelpSetup
    from ask4help.help.rewards import reward_recipe

    return HelpSetup(
        task=task.name,
        rewards=reward_recipe(None, None, task),
        loop=HelpLoopConfig(progress_obs=True, action_obs=True),
        policy=HelpPolicyConfig(),
    )


def _phase(hooks: Hooks, r: int, name: str) -> None:
    if hooks.phase is not None:
        hooks.phase(r, name)


# --------------------------------------------------------------------------- a round
def _timed(files: RoundFiles, seconds: dict, phase: str, t0: float) -> None:
    """Record that ``phase`` took since ``t0``, on disk at once, so that the round's record has the
    seconds of every phase also where a resumed process finished the round."""
    seconds[phase] = round(time.time() - t0, 1)
    write_json(files.seconds, seconds)


def _deploy_phase(task, out: Path, r: int, cfg: ImproveConfig, seconds: dict, zero: RoundZero, hooks: Hooks) -> dict:
    """Round ``r``'s deployment (with round ``r - 1``'s models), unless its data file exists; round 1's
    data are the human trials where the run takes them from a study."""
    files, prev = RoundFiles(out, r), RoundFiles(out, r - 1)
    problem, policy, calibration = _load_round(task, out, r - 1)
    pick = _pick(problem, policy, prev, cfg)
    if not files.data.exists() and r == 1 and zero.from_trials:
        from ask4help.improve.dataset import episodes_table, write_round
        from ask4help.improve.trials import trial_episodes

        _phase(hooks, r, "deploy")
        agent_checksum = weights_checksum(problem.agent)
        episodes = trial_episodes(task, zero.from_trials, agent_checksum, r)
        split = episodes[0].split
        write_round(files.data, episodes_table(episodes, task.name, Provenance(r, "human", split, agent_checksum)))
    if not files.data.exists():
        _phase(hooks, r, "deploy")
        t0 = time.time()
        measured = json.loads(prev.measure.read_text())
        help_level = measured["val"]["pick"]["expert_proportion"]  # the NH asker's p: the same help
        provenance = Provenance(
            round=r,
            source=cfg.asker,
            split=cfg.deploy_split,
            agent_checksum=weights_checksum(problem.agent),
            policy_checksum=weights_checksum(policy) if cfg.asker == "ask4help" else "",
            calibration_checksum=sha256_file(prev.calibration) if cfg.asker == "ask4help" else "",
        )
        phases.deploy(problem, _helper(policy, pick, cfg, help_level), cfg, r, provenance, files.data)
        _timed(files, seconds, "deploy", t0)
    return {"problem": problem, "policy": policy, "pick": pick, "calibration": calibration}


def _deploy_drift(task, files: RoundFiles, pick) -> dict | None:
    """The drift alarm (:mod:`ask4help.evaluation.drift`) over the round's deployment, in the order the
    episodes were listed, against what the calibration it deployed promised there (None without a
    promise: a calibration without counts)."""
    from ask4help.evaluation.drift import drift_report
    from ask4help.improve.dataset import round_outcomes

    if pick.promise is None:
        return None
    episodes = round_outcomes(files.data, task.name)
    success = [float(s) for s, _, _ in episodes]
    return drift_report(success, [k / max(n, 1) for _, n, k in episodes], pick.promise)


def _round(task, out: Path, r: int, cfg: ImproveConfig, zero: RoundZero, hooks: Hooks) -> dict:
    """Run (or finish) round ``r``; returns its record (what round.json holds)."""
    files = RoundFiles(out, r)
    files.dir.mkdir(parents=True, exist_ok=True)
    seconds: dict = json.loads(files.seconds.read_text()) if files.seconds.exists() else {}
    record: dict = {"round": r}
    if r == 0:
        _round_zero_models(task, zero, files, cfg, hooks)
    else:
        prev = _deploy_phase(task, out, r, cfg, seconds, zero, hooks)
        if not files.agent.exists():
            _phase(hooks, r, "finetune")
            t0 = time.time()
            ref = _agent_ref(zero)
            phases.finetune(prev["problem"], out, cfg, r, ref)
            _timed(files, seconds, "finetune", t0)
        if not files.policy.exists():
            _phase(hooks, r, "refit")
            t0 = time.time()
            agent = _reload_agent(task, files)
            if phases.reads_predictor(prev["problem"].setup) and not files.predictor.exists():
                phases.refit_predictor(agent, task, out, cfg, r)  # the new agent's beliefs mean other things
                _timed(files, seconds, "refit_predictor", t0)
            predictor = _predictor(task, files, agent)
            problem = HelpProblem(task, prev["problem"].setup, agent, success_predictor=predictor)
            init_from = RoundFiles(out, r - 1).policy if cfg.asker_init == "warm" else None
            if cfg.asker_candidates == 1:
                phases.refit_asker(problem, out, cfg, r, init_from, hooks.progress)
            else:

                def refit(k: int, dest: Path) -> None:
                    phases.refit_asker(problem, out, cfg, r, init_from, hooks.progress, candidate=k, dest=dest)

                phases.choose_asker(problem, out, cfg, r, refit, hooks.executor())
            _timed(files, seconds, "refit", t0)
        record["deployed_pick"] = point_label(prev["pick"].reward_config, prev["pick"].ask_threshold)
        if cfg.asker == "ask4help" and not (r == 1 and zero.from_trials):
            record["deploy_drift"] = _deploy_drift(task, files, prev["pick"])
    problem, policy, calibration = _load_round(task, out, r)
    if calibration is None:
        _phase(hooks, r, "calibrate")
        t0 = time.time()
        calibration = phases.calibrate_asker(problem, policy, cfg, files.calibration, hooks.executor())
        _timed(files, seconds, "calibrate", t0)
    if not files.measure.exists():
        _phase(hooks, r, "measure")
        t0 = time.time()
        pick = _pick(problem, policy, files, cfg)
        label = point_label(pick.reward_config, pick.ask_threshold)
        write_json(
            files.measure,
            phases.measure(problem, policy, calibration, label, cfg, hooks.executor()),
        )
        _timed(files, seconds, "measure", t0)
    return _finish(out, r, record, seconds)


def _finish(out: Path, r: int, record: dict, seconds: dict) -> dict:
    files = RoundFiles(out, r)
    names = [files.agent, files.policy, files.calibration, files.measure]
    if files.predictor.exists():
        names.append(files.predictor)
    if r > 0:
        names += [files.data, files.finetune]
    if files.candidates.exists():
        names.append(files.candidates)
        record["asker_candidates"] = json.loads(files.candidates.read_text())
    record["sha256"] = {str(p.relative_to(out)): sha256_file(p) for p in names}
    record["seconds"] = seconds
    write_json(files.done, record)
    return record


def run_improve(
    task, cfg: ImproveConfig, zero: RoundZero, out: Path, resume: bool, command: str = "", hooks: Hooks = Hooks()
) -> list[dict]:
    """Run rounds 0..``cfg.rounds`` in ``out`` (continuing them with ``resume``); the report is
    written again after every round it finishes, so a run stopped between rounds has the report of
    the rounds it finished. Returns rounds.json's list."""
    from ask4help.improve.report import write_report

    check_config(task, cfg)
    check_round_zero_predictor(task, zero)
    if not resume:
        write_json(out / RUN_FILE, _run_record(cfg, zero, command))
    for r in range(cfg.rounds + 1):
        if resume and check_finished(out, r) is not None:
            continue
        _round(task, out, r, cfg, zero, hooks)
        if r < cfg.rounds:
            write_report(out, cfg)
    return write_report(out, cfg)


def check_round_zero_predictor(task, zero: RoundZero) -> None:
    """Refuse (one line, before any work) a round-0 policy that reads a success predictor without
    ``--success-predictor``, and a ``--success-predictor`` for a policy that reads none."""
    from ask4help.checkpoint import read_checkpoint_meta
    from ask4help.help.loading import default_policy_path
    from ask4help.help.train import setup_from_meta
    from ask4help.shipped import resolve_recorded

    source = Path(resolve_recorded(zero.policy)) if zero.policy else default_policy_path(task)
    if source is None or not source.exists():  # round 0 trains a policy: one that reads no predictor
        reads = False
    else:
        reads = phases.reads_predictor(setup_from_meta(read_checkpoint_meta(source), f"policy {source}"))
    if reads and not zero.success_predictor:
        raise Ask4HelpError(
            f"policy {source} reads a success predictor: pass --success-predictor FILE (the one it was trained "
            "with); improve re-fits it for each round's agent"
        )
    if zero.success_predictor and not reads:
        raise Ask4HelpError(f"--success-predictor: round 0's policy ({source or 'trained by round 0'}) reads none")


def check_config(task, cfg: ImproveConfig) -> None:
    """Refuse (one line) a deployment split that is not a training split of ``task``, or a rule that is
    not exactly one of ``--target-success`` and ``--max-help``."""
    if cfg.deploy_split in ("calib", "val", "test"):
        raise Ask4HelpError(
            f"--deploy-split {cfg.deploy_split}: deployment data trains the agent, so it comes from a training "
            "split (train-agent, train-ask or train), never calib, val or test"
        )
    task.check_split(cfg.deploy_split)
    if (cfg.target_success is None) == (cfg.max_help is None):
        raise Ask4HelpError("give one of --target-success and --max-help")


__all__ = [
    "RUN_FILE",
    "Hooks",
    "RoundZero",
    "check_config",
    "check_finished",
    "check_round_zero_predictor",
    "load_run",
    "run_improve",
]
