"""Sweep jobs as plain data (``sweep`` / ``demo`` ``--executor ray``): what a worker on another
process or machine needs to measure one chunk of a sweep's points, and nothing it would inherit.

A sweep's points are closures over loaded policies (:class:`ask4help.evaluation.sweep.Point`), so
they cannot leave the machine. A :class:`SweepJob` names them instead: the sweep's source (the task
by reference, the split, the episode count, the resolved :class:`~ask4help.config.SweepConfig`,
every checkpoint and the policy's calibration by path and sha256: :class:`SweepSource`), the stage
of the sweep (:func:`ask4help.evaluation.sweep.stage_points`: the first plan, or the points that
depend on its results, as data) and the indices of the job's points in that stage. A worker loads
the inputs the source names (cached per worker process), rebuilds the stage's points, which are the
same in the same order, and measures the job's as one loop of lanes, as the local path does.
:func:`job_measure` runs them through :func:`ask4help.evaluation.jobs.run_jobs` (results in the
order of the jobs, kept on disk under their hash), so ``results.json`` is the same file whatever ran
where.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import asdict, dataclass
from pathlib import Path

from ask4help._version import __version__
from ask4help.config import SweepConfig, from_dict
from ask4help.evaluation.jobs import ModelRef, run_jobs
from ask4help.evaluation.sweep import Point, measure_job, stage_points
from ask4help.evaluation.sweep_inputs import SweepFiles, load_sweep_inputs
from ask4help.threads import limit_torch_threads

JOB_KIND = "ask4help-sweep-job/1"


def _ref(value) -> ModelRef | None:
    return None if value is None else ModelRef.of(value)


@dataclass(frozen=True)
class SweepSource:
    """Everything a worker loads to rebuild a sweep's inputs (:func:`load_sweep_inputs`), as data:
    ``cfg`` is the sweep's resolved configuration (a fitted grid's, for ``--grid reduced``);
    ``calibration`` the policy's calibration file (it chooses the thresholded points), None where it
    has none; ``version`` the ask4help that made it (in every job's hash); ``threads`` torch's
    intra-op threads on the worker."""

    task: str
    split: str
    episodes: int | None
    cfg: SweepConfig
    agent: ModelRef
    policy: ModelRef
    calibration: ModelRef | None = None
    predictor_policy: ModelRef | None = None
    success_predictor: ModelRef | None = None
    budget_policy: ModelRef | None = None
    ablation_policies: tuple[ModelRef, ...] = ()
    version: str = __version__
    threads: int = 1

    @classmethod
    def of(cls, task: str, split: str, episodes: int | None, cfg: SweepConfig, files: SweepFiles, threads: int = 1):
        """The source of a sweep of the task reference ``task`` over ``files`` (defaults resolved as
        the sweep resolves them: the policy's recorded agent, the task's shipped files)."""
        from ask4help.evaluation.calibration import calibration_path
        from ask4help.help.loading import ModelFiles, resolved_model_files
        from ask4help.tasks import get_task

        resolved = resolved_model_files(get_task(task), ModelFiles(files.agent, files.policy))
        calibration = calibration_path(resolved.policy)
        return cls(
            task,
            split,
            episodes,
            cfg,
            ModelRef.of(resolved.agent),
            ModelRef.of(resolved.policy),
            ModelRef.of(calibration) if calibration.is_file() else None,
            _ref(files.predictor_policy),
            _ref(files.success_predictor),
            _ref(files.budget_policy),
            tuple(ModelRef.of(p) for p in files.ablation_policies),
            threads=threads,
        )

    def refs(self) -> list[tuple[str, ModelRef]]:
        named = [
            ("agent", self.agent),
            ("policy", self.policy),
            ("calibration", self.calibration),
            ("predictor policy", self.predictor_policy),
            ("success predictor", self.success_predictor),
            ("budget policy", self.budget_policy),
            *(("ablation policy", r) for r in self.ablation_policies),
        ]
        return [(what, ref) for what, ref in named if ref is not None]

    def files(self) -> SweepFiles:
        def path(ref: ModelRef | None):
            return None if ref is None else (Path(ref.ref) if ref.sha256 is not None else ref.ref)

        return SweepFiles(
            path(self.agent),
            path(self.policy),
            path(self.predictor_policy),
            path(self.success_predictor),
            path(self.budget_policy),
            tuple(path(r) for r in self.ablation_policies),
        )

    def to_json(self) -> dict:
        return asdict(self)

    @classmethod
    def from_json(cls, data: dict) -> SweepSource:
        def ref(value):
            return None if value is None else ModelRef(**value)

        names = ("agent", "policy", "calibration", "predictor_policy", "success_predictor", "budget_policy")
        return cls(
            **{
                **data,
                **{k: ref(data[k]) for k in names},
                "cfg": from_dict(SweepConfig, data["cfg"], "a sweep job's configuration"),
                "ablation_policies": tuple(ModelRef(**r) for r in data["ablation_policies"]),
            }
        )

    def key(self) -> str:
        return hashlib.sha256(json.dumps(self.to_json(), sort_keys=True, default=str).encode()).hexdigest()


@dataclass(frozen=True)
class SweepJob:
    """One chunk of a sweep (one loop of lanes, or one point with a corrupted expert) as plain data:
    the ``source``, the ``stage`` (:func:`ask4help.evaluation.sweep.stage_points`) and the
    indices of the job's ``points`` in it."""

    source: SweepSource
    stage: tuple
    points: tuple[int, ...]

    def to_json(self) -> dict:
        return {
            "kind": JOB_KIND,
            "source": self.source.to_json(),
            "stage": list(self.stage),
            "points": list(self.points),
        }

    @classmethod
    def from_json(cls, data: dict) -> SweepJob:
        stage = tuple(tuple(v) if isinstance(v, list) else v for v in data["stage"])
        return cls(SweepSource.from_json(data["source"]), stage, tuple(int(k) for k in data["points"]))

    def key(self) -> str:
        """The job's stable hash: the sha256 of its canonical JSON (the name of its stored result)."""
        text = json.dumps(self.to_json(), sort_keys=True, separators=(",", ":"))
        return hashlib.sha256(text.encode()).hexdigest()


_LOADED: dict[str, object] = {}  # per worker process: the source's key -> its SweepInputs
_KEEP_LOADED = 2


def _inputs(source: SweepSource):
    from ask4help.tasks import get_task

    key = source.key()
    if key not in _LOADED:
        while len(_LOADED) >= _KEEP_LOADED:
            _LOADED.pop(next(iter(_LOADED)))
        inputs, _ = load_sweep_inputs(get_task(source.task), source.split, source.files(), source.cfg, source.episodes)
        _LOADED[key] = inputs
    return _LOADED[key]


def run_sweep_job(job: SweepJob) -> list[dict]:
    """A worker's job: the metrics of each of ``job``'s points (one dict per point, in its order),
    exactly those :func:`ask4help.evaluation.sweep.run_sweep` measures for that chunk locally."""
    limit_torch_threads(job.source.threads)
    for what, ref in job.source.refs():
        ref.check(what)
    inputs = _inputs(job.source)
    points = stage_points(inputs, job.source.cfg, job.stage)
    return measure_job(inputs, job.source.cfg, [points[k] for k in job.points])


def sweep_jobs(source: SweepSource, stage: tuple, points: list[Point], jobs: list[list[Point]]) -> list[SweepJob]:
    """The data of ``jobs`` (:func:`ask4help.evaluation.sweep.lane_jobs` of the stage's ``points``)."""
    index = {id(p): k for k, p in enumerate(points)}
    return [SweepJob(source, stage, tuple(index[id(p)] for p in job)) for job in jobs]


def local_runner(inputs):
    """``fn(job)`` for the local executor: ``job``'s points measured on the ``inputs`` loaded here
    (inherited by forked workers), which are the inputs the job's source names."""

    def run(job: SweepJob) -> list[dict]:
        points = stage_points(inputs, job.source.cfg, job.stage)
        return measure_job(inputs, job.source.cfg, [points[k] for k in job.points])

    return run


def job_measure(source: SweepSource, executor, store=None, fn=run_sweep_job):
    """A :data:`ask4help.evaluation.sweep.MeasureJobs` that runs each job as data: ``fn(job)`` on
    ``executor`` (:func:`run_sweep_job` on :class:`ask4help.evaluation.ray_executor.RayExecutor`,
    or :func:`local_runner` on the local one), the results kept in ``store``
    (:class:`ask4help.evaluation.jobs.JobStore`: read back instead of measured on ``--resume``)."""

    def measure(stage: tuple, points: list[Point], jobs: list[list[Point]], done) -> list[list[dict]]:
        data = sweep_jobs(source, stage, points, jobs)
        return run_jobs(fn, data, executor, store, lambda k, _: done(k))

    return measure


__all__ = ["JOB_KIND", "SweepJob", "SweepSource", "job_measure", "local_runner", "run_sweep_job", "sweep_jobs"]
