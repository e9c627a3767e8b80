"""Calibration jobs as plain data: what a worker on another process or machine needs to measure
one chunk of a calibration's operating points, and nothing it would have to inherit.

A :class:`CalibrationJob` names the task by reference (the ``--task`` string: a registered name or
``module:attribute``), each checkpoint by absolute path and the sha256 of its bytes (an agent given
as ``module:attribute`` has no file: the reference alone, which the worker imports), the chunk's
operating points, the resolved plan and the ask4help version. :func:`run_job` resolves and loads what the job names
(cached per worker process, keyed by the digests), refuses a file whose bytes changed in one line,
and returns the rows :func:`ask4help.evaluation.calibration.calibrate` measures for the chunk.

:func:`run_jobs` runs a list of jobs on an executor, keeps each job's rows on disk under the job's
hash as they come back (:class:`JobStore`, written atomically: an interrupted run resumes with the
jobs it lacks) and returns the rows in the order of the jobs, so
:func:`ask4help.evaluation.calibration.merge_calibration` writes the same file whatever ran where.
"""

from __future__ import annotations

import hashlib
import json
import re
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from ask4help._version import __version__
from ask4help.config import CalibrationPlan
from ask4help.errors import Ask4HelpError
from ask4help.threads import limit_torch_threads

JOB_KIND = "ask4help-calibration-job/1"


