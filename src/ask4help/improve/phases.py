"""The phases of a round of ``ask4help improve``, each a function of its inputs that writes its files.

A round ``r`` (``r >= 1``) deploys round ``r - 1``'s agent and asker, then builds its own:

1. :func:`deploy`: the episodes of a training split at the operating point the previous calibration
   picks for the target, every step recorded (``data/round_RR.parquet``, :mod:`ask4help.improve.dataset`);
2. :func:`finetune`: the agent fine-tuned on the help it got (``round_RR/agent.safetensors``);
3. :func:`refit_asker`: the asker re-fitted for the new agent's beliefs, warm-started from the previous
   one, by a short PPO run (``round_RR/asker/``, its model copied to ``round_RR/policy.safetensors``);
   with several candidates (:func:`choose_asker`), each re-fitted with its own seed and calibrated
   (``round_RR/candidate_K.*``), the best on calib for the deployment rule is the round's
   (``round_RR/candidates.json``);
4. :func:`calibrate_asker`: re-calibrated on the calib scenes (``round_RR/policy.calibration.json``);
5. :func:`measure`: the agent alone, the calibrated operating points and the hindsight oracle on val
   and test (``round_RR/measure.json``).

Every file is written atomically, so a phase killed midway leaves no file and runs again on resume;
each is seeded, so it writes the same file again.
"""

from __future__ import annotations

import json
import shutil
from dataclasses import dataclass, field, replace
from functools import partial
from pathlib import Path

import numpy as np

from ask4help.agents.base import FrozenAgent, weights_checksum
from ask4help.config import HELP_PPO, CalibrationPlan, ImproveConfig, to_dict
from ask4help.evaluation.jobs import file_sha256 as sha256_file  # the round files' digests
from ask4help.help.problem import HelpProblem
from ask4help.improve.dataset import Provenance, RecordedEpisode, episodes_table, read_round, write_round
from ask4help.outputs import write_text_atomic

PHASES = ("deploy", "finetune", "refit", "calibrate", "measure")


def write_json(path: Path, value) -> None:
    write_text_atomic(path, json.dumps(value, indent=1, sort_keys=True, default=str) + "\n")


_IN_ROUND = {  # attribute -> file name in the round's folder
    "agent": "agent.safetensors",
    "policy": "policy.safetensors",
    "predictor": "success_predictor.safetensors",  # where the policy reads a success predictor
    "calibration": "policy.calibration.json",
    "finetune": "finetune.json",
    "measure": "measure.json",
    "done": "round.json",
    "candidates": "candidates.json",  # with asker_candidates > 1: each re-fit's score, and the one kept
    "seconds": "seconds.json",  # the wall seconds of each phase finished so far (kept over a resume)
}


@dataclass(frozen=True)
class RoundFiles:
    """Where round ``r``'s files live in the run directory ``out``: ``dir`` (``round_RR/``), ``data``
    (``data/round_RR.parquet``) and, in ``dir``, each of :data:`_IN_ROUND`."""

    out: Path
    r: int
    dir: Path = field(init=False)
    data: Path = field(init=False)
    agent: Path = field(init=False)
    policy: Path = field(init=False)
    predictor: Path = field(init=False)
    calibration: Path = field(init=False)
    finetune: Path = field(init=False)
    measure: Path = field(init=False)
    done: Path = field(init=False)
    candidates: Path = field(init=False)
    seconds: Path = field(init=False)

    def __post_init__(self):
        folder = self.out / f"round_{self.r:02d}"
        object.__setattr__(self, "dir", folder)
        object.__setattr__(self, "data", self.out / "data" / f"round_{self.r:02d}.parquet")
        for name, file in _IN_ROUND.items():
            object.__setattr__(self, name, folder / file)


# --------------------------------------------------------------------------- deploy
def deploy_episodes(task, cfg: ImproveConfig, r: int) -> list:
    """Round ``r``'s deployment episodes: the ``r``-th block of ``episodes_per_round`` of the deploy
    split's fixed list (wrapping around), or as many drawn by the round's seed."""
    n = cfg.episodes_per_round
    if task.has_fixed_episodes(cfg.deploy_split):
        pool = task.episodes(cfg.deploy_split)
        start = (r - 1) * n
        return [pool[(start + k) % len(pool)] for k in range(n)]
    return task.episodes(cfg.deploy_split, n, seed=cfg.seed * 1000 + r)


