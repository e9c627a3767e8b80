"""Jobs as data on a real Ray instance (``calibrate``, ``sweep`` and ``demo --executor ray``): the same
files as ``--executor local``, a killed worker retried, an interrupted driver resumed with only the
missing jobs (on Ray and locally), a user's task module on the workers, a changed checkpoint
refused, and the one line without Ray. Ray runs on 127.0.0.1, started once for the module with 2
CPUs; nothing is mocked."""

from __future__ import annotations

import json
import os
import signal
import sys
import threading
import time
from dataclasses import replace
from pathlib import Path

import pytest

import ask4help
from ask4help.config import CalibrationPlan
from ask4help.errors import Ask4HelpError
from ask4help.evaluation import jobs as J

SHIPPED = Path(ask4help.__file__).parent / "data" / "checkpoints" / "ask4help_objectnav.safetensors"
EXAMPLE = Path(__file__).parents[1] / "examples" / "minigrid_lavagap"
# 8 episodes, 30 configurations: 8 points per job of 64 lanes -> 4 jobs
SMALL = ("--episodes", "8", "--lanes-per-job", "64", "--no-progress")
JOBS = 4


@pytest.fixture(scope="module")
def ray_instance():
    ray = pytest.importorskip("ray")
    src = str(Path(ask4help.__file__).resolve().parents[1])
    old = os.environ.get("PYTHONPATH")
    os.environ["PYTHONPATH"] = os.pathsep.join([src, *([old] if old else [])])  # the workers import this ask4help
    ray.init(
        address="local", num_cpus=2, include_dashboard=False, _node_ip_address="127.0.0.1", logging_level="WARNING"
    )
    yield ray
    ray.shutdown()
    if old is None:
        os.environ.pop("PYTHONPATH", None)
    else:
        os.environ["PYTHONPATH"] = old


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The local executor's file for the small calibration of the shipped ObjectNav policy."""
    from ask4help.cli.app import main

    policy = tmp_path_factory.mktemp("local") / "policy.safetensors"
    policy.write_bytes(SHIPPED.read_bytes())
    try:
        main(["calibrate", "--task", "objectnav", "--policy", str(policy), *SMALL])
    except SystemExit as e:
        assert e.code in (0, None)
    return policy.with_name("policy.calibration.json").read_bytes()


def _policy(tmp_path: Path) -> Path:
    policy = tmp_path / "policy.safetensors"
    policy.write_bytes(SHIPPED.read_bytes())
    return policy


def _calibration(policy: Path) -> bytes:
    return policy.with_name("policy.calibration.json").read_bytes()


STALLING = """
import os, time
from dataclasses import replace
from pathlib import Path
from ask4help.tasks import get_task

MARK = Path({mark!r})  # holds the driver's pid: the first other process to take it stalls, once


def make_task():
    if MARK.exists() and int(MARK.read_text()) != os.getpid():
        try:
            os.rename(MARK, MARK.with_name("taken"))
        except FileNotFoundError:
            pass  # another worker took it
        else:
            MARK.with_name("pid.tmp").write_text(str(os.getpid()))
            os.rename(MARK.with_name("pid.tmp"), MARK.with_name("pid"))
            time.sleep(300)
    return get_task("objectnav")
"""


@pytest.mark.slow
def test_a_killed_worker_is_retried_with_the_same_file(ray_instance, reference, tmp_path, monkeypatch, run_cli):
    """The first worker to resolve the job's task (a user's module, travelling to the workers)
    stalls and reports its pid; the test kills it (SIGKILL); Ray runs its job again elsewhere."""
    mods = tmp_path / "mods"
    mods.mkdir()
    mark = tmp_path / "mark"
    (mods / "stalling_task.py").write_text(STALLING.format(mark=str(mark)))
    monkeypatch.syspath_prepend(str(mods))
    mark.write_text(str(os.getpid()))
    killed = []

    def kill_when_stalled():
        pid_file = tmp_path / "pid"
        for _ in range(1200):
            if pid_file.exists():
                pid = int(pid_file.read_text())
                os.kill(pid, signal.SIGKILL)
                killed.append(pid)
                return
            time.sleep(0.1)

    killer = threading.Thread(target=kill_when_stalled, daemon=True)
    killer.start()
    policy = _policy(tmp_path)
    try:
        code, _, err = run_cli(
            "calibrate", "--task", "stalling_task:make_task", "--policy", str(policy), "--executor", "ray", *SMALL
        )
    finally:
        killer.join(timeout=5)
        sys.modules.pop("stalling_task", None)
    assert killed and code == 0, err
    assert (tmp_path / "taken").exists()  # a worker did stall: its job was run again
    assert _calibration(policy) == reference  # the local executor's file (and the resume test's, on Ray)
    assert not (tmp_path / "policy.calibration.jobs").exists()  # removed once the file is written


