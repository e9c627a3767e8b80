"""Fixtures shared by the tests; the toy envs, policies and small helpers are in ``toy_envs.py``.

A test that trains (PPO, DAgger or success-predictor updates, a ``train*`` command), serves (a web
server, a browser) or renders (MiniWorld's 3D world, GIF replays) is marked ``@pytest.mark.slow``:
``make test-fast`` (``-m "not slow"``) leaves it out, ``make test`` (CI) runs it.

The files start longest first: ``make test`` keeps each file on one worker (``--dist loadfile``) and
hands them out in collection order (``--no-loadscope-reorder``), so this file sorts the collection by
each file's seconds in ``tests/durations.json`` (a file not listed goes last, in name order). That
is the longest-processing-time-first rule: no long file starts last, to run alone at the end.
``make test-durations`` measures the seconds again (``--write-durations PATH``: each file's setup,
call and teardown time, summed over its tests, from one whole run)."""

import json
import os
from collections import defaultdict
from pathlib import Path

import pytest
import torch

os.environ.setdefault("SDL_VIDEODRIVER", "dummy")
torch.set_num_threads(1)

DURATIONS = Path(__file__).with_name("durations.json")


def pytest_addoption(parser):
    parser.addoption(
        "--write-durations",
        metavar="PATH",
        default=None,
        help="write each test file's seconds (setup + call + teardown, summed) to PATH as JSON",
    )


def _file_of(nodeid: str) -> str:
    return nodeid.split("::", 1)[0]


def pytest_collection_modifyitems(config, items):
    """Longest files first (see the module docstring); the order is the same on every worker."""
    try:
        seconds = json.loads(DURATIONS.read_text())
    except (OSError, ValueError):
        return
    items.sort(key=lambda item: (-float(seconds.get(_file_of(item.nodeid), 0.0)), _file_of(item.nodeid)))


_measured: dict[str, float] = defaultdict(float)


def pytest_runtest_logreport(report):
    if report.when in ("setup", "call", "teardown"):
        _measured[_file_of(report.nodeid)] += report.duration


def pytest_sessionfinish(session):
    path = session.config.getoption("--write-durations")
    if path and not hasattr(session.config, "workerinput"):  # the controller (or a run without workers)
        from ask4help.outputs import write_text_atomic

        ranked = dict(sorted(((f, round(t, 1)) for f, t in _measured.items()), key=lambda ft: (-ft[1], ft[0])))
        write_text_atomic(path, json.dumps(ranked, indent=1) + "\n")


@pytest.fixture
def run_cli(capsys):
    """Run the ``ask4help`` CLI in-process; returns (exit code, stdout, stderr)."""
    from ask4help.cli.app import main

    def run(*args: str):
        code = 0
        try:
            main(list(args))
        except SystemExit as e:
            code = e.code or 0
        out = capsys.readouterr()
        return code, out.out, out.err

    return run


@pytest.fixture(scope="session")
def engineless_task():
    """The name of a registered task without a batched engine (every built-in task has one), nor
    ``get_state``: the corridor of ``toy_envs`` (``BareCorridor``), for the refusals of ``--engine
    batched`` and of the oracle."""
    from ask4help.tasks import Task, register_task

    from toy_envs import BareCorridor, WalkRight

    register_task(Task(name="corridor-no-engine", make_env=lambda split, seed: BareCorridor(), make_expert=WalkRight))
    return "corridor-no-engine"


@pytest.fixture(scope="session")
def seedless_engine_task():
    """A registered task whose batched engine plays fixed episodes only, not reset seeds
    (``EngineSpec.plays_seeds`` off): rearrangement-tiny under another name."""
    from dataclasses import replace

    from ask4help.tasks import get_task, register_task

    register_task(
        replace(
            get_task("rearrangement-tiny"),
            name="rearrangement-tiny-no-seeds",
            engine=replace(get_task("rearrangement-tiny").engine, plays_seeds=False),
        )
    )
    return "rearrangement-tiny-no-seeds"


@pytest.fixture
def agent_checkpoint(tmp_path):
    """``agent_checkpoint(task="objectnav-tiny", agent=None) -> Path``: an agent checkpoint of ``task`` in
    ``tmp_path``, as ``train-agent`` writes one; of ``agent``, or else of the untrained agent of seed 0."""
    from ask4help.agents.registry import AGENT_KIND
    from ask4help.checkpoint import observation_spec, save_checkpoint
    from ask4help.config import AgentConfig, to_dict
    from ask4help.tasks import get_task

    from toy_envs import untrained_agent

    def write(task_name: str = "objectnav-tiny", agent=None) -> Path:
        task = get_task(task_name)
        env = task.env("train-ask")
        agent = untrained_agent(task_name) if agent is None else agent
        path = tmp_path / f"agent_{task_name}.safetensors"
        save_checkpoint(
            path,
            agent.state_dict(),
            {
                "kind": AGENT_KIND,
                "task": task.name,
                "observation_spec": observation_spec(env.observation_space),
                "model_config": to_dict(AgentConfig()),
            },
        )
        return path

    return write


@pytest.fixture(scope="module")
def shipped_objectnav():
    """``(agent, policy, setup)``: ObjectNav's shipped agent, its shipped Ask4Help policy and the
    policy's help setup (built once per test module)."""
    from ask4help.help.loading import load_agent_or_default, load_policy_or_default
    from ask4help.tasks import get_task

    task = get_task("objectnav")
    agent = load_agent_or_default(task, None)[0]
    policy, setup, _ = load_policy_or_default(task, None, agent, None)
    return agent, policy, setup


class JobPuts:
    """Watches :meth:`ask4help.evaluation.jobs.JobStore.put` (the job results a run keeps for
    ``--resume``): :meth:`interrupt_after` stops the run (KeyboardInterrupt, as Ctrl-C) once the n-th
    job is stored, listing their keys in ``stored``; :meth:`record` lists the keys a run stores."""

    def __init__(self, monkeypatch):
        from ask4help.evaluation import jobs

        self.monkeypatch, self.store, self.put = monkeypatch, jobs.JobStore, jobs.JobStore.put
        self.stored: list[str] = []

    def interrupt_after(self, n: int) -> None:
        def put(store, job, rows):
            self.put(store, job, rows)
            self.stored.append(job.key())
            if len(self.stored) == n:
                raise KeyboardInterrupt

        self.monkeypatch.setattr(self.store, "put", put)

    def record(self) -> list[str]:
        ran: list[str] = []

        def put(store, job, rows):
            ran.append(job.key())
            self.put(store, job, rows)

        self.monkeypatch.setattr(self.store, "put", put)
        return ran


@pytest.fixture
def job_puts(monkeypatch):
    return JobPuts(monkeypatch)