def deploy(problem: HelpProblem, helper, cfg: ImproveConfig, r: int, provenance: Provenance, path: Path) -> list:
    """Round ``r``'s deployment, recorded and written to ``path``; returns its episodes."""
    from ask4help.evaluation.lanes import LanePlan
    from ask4help.improve.record import record_episodes

    episodes = deploy_episodes(problem.task, cfg, r)
    plan = LanePlan(envs=cfg.envs, seed=cfg.seed + r, engine=cfg.engine)
    recorded = record_episodes(problem, helper, episodes, cfg.deploy_split, plan, r, provenance.source)
    write_round(path, episodes_table(recorded, problem.task.name, provenance))
    return recorded


def training_data(out: Path, task: str, r: int, aggregate: bool) -> list[RecordedEpisode]:
    """The episodes round ``r`` fine-tunes on: every round's data so far (aggregate) or its own."""
    rounds = range(1, r + 1) if aggregate else (r,)
    return [e for k in rounds for e in read_round(RoundFiles(out, k).data, task)]


# --------------------------------------------------------------------------- fine-tune
def save_agent(agent: FrozenAgent, path: Path, task, meta_extra: dict) -> None:
    """A fine-tuned agent as an agent checkpoint of ``task`` (``--agent`` loads it): a built-in agent
    with its model config; a user's agent (``meta_extra["agent_ref"]``: its ``module:attribute``) with
    its weights, loaded into what the reference builds."""
    from ask4help.agents.registry import AGENT_KIND
    from ask4help.checkpoint import observation_spec, save_checkpoint

    env = task.env("val")
    try:
        spec = observation_spec(env.observation_space)
    finally:
        env.close()
    meta = {"kind": AGENT_KIND, "task": task.name, "observation_spec": spec, "extra": meta_extra}
    cfg = getattr(agent, "cfg", None)
    if cfg is not None and not meta_extra.get("agent_ref"):
        meta["model_config"] = to_dict(cfg)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_checkpoint(path, agent.state_dict(), meta)


def finetune(problem: HelpProblem, out: Path, cfg: ImproveConfig, r: int, agent_ref: str) -> tuple[FrozenAgent, dict]:
    """Round ``r``'s agent: the previous one fine-tuned on the recorded help; written with its stats."""
    from ask4help.improve.finetune import finetune_agent

    files = RoundFiles(out, r)
    data = training_data(out, problem.task.name, r, cfg.finetune.aggregate)
    agent, stats = finetune_agent(problem.agent, data, cfg.finetune, cfg.seed + r, problem.task.obs_to_tensor)
    extra = {"improve_round": r, "finetuned_from": weights_checksum(problem.agent), "finetune": stats}
    if agent_ref:
        extra["agent_ref"] = agent_ref
    save_agent(agent, files.agent, problem.task, extra)
    write_json(files.finetune, stats)
    return agent, stats


# --------------------------------------------------------------------------- the asker
CANDIDATE_SEED_STRIDE = 1000  # candidate k of round r re-fits at seed cfg.seed + r + 1000 k


def candidate_files(files: RoundFiles, k: int) -> tuple[Path, Path, Path]:
    """``(run directory, policy, calibration)`` of round ``files.r``'s asker candidate ``k``
    (candidate 0's run directory is ``asker/``, as a round with one candidate has)."""
    return (
        files.dir / ("asker" if k == 0 else f"asker_{k}"),
        files.dir / f"candidate_{k}.safetensors",
        files.dir / f"candidate_{k}.calibration.json",
    )


def candidate_seed(cfg: ImproveConfig, r: int, k: int) -> int:
    """The PPO seed of round ``r``'s asker candidate ``k`` (candidate 0: the one-candidate re-fit's)."""
    return cfg.seed + r + CANDIDATE_SEED_STRIDE * k


def _copy_atomic(src: Path, dest: Path) -> None:
    tmp = dest.with_name(f".{dest.name}.tmp")
    shutil.copyfile(src, tmp)
    tmp.replace(dest)