@pytest.mark.slow
def test_an_interrupted_driver_resumes_with_only_the_missing_jobs(
    ray_instance, reference, tmp_path, job_puts, run_cli
):
    policy = _policy(tmp_path)
    job_puts.interrupt_after(2)
    args = ("calibrate", "--task", "objectnav", "--policy", str(policy), "--executor", "ray", *SMALL)
    code, _, err = run_cli(*args)
    assert code == 130, err
    folder = tmp_path / "policy.calibration.jobs"
    assert sorted(p.stem for p in folder.iterdir()) == sorted(job_puts.stored)
    assert not policy.with_name("policy.calibration.json").exists()

    ran = job_puts.record()
    code, _, err = run_cli(*args, "--resume")
    assert code == 0, err
    assert len(ran) == JOBS - 2 and not set(ran) & set(job_puts.stored)  # only the jobs it lacked
    assert _calibration(policy) == reference
    assert not folder.exists()


def _lavagap_policy(path: Path) -> Path:
    """An untrained Ask4Help policy for the LavaGap example (seed 0), as ``train`` writes its checkpoint."""
    import torch

    from ask4help.agents.base import weights_checksum
    from ask4help.agents.registry import agent_from_ref
    from ask4help.checkpoint import save_checkpoint
    from ask4help.config import HelpSetup, to_dict
    from ask4help.help.policy import Ask4HelpPolicy
    from ask4help.help.problem import HelpProblem
    from ask4help.help.train import POLICY_KIND, TRAIN_SPLIT, make_help_env
    from ask4help.tasks import get_task

    task, agent, setup = get_task("lavagap:TASK"), agent_from_ref("lavagap:make_agent"), HelpSetup(task="lavagap")
    probe = make_help_env(HelpProblem(task, setup, agent), TRAIN_SPLIT, 1)
    torch.manual_seed(0)
    policy = Ask4HelpPolicy(probe.single_observation_space, setup.policy)
    extra = {"agent": "lavagap:make_agent", "agent_checksum": weights_checksum(agent)}
    meta = {"kind": POLICY_KIND, "task": "lavagap", "model_config": {"help_setup": to_dict(setup)}, "extra": extra}
    save_checkpoint(path, policy.state_dict(), meta)
    return path


@pytest.mark.slow
def test_a_users_task_module_travels_to_the_workers(ray_instance, tmp_path, monkeypatch, run_cli):
    monkeypatch.chdir(tmp_path)  # lavagap is not importable from here: not by the workers either
    monkeypatch.syspath_prepend(str(EXAMPLE))  # the driver's path, which Ray does not give its workers
    from importlib.util import find_spec

    assert ray_instance.get(ray_instance.remote(find_spec).remote("lavagap")) is None
    try:
        T = (
            "calibrate",
            "--task",
            "lavagap:TASK",
            "--agent",
            "lavagap:make_agent",
            "--episodes",
            "6",
            "--no-progress",
        )
        files = []
        for executor in ("local", "ray"):
            policy = _lavagap_policy(tmp_path / f"{executor}.safetensors")
            code, _, err = run_cli(*T, "--policy", str(policy), "--executor", executor, "--lanes-per-job", "60")
            assert code == 0, err
            files.append(policy.with_name(f"{executor}.calibration.json").read_text())
    finally:
        sys.modules.pop("lavagap", None)
    assert files[0] == files[1] and len(json.loads(files[0])["configs"]) == 30


