"""A sweep's points as jobs of plain data (``evaluation/sweep_jobs.py``) on the local executor: a
job round-trips through JSON with a stable hash, a worker rebuilding the sweep from the job's
source measures what the sweep measures, and a changed checkpoint is refused in one line (an
interrupted ``sweep`` resuming with the jobs it lacks: ``tests/test_ray_executor.py``)."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

from ask4help.errors import Ask4HelpError
from ask4help.evaluation import jobs as J
from ask4help.evaluation import sweep_jobs as SJ


def _source(**change) -> SJ.SweepSource:
    from ask4help.config import DEMO_SWEEP
    from ask4help.evaluation.sweep_inputs import SweepFiles

    cfg = replace(DEMO_SWEEP, repeats=1, reward_configs=(0, 9), nh_p=(0.2,), mc_eps=(0.3,), mn=(10,), ce_eps=(0.4,))
    source = SJ.SweepSource.of("objectnav", "val", 4, cfg, SweepFiles())
    return replace(source, **change)


def test_a_sweep_job_is_data_with_a_stable_hash():
    job = SJ.SweepJob(_source(), ("dependent", 0.3, (4, "9@0.5"), ()), (0, 2))
    again = SJ.SweepJob.from_json(json.loads(json.dumps(job.to_json())))
    assert again == job and again.key() == job.key()
    assert SJ.SweepJob(_source(split="test"), job.stage, job.points).key() != job.key()
    assert SJ.SweepJob(_source(version="0.0.0"), job.stage, job.points).key() != job.key()
    assert job.source.policy.sha256 == J.file_sha256(job.source.policy.ref)
    assert job.source.calibration is not None  # the shipped policy's calibration chooses points


def test_a_worker_measures_what_the_sweep_measures():
    from ask4help.evaluation.sweep import lane_jobs, measure_job, plan
    from ask4help.evaluation.sweep_inputs import load_sweep_inputs
    from ask4help.tasks import get_task

    source = _source()
    inputs, _ = load_sweep_inputs(get_task("objectnav"), "val", source.files(), source.cfg, 4)
    points = plan(inputs, source.cfg)
    jobs = lane_jobs(points, source.cfg)
    data = SJ.sweep_jobs(source, ("plan",), points, jobs)
    assert [len(d.points) for d in data] == [len(j) for j in jobs] and len(data) > 2
    for k in (0, len(jobs) - 1):  # Ask4Help lanes, and a point with a corrupted expert alone
        assert SJ.run_sweep_job(data[k]) == measure_job(inputs, source.cfg, jobs[k])
        assert SJ.local_runner(inputs)(data[k]) == measure_job(inputs, source.cfg, jobs[k])


def test_a_sweep_job_whose_checkpoint_changed_is_refused_in_one_line():
    source = _source()
    stale = replace(source, agent=J.ModelRef(source.agent.ref, "0" * 64))
    with pytest.raises(Ask4HelpError) as e:
        SJ.run_sweep_job(SJ.SweepJob(stale, ("plan",), (0,)))
    line = str(e.value)
    assert "\n" not in line and line.startswith(f"job's agent {source.agent.ref} has sha256 {source.agent.sha256}")