def refit_asker(
    problem: HelpProblem,
    out: Path,
    cfg: ImproveConfig,
    r: int,
    init_from: Path | None,
    progress: bool,
    candidate: int = 0,
    dest: Path | None = None,
):
    """Round ``r``'s asker for ``problem``'s agent (its setup: the previous asker's recipe):
    ``asker_steps`` PPO frames (overlapped where ``asker_overlap``) from ``init_from`` (None: a fresh
    policy, for round 0 of a task that ships none or ``--asker-init fresh``), at the seed of
    ``candidate``, written to ``dest`` (default: the round's ``policy.safetensors``)."""
    from ask4help.help.train import TrainedFrom, help_policy_trainer
    from ask4help.runs import HelpRun

    files = RoundFiles(out, r)
    run_dir, dest = candidate_files(files, candidate)[0], dest or files.policy
    if run_dir.exists():  # a refit killed midway: its partial run is redone from the start (seeded: the same)
        shutil.rmtree(run_dir)
    run_dir.mkdir(parents=True)
    seed = candidate_seed(cfg, r, candidate)
    ppo = replace(HELP_PPO, total_steps=cfg.asker_steps, seed=seed, checkpoint_every=0, overlap=cfg.asker_overlap)
    agent = str(files.agent)
    predictor = problem.success_predictor
    run = HelpRun(
        task=problem.task.name,
        ppo=ppo,
        setup=problem.setup,
        agent=agent,
        agent_checksum=weights_checksum(problem.agent),
        success_predictor="" if predictor is None else str(files.predictor),
        success_predictor_checksum=None if predictor is None else weights_checksum(predictor),
        init_from="" if init_from is None else str(init_from),
        engine=problem.task.default_engine,
        feature_cache=True,
    )
    files_from = TrainedFrom(
        agent=agent,
        success_predictor="" if predictor is None else str(files.predictor),
        init_from=init_from,
        command=f"ask4help improve (round {r})",
    )
    trainer = help_policy_trainer(
        replace(problem, agent_noise="batch"), ppo, run_dir, files_from, run=run, engine=run.engine, feature_cache=True
    )
    try:
        trainer.train(progress=progress)
    finally:
        trainer.close()
    _copy_atomic(run_dir / "model.safetensors", dest)


def _calibrated_summary(calibration: dict, cfg: ImproveConfig) -> dict:
    """A calibration against the deployment rule: its best success, and the help it needs for
    ``--target-success`` (None: never) or its most success within ``--max-help`` (None: no point)."""
    rows = calibration["configs"]
    summary = {"best_success": max(row["success"] for row in rows)}
    if cfg.target_success is not None:
        return {**summary, "target_success": cfg.target_success, "help_for_target": help_at(rows, cfg.target_success)}
    within = [row["success"] for row in rows if row["expert_proportion"] <= cfg.max_help + 1e-12]
    least = min(row["expert_proportion"] for row in rows)
    return {
        **summary,
        "max_help": cfg.max_help,
        "success_within_max_help": max(within) if within else None,
        "least_help": least,
    }


def candidate_score(calibration: dict, cfg: ImproveConfig) -> tuple:
    """How well a calibration serves the deployment rule (lower is better): with ``target_success``,
    the least calibrated help of a point that reaches it (a calibration where none does comes after
    every one where one does, by how far its best success falls short); with ``max_help``, the most
    success of a point within it. It compares the calibration's point estimates, the quantity each
    round's measurement reports; the deployment rule's bound (``evaluation/selection.py``) then picks
    the kept candidate's operating point. Committed multi-candidate runs chose this way, so their
    commands reproduce their choices."""
    s = _calibrated_summary(calibration, cfg)
    if cfg.target_success is not None:
        needed = s["help_for_target"]
        return (1, cfg.target_success - s["best_success"]) if needed is None else (0, needed)
    within = s["success_within_max_help"]
    return (1, s["least_help"]) if within is None else (0, -within)