def _job(tmp_path: Path, **change) -> J.CalibrationJob:
    from ask4help.help.loading import ModelFiles, resolved_model_files
    from ask4help.tasks import get_task

    files = resolved_model_files(get_task("objectnav"), ModelFiles(policy=_policy(tmp_path)))
    agent, policy = J.ModelRef.of(files.agent), J.ModelRef.of(files.policy)
    plan = CalibrationPlan(episodes=4, seed=0, envs=4, engine="batched", split="calib")
    job = J.CalibrationJob("objectnav", agent, policy, None, ((0, None), (3, 0.5)), plan)
    return J.CalibrationJob(**{**job.__dict__, **change})


def test_a_job_is_data_with_a_stable_hash(tmp_path):
    job = _job(tmp_path)
    again = J.CalibrationJob.from_json(json.loads(json.dumps(job.to_json())))
    assert again == job and again.key() == job.key()
    assert _job(tmp_path, plan=replace(job.plan, seed=1)).key() != job.key()
    assert _job(tmp_path, version="0.0.0").key() != job.key()  # a job of another release is measured again
    assert job.agent.sha256 == J.file_sha256(job.agent.ref) and Path(job.policy.ref).is_absolute()


def test_a_job_whose_checkpoint_changed_is_refused_in_one_line(tmp_path):
    job = _job(tmp_path)
    stale = J.CalibrationJob(**{**job.__dict__, "policy": J.ModelRef(job.policy.ref, "0" * 64)})
    with pytest.raises(Ask4HelpError) as e:
        J.run_job(stale)
    line = str(e.value)
    assert "\n" not in line and job.policy.ref in line and "0" * 64 in line and job.policy.sha256 in line


def test_a_job_gives_the_rows_calibrate_measures(tmp_path, shipped_objectnav):
    from ask4help.config import CalibrationPlan
    from ask4help.evaluation.calibration import calibrate
    from ask4help.help.problem import HelpProblem
    from ask4help.tasks import get_task

    agent, policy, setup = shipped_objectnav
    plan = CalibrationPlan(episodes=4, envs=4, thresholds=(0.5,), engine="batched", split="calib")
    whole = calibrate(HelpProblem(get_task("objectnav"), setup, agent), policy, plan)["configs"]
    rows = J.run_job(_job(tmp_path))
    assert rows == [whole[0], next(r for r in whole if r["reward_config"] == 3 and r.get("ask_threshold") == 0.5)]


@pytest.mark.slow
def test_a_job_that_fails_on_ray_stops_the_run_with_its_line(ray_instance, tmp_path):
    from ask4help.evaluation.ray_executor import RayExecutor

    job = _job(tmp_path)
    stale = J.CalibrationJob(**{**job.__dict__, "policy": J.ModelRef(job.policy.ref, "0" * 64)})
    started = time.monotonic()
    with pytest.raises(Ask4HelpError) as e:
        J.run_jobs(J.run_job, [stale, job], RayExecutor())
    assert str(e.value).startswith(f"job's policy {job.policy.ref} has sha256 {job.policy.sha256}")
    assert "\n" not in str(e.value) and time.monotonic() - started < 60


def test_without_ray_the_executor_is_one_line(tmp_path, monkeypatch, run_cli):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    code, out, err = run_cli("calibrate", "--policy", str(_policy(tmp_path)), "--executor", "ray")
    assert code == 2 and err == "error: --executor ray needs Ray: pip install 'ask4help[ray]'\n"
    code, _, err = run_cli("calibrate", "--policy", str(_policy(tmp_path)), "--ray-address", "auto")
    assert code == 2 and err == "error: --ray-address goes with --executor ray\n"
    code, _, err = run_cli("calibrate", "--policy", str(_policy(tmp_path)), "--executor", "ray", "--workers", "2")
    assert code == 2 and err.startswith("error: --workers is for --executor local") and err.count("\n") == 1
    code, _, err = run_cli("calibrate", "--policy", str(_policy(tmp_path)), "--executor", "dask")
    assert code == 2 and "dask" in err and "local" in err and err.count("\n") == 1
    assert not (tmp_path / "policy.calibration.json").exists()