def file_sha256(path: str | Path) -> str:
    """The sha256 of the file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _is_reference(value: str) -> bool:
    return ":" in value and not Path(value).exists()


@dataclass(frozen=True)
class ModelRef:
    """A checkpoint a job loads: a file by absolute path with the sha256 of its bytes, or a
    ``module:attribute`` reference (``sha256`` None) that the worker imports."""

    ref: str
    sha256: str | None = None

    @classmethod
    def of(cls, value: str | Path) -> ModelRef:
        value = str(value)
        if _is_reference(value):
            return cls(value)
        path = Path(value).resolve()
        return cls(str(path), file_sha256(path))

    def check(self, what: str) -> None:
        """Refuse (one line) a file whose bytes are no longer those the job was made for."""
        if self.sha256 is None:
            return
        try:
            have = file_sha256(self.ref)
        except OSError as e:
            raise Ask4HelpError(
                f"job's {what} {self.ref}: cannot read it ({e.strerror or type(e).__name__})"
            ) from None
        if have != self.sha256:
            raise Ask4HelpError(
                f"job's {what} {self.ref} has sha256 {have}, the job was made for {self.sha256}: "
                "the file changed since the run started (or differs on this machine)"
            )


@dataclass(frozen=True)
class CalibrationJob:
    """One chunk of a calibration (one loop of lanes) as plain data: see the module docstring.
    ``points``: ``(reward_config, ask_threshold or None)`` in the calibration's order; ``plan``: the
    resolved plan (its split and engine resolved; the episodes are chosen from its count and seed);
    ``version``: the ask4help that made the job (in its hash, so ``--resume`` after an upgrade
    measures again); ``threads``: torch's intra-op threads on the worker."""

    task: str
    agent: ModelRef
    policy: ModelRef
    success_predictor: ModelRef | None
    points: tuple[tuple[int, float | None], ...]
    plan: CalibrationPlan
    version: str = __version__
    threads: int = 1

    def to_json(self) -> dict:
        return {"kind": JOB_KIND, **asdict(self)}

    @classmethod
    def from_json(cls, data: dict) -> CalibrationJob:
        data = {k: v for k, v in data.items() if k != "kind"}
        refs = {k: None if data[k] is None else ModelRef(**data[k]) for k in ("agent", "policy", "success_predictor")}
        points = tuple((int(i), None if t is None else float(t)) for i, t in data["points"])
        plan = CalibrationPlan(**{**data["plan"], "thresholds": tuple(data["plan"]["thresholds"])})
        return cls(**{**data, **refs, "points": points, "plan": plan})

    def key(self) -> str:
        """The job's stable hash: the sha256 of its canonical JSON (the name of its stored result)."""
        text = json.dumps(self.to_json(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


def calibration_jobs(task: str, files, layout, plan: CalibrationPlan, threads: int = 1) -> list[CalibrationJob]:
    """The jobs of ``layout``'s chunks (:func:`ask4help.evaluation.calibration.calibration_layout`),
    for the task reference ``task`` and the checkpoints ``files`` (a
    :class:`ask4help.help.loading.ModelFiles` with every path resolved:
    :func:`ask4help.help.loading.resolved_model_files`)."""
    refs = [None if f is None else ModelRef.of(f) for f in (files.agent, files.policy, files.success_predictor)]
    resolved = CalibrationPlan(
        episodes=plan.episodes, seed=plan.seed, envs=plan.envs, engine=layout.engine, split=layout.split
    )
    return [
        CalibrationJob(task, *refs, tuple((int(i), t) for i, t in chunk), resolved, threads=threads)
        for chunk in layout.chunks
    ]


_LOADED: dict[tuple, tuple] = {}  # per worker process: (task, digests) -> (problem, policy)
_KEEP_LOADED = 2


def _loaded(job: CalibrationJob) -> tuple:
    from ask4help.help.loading import ModelFiles, load_deployment
    from ask4help.tasks import get_task

    key = (job.task, *((r.sha256 or r.ref) if r else None for r in (job.agent, job.policy, job.success_predictor)))
    if key not in _LOADED:
        while len(_LOADED) >= _KEEP_LOADED:
            _LOADED.pop(next(iter(_LOADED)))
        predictor = None if job.success_predictor is None else Path(job.success_predictor.ref)
        files = ModelFiles(Path(job.agent.ref), Path(job.policy.ref), predictor)
        problem, net, _ = load_deployment(get_task(job.task), files)
        _LOADED[key] = (problem, net)
    return _LOADED[key]


def run_job(job: CalibrationJob) -> list[dict]:
    """A worker's job: the calibration rows of ``job``'s points, exactly those
    :func:`ask4help.evaluation.calibration.calibrate` measures for that chunk."""
    from ask4help.evaluation.calibration import measure_chunk

    limit_torch_threads(job.threads)
    for what, ref in (("agent", job.agent), ("policy", job.policy), ("success predictor", job.success_predictor)):
        if ref is not None:
            ref.check(what)
    problem, policy = _loaded(job)
    return measure_chunk(problem, policy, job.plan, job.points)


_RESULT = re.compile(r"^[0-9a-f]{64}\.json$")


class JobStore:
    """Each job's rows as ``<folder>/<job hash>.json`` (written atomically), so that an interrupted
    run resumes with the jobs it lacks. ``resume`` False: results left by an earlier run are
    removed first."""

    def __init__(self, folder: str | Path, resume: bool = False):
        self.folder = Path(folder)
        if not resume:
            self.remove()

    def get(self, job: CalibrationJob) -> list[dict] | None:
        path = self.folder / f"{job.key()}.json"
        try:
            data = json.loads(path.read_text())
        except (OSError, ValueError):
            return None
        same = isinstance(data, dict) and data.get("job") == json.loads(json.dumps(job.to_json()))
        if not same or not isinstance(data.get("rows"), list):
            return None
        return data["rows"]

    def put(self, job: CalibrationJob, rows: list[dict]) -> None:
        from ask4help.outputs import write_text_atomic

        self.folder.mkdir(exist_ok=True)
        write_text_atomic(self.folder / f"{job.key()}.json", json.dumps({"job": job.to_json(), "rows": rows}) + "\n")

    def remove(self) -> None:
        """Remove the stored results (only files named as this store names them) and the folder if empty."""
        if not self.folder.is_dir():
            return
        for p in self.folder.iterdir():
            if _RESULT.match(p.name):
                p.unlink()
        if not any(self.folder.iterdir()):
            self.folder.rmdir()


def run_jobs(
    fn: Callable[[Any], Any],
    jobs: Sequence,
    executor=None,
    store: JobStore | None = None,
    on_result: Callable[[int, Any], None] | None = None,
) -> list:
    """``fn(job)`` of every job, in the order of ``jobs``: those ``store`` holds are read back, the
    others run on ``executor`` (:class:`ask4help.evaluation.executor.SerialExecutor` by default)
    and stored as each comes back; ``on_result(k, result)`` is called for every job ``jobs[k]``
    (the stored ones first), as it comes back."""
    from ask4help.evaluation.executor import SerialExecutor

    results: list = [None] * len(jobs)
    todo = []
    for k, job in enumerate(jobs):
        hit = None if store is None else store.get(job)
        if hit is None:
            todo.append(k)
            continue
        results[k] = hit
        if on_result is not None:
            on_result(k, hit)
    running = (executor or SerialExecutor()).map_unordered(fn, [jobs[k] for k in todo])
    try:
        for j, result in running:
            k = todo[j]
            results[k] = result
            if store is not None:
                store.put(jobs[k], result)
            if on_result is not None:
                on_result(k, result)
    finally:
        running.close()  # an error or an interrupt here: the executor stops what it still runs, now
    return results


def jobs_folder(output: str | Path) -> Path:
    """Where a calibration written to ``output`` keeps its jobs' results while it runs
    (``<policy>.calibration.jobs/`` beside ``<policy>.calibration.json``)."""
    output = Path(output)
    return output.with_name(output.name.removesuffix(".json") + ".jobs")


__all__ = [
    "CalibrationJob",
    "JobStore",
    "ModelRef",
    "calibration_jobs",
    "file_sha256",
    "jobs_folder",
    "run_job",
    "run_jobs",
]