def choose_asker(problem: HelpProblem, out: Path, cfg: ImproveConfig, r: int, refit, executor=None) -> dict:
    """``cfg.asker_candidates`` re-fits of round ``r``'s asker (``refit(candidate, dest)`` trains one),
    each calibrated on calib; the best for the deployment rule (:func:`candidate_score`; the first on a
    tie) becomes the round's policy and calibration. Finished candidates are kept, so a kill resumes
    with the missing ones. Returns what ``candidates.json`` records."""
    from ask4help.help.loading import load_help_policy

    files = RoundFiles(out, r)
    scores, rows = [], []
    for k in range(cfg.asker_candidates):
        _, policy_path, calibration_path = candidate_files(files, k)
        if not policy_path.exists():
            refit(k, policy_path)
        if calibration_path.exists():
            calibration = json.loads(calibration_path.read_text())
        else:
            policy, _, _ = load_help_policy(policy_path, problem.task, problem.agent, problem.success_predictor)
            calibration = calibrate_asker(problem, policy, cfg, calibration_path, executor)
        scores.append(candidate_score(calibration, cfg))
        rows.append({"candidate": k, "seed": candidate_seed(cfg, r, k), **_calibrated_summary(calibration, cfg)})
    best = min(range(len(scores)), key=lambda k: scores[k])
    record = {"chosen": best, "candidates": rows}
    write_json(files.candidates, record)
    _, policy_path, calibration_path = candidate_files(files, best)
    _copy_atomic(calibration_path, files.calibration)  # the calibration first: the policy marks the phase done
    _copy_atomic(policy_path, files.policy)
    return record


def calibrate_asker(problem: HelpProblem, policy, cfg: ImproveConfig, path: Path, executor=None) -> dict:
    """The asker's calibration on the calib scenes, written beside it (with the weights' checksums);
    ``executor`` spreads its chunks of lanes over processes (the same file)."""
    from ask4help.evaluation.calibration import calibrate

    plan = CalibrationPlan(
        episodes=cfg.calibration_episodes, seed=cfg.seed, envs=cfg.envs, engine=cfg.engine, thresholds=cfg.thresholds
    )
    result = calibrate(problem, policy, plan, executor=executor)
    result.update(policy_checksum=weights_checksum(policy), agent_checksum=weights_checksum(problem.agent))
    write_json(path, result)
    return result


# --------------------------------------------------------------------------- measure
def help_at(rows: list[dict], level: float) -> float | None:
    """The least expert proportion of a row whose success reaches ``level`` (None: none does)."""
    ok = [r["expert_proportion"] for r in rows if r["success"] >= level - 1e-12]
    return min(ok) if ok else None


def _split_episodes(task, split: str, n: int | None) -> list:
    """A measurement's episodes: every one of a fixed list, else ``n`` (300 by default) strided or drawn."""
    from ask4help.evaluation.episodes import strided_episodes

    if n is None and task.has_fixed_episodes(split):
        return task.episodes(split)
    return strided_episodes(task, split, n or 300)