# sweep and demo: their points as jobs of data (evaluation/sweep_jobs.py)
SWEEP = ("--grid", "reduced", "--episodes", "4", "--repeats", "1", "--deploy-on", "test")
SWEPT = ("results.json", "results.csv", "report.md")


@pytest.fixture(scope="module")
def local_sweep(tmp_path_factory):
    """The local executor's files of a small reduced sweep of the shipped ObjectNav policy."""
    from ask4help.cli.app import main

    out = tmp_path_factory.mktemp("sweep") / "local"
    try:
        main(["sweep", "--out", str(out), *SWEEP])
    except SystemExit as e:
        assert e.code in (0, None)
    return {name: (out / name).read_bytes() for name in SWEPT}


@pytest.mark.slow
def test_an_interrupted_sweep_on_ray_resumes_with_only_the_missing_jobs(
    ray_instance, local_sweep, tmp_path, job_puts, run_cli
):
    job_puts.interrupt_after(3)
    out = tmp_path / "ray"
    args = ("sweep", "--out", str(out), *SWEEP, "--executor", "ray")
    code, _, err = run_cli(*args)
    assert code == 130, err
    assert sorted(p.stem for p in (out / "jobs").iterdir()) == sorted(job_puts.stored)
    assert not (out / "results.json").exists()

    ran = job_puts.record()
    code, _, err = run_cli(*args, "--resume")
    assert code == 0, err
    assert ran and not set(ran) & set(job_puts.stored)  # only the jobs it lacked
    # the files of the local executor (so a sweep on Ray is the local one, resumed or not)
    assert {name: (out / name).read_bytes() for name in SWEPT} == local_sweep
    assert json.loads(local_sweep["results.json"])["deploy_other"]  # the dependent stage ran too
    assert not (out / "jobs").exists()  # removed once results.json is written


@pytest.mark.slow
def test_an_interrupted_local_sweep_resumes_with_only_the_missing_jobs(local_sweep, tmp_path, job_puts, run_cli):
    job_puts.interrupt_after(2)
    out = tmp_path / "cut"
    code, _, err = run_cli("sweep", "--out", str(out), *SWEEP)
    assert code == 130, err
    assert sorted(p.stem for p in (out / "jobs").iterdir()) == sorted(job_puts.stored)
    assert not (out / "results.json").exists()

    ran = job_puts.record()
    code, _, err = run_cli("sweep", "--out", str(out), *SWEEP, "--resume")
    assert code == 0, err
    assert ran and not set(ran) & set(job_puts.stored)
    assert {name: (out / name).read_bytes() for name in SWEPT} == local_sweep


@pytest.mark.slow
def test_the_demo_on_ray_writes_the_results_of_the_local_executor(ray_instance, tmp_path, run_cli):
    T = ("demo", "--task", "objectnav", "--episodes", "4", "--repeats", "1")
    code, _, err = run_cli(*T, "--out", str(tmp_path / "local"), "--workers", "1")
    assert code == 0, err
    code, _, err = run_cli(*T, "--out", str(tmp_path / "ray"), "--executor", "ray")
    assert code == 0, err
    for name in SWEPT:
        assert (tmp_path / "ray" / "objectnav" / name).read_bytes() == (
            tmp_path / "local" / "objectnav" / name
        ).read_bytes()
    assert (tmp_path / "ray" / "objectnav" / "replays" / "index.html").is_file()


def test_sweep_and_demo_refuse_ray_flags_in_one_line(tmp_path, monkeypatch, run_cli):
    monkeypatch.setitem(sys.modules, "ray", None)  # as if Ray were not installed
    for command in ("sweep", "demo"):
        code, _, err = run_cli(command, "--out", str(tmp_path / command), "--executor", "ray")
        assert code == 2 and err == "error: --executor ray needs Ray: pip install 'ask4help[ray]'\n"
        code, _, err = run_cli(command, "--out", str(tmp_path / command), "--ray-address", "auto")
        assert code == 2 and err == "error: --ray-address goes with --executor ray\n"
        code, _, err = run_cli(command, "--out", str(tmp_path / command), "--executor", "dask")
        assert code == 2 and "dask" in err and "local" in err and err.count("\n") == 1
    assert not list(tmp_path.rglob("results.json"))