def measure(problem: HelpProblem, policy, calibration: dict, pick_label, cfg: ImproveConfig, executor=None) -> dict:
    """The round's numbers on val and test: the agent alone, every calibrated operating point (the
    help each success level of ``cfg.levels`` needs), the picked point, and the oracle on test;
    ``executor`` spreads the points (in as many chunks as it has workers) and the oracle's episodes
    over processes (the same numbers)."""
    from ask4help.evaluation.evaluate import agent_alone, evaluation_engine
    from ask4help.evaluation.executor import SerialExecutor, warm_engine
    from ask4help.evaluation.lanes import AskPoint, LanePlan
    from ask4help.evaluation.metrics import aggregate
    from ask4help.evaluation.operating_points import parse_point, point_label, row_label

    labels = [row_label(r) for r in calibration["configs"]]
    points = [AskPoint(*parse_point(label)) for label in labels]
    out: dict = {"pick": pick_label}
    for split in [s for s in ("val", "test") if s in problem.task.splits]:
        episodes = _split_episodes(problem.task, split, cfg.measure_episodes)
        engine = evaluation_engine(problem.task, cfg.engine, None, split)
        executor = executor or SerialExecutor()
        warm_engine(problem.task, split, engine, executor)  # before the points' workers fork
        alone = agent_alone(problem, episodes, split, cfg.envs, cfg.seed, engine)
        plan = LanePlan(cfg.envs, cfg.seed, engine)
        k = max(1, int(getattr(executor, "workers", 1)))
        chunks = [points[i::k] for i in range(k) if points[i::k]]
        measured = list(executor.map(partial(_lanes, problem, policy, episodes, split, plan), chunks))
        runs = [measured[i % k][i // k] for i in range(len(points))]  # chunk j holds points j, j + k, ...
        rows = []
        for p, (per_episode, _) in zip(points, runs):
            row = aggregate(per_episode)
            rows.append(
                {
                    "point": point_label(p.reward_config, p.ask_threshold),
                    **{k: row[k] for k in ("success", "expert_proportion")},
                }
            )
        out[split] = {
            "episodes": len(episodes),
            "agent_success": float(np.mean([a["success"] for a in alone])),
            "agent_alone": aggregate(alone),  # every metric of the agent alone (the task's own too)
            "help_at": {f"{level:g}": help_at(rows, level) for level in cfg.levels},
            "pick": next(r for r in rows if r["point"] == pick_label),
            "points": rows,
        }
        if cfg.oracle and split == "test":
            out[split].update(_oracle(problem, episodes, split, cfg, executor))
    return out


def _lanes(problem, policy, episodes, split, plan, points):
    from ask4help.evaluation.lanes import run_lanes

    return run_lanes(problem, policy, points, episodes, split, plan)


def _oracle(problem: HelpProblem, episodes: list, split: str, cfg: ImproveConfig, executor=None) -> dict:
    """The hindsight oracle's frontier for the round's agent, and its help at each level (a task whose
    envs cannot save their state has none: the reason is recorded)."""
    from ask4help.evaluation.oracle import OracleUnavailable, oracle_points

    try:
        rows = oracle_points(problem, episodes, split, seed=cfg.seed, executor=executor)
    except OracleUnavailable as e:
        return {"oracle_unavailable": str(e)}
    oracle = [{"success": o["success"], "expert_proportion": o["expert_proportion"]} for o in rows]
    return {"oracle": oracle, "oracle_help_at": {f"{level:g}": help_at(oracle, level) for level in cfg.levels}}


def target_met(cfg: ImproveConfig, row: dict) -> bool:
    """Whether the picked point's measured row meets the deployment rule."""
    if cfg.target_success is not None:
        return row["success"] >= cfg.target_success
    return row["expert_proportion"] <= cfg.max_help


def reads_predictor(setup) -> bool:
    """Whether a policy of ``setup`` reads a success predictor (improve re-fits it each round)."""
    return setup.policy.success_prob_repeat > 0


def refit_predictor(agent: FrozenAgent, task, out: Path, cfg: ImproveConfig, r: int) -> None:
    """Round ``r``'s success predictor for round ``r``'s agent: round ``r - 1``'s recipe (the training
    config its checkpoint records) at seed ``cfg.seed + r``, fitted on train-ask episodes of the new
    agent (with the recipe's holdout; never val), written to the round's ``success_predictor.safetensors``."""
    from ask4help.checkpoint import read_checkpoint_meta
    from ask4help.config import SuccessPredictorConfig, from_dict
    from ask4help.evaluation.success_predictor import train_success_predictor
    from ask4help.help.success_predictor import PredictorRecord, save_success_predictor

    files, prev = RoundFiles(out, r), RoundFiles(out, r - 1)
    recipe = (read_checkpoint_meta(prev.predictor).get("extra") or {}).get("train_config") or {}
    pcfg = from_dict(SuccessPredictorConfig, recipe, f"success predictor {prev.predictor}", field="extra.train_config")
    pcfg = replace(pcfg, seed=cfg.seed + r)
    model, report = train_success_predictor(agent, task, pcfg, measure_val=False)
    record = PredictorRecord(
        agent=agent,
        agent_path=files.agent,
        metrics=report,
        steps=report["updates"],
        command=f"ask4help improve (round {r})",
    )
    save_success_predictor(files.predictor, model, task.name, pcfg, record)  # atomically


__all__ = [
    "PHASES",
    "RoundFiles",
    "calibrate_asker",
    "candidate_score",
    "choose_asker",
    "deploy",
    "deploy_episodes",
    "finetune",
    "help_at",
    "measure",
    "refit_asker",
    "save_agent",
    "sha256_file",
    "target_met",
    "training_data",
]
