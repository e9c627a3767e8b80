"""A participant's session: their episodes, played one step at a time with them as the expert.

A :class:`Study` is what every participant shares (the task, the frozen agent, the Ask4Help
policy at one reward configuration, the episode list, the seeds); a :class:`Session` is one
participant's place in it. Episode ``k`` of the list is played with help-loop seed ``seed + k`` for
every participant, and the algorithmic expert's run of the same episode with the same seed is
recorded beside the trial, so the report compares a person with the expert on the same episodes.

The session outlives its WebSocket: a closed tab leaves the episode where it was (nothing of it is
lost: every executed step is already in the DB) and a reopened page resumes it, showing the same
help request again (its response time then counts from the new showing). Each step is executed
and recorded with no ``await`` in between, so a disconnect can only ever cancel a step that was
not taken.

Each connection (each ``join``) opens a *session* of the participant with a fresh random id; the
page's ``start`` and ``key`` messages name it. When the connection goes the session is closed for
good: its id opens nothing again, so a message of the closed session (replayed on a new
connection, even for the same help request shown again) is refused and changes nothing.
"""

from __future__ import annotations

import asyncio
import copy
import hmac
import secrets
import threading
import time
from collections.abc import Awaitable, Callable
from dataclasses import dataclass, field
from typing import Any

from ask4help.evaluation.evaluate import run_helper
from ask4help.evaluation.frames import png_data_url, views
from ask4help.evaluation.helpers import Ask4HelpHelper
from ask4help.evaluation.stepper import EpisodeStepper
from ask4help.experts.person import PersonExpert
from ask4help.help.problem import HelpProblem
from ask4help.human.db import TrialDB
from ask4help.human.keys import key_help
from ask4help.human.protocol import Key, Refused, Start
from ask4help.tasks import Task

Send = Callable[[dict], Awaitable[None]]


@dataclass
class Study:
    """Everything the participants of one ``ask4help human serve`` share."""

    task: Task
    split: str
    episodes: list  # the episodes, in the order every participant plays them
    episode_refs: list[dict]  # per episode: {"list_index": i} or {"seed": s}, to find it again
    setup: Any  # HelpSetup of the policy
    agent: Any
    agent_path: str
    agent_checksum: str
    policy: Any
    policy_path: str
    policy_checksum: str
    reward_config: int
    action_names: tuple[str, ...]
    keys: dict[str, int]
    max_help: float | None = None
    deployment: str = ""  # what --max-help / --target-success picked, and its bound (load_ask4help)
    success_predictor: Any = None
    seed: int = 0
    step_delay: float = 0.3  # seconds between the agent's own steps on the page
    keys_help: list[dict] = field(default_factory=list)

    def __post_init__(self):
        self.keys_help = key_help(self.action_names, self.keys)
        # the algorithmic runs copy these, never the modules the page's own steps run (a module is
        # copied while no thread calls it: nn.GRU rewrites its flat-weight records on a call)
        self._pristine = copy.deepcopy((self.agent, self.policy, self.success_predictor))
        self._copy_lock = threading.Lock()
        self._runs: dict[int, dict[str, float]] = {}  # episode k -> the algorithmic run's row
        self._run_locks: dict[int, threading.Lock] = {}

    def problem(self, expert) -> HelpProblem:
        """The study's task, setup and agent with ``expert`` (the person, or the task's own)."""
        return HelpProblem(self.task, self.setup, self.agent, expert=expert, success_predictor=self.success_predictor)

    def stepper(self, k: int, expert) -> EpisodeStepper:
        return EpisodeStepper(
            self.problem(expert),
            Ask4HelpHelper(self.policy, self.reward_config),
            self.split,
            self.episodes[k],
            self.seed + k,
            self.reward_config,
        )

    def algorithmic(self, k: int) -> dict[str, float]:
        """The task's expert in the person's place on episode ``k``, same seed: run once per episode
        for the study (every participant's trial of episode ``k`` records the same row; a second
        participant waits for the first's run). It runs in a worker thread beside other sessions'
        (and the page's own steps), on copies of the agent and the policy (and predictor): a torch
        module is not safe to call from two threads at once (``nn.GRU`` rechecks its flat weights
        on every call)."""
        with self._copy_lock:
            lock = self._run_locks.setdefault(k, threading.Lock())
        with lock:
            if k not in self._runs:
                self._runs[k] = self._run_algorithmic(k)
        return dict(self._runs[k])

    def _run_algorithmic(self, k: int) -> dict[str, float]:
        with self._copy_lock:
            agent, policy, predictor = copy.deepcopy(self._pristine)
        problem = HelpProblem(
            self.task, self.setup, agent, expert=self.task.make_expert(), success_predictor=predictor
        )
        row = run_helper(
            problem,
            Ask4HelpHelper(policy, self.reward_config),
            [self.episodes[k]],
            self.split,
            num_envs=1,
            seed=self.seed + k,
        )[0]
        row.pop("over_ask", None)  # the person's trial has no agent-alone run to compare with
        return row


def _episode_id(episode) -> tuple[str, str | None]:
    return str(getattr(episode, "episode_id", episode)), getattr(episode, "scene_id", None)


def _target(env) -> str:
    mission = getattr(getattr(env, "unwrapped", env), "mission", None)
    return str(mission) if mission else ""


class Session:
    def __init__(self, study: Study, db: TrialDB, participant: str):
        self.study, self.db, self.participant = study, db, participant
        db.ensure_participant(participant)
        self.episode_index = db.trials_played(participant)
        self.stepper: EpisodeStepper | None = None
        self.trial: int | None = None
        self.person = PersonExpert()
        self.session_id: str | None = None  # the open session (connection), None while none is
        self._start = asyncio.Event()
        self._answer: asyncio.Future | None = None  # set while a help request waits for its key
        self._shown_at = 0.0

    @property
    def connected(self) -> bool:
        return self.session_id is not None

    def open(self) -> str:
        """Open a session for a new connection: its fresh id."""
        self.session_id = secrets.token_urlsafe(16)
        return self.session_id

    def close(self) -> None:
        """The connection went: its session is closed for good."""
        self.session_id = None

    # ------------------------------------------------------------------ messages from the page
    def handle(self, msg) -> None:
        """Act on a checked message (``Start`` or ``Key``), or raise :class:`Refused`."""
        if isinstance(msg, (Start, Key)) and (
            self.session_id is None or not hmac.compare_digest(msg.session.encode(), self.session_id.encode())
        ):
            raise Refused("closed_session", "that message is of a closed session; reload the page")
        if isinstance(msg, Start):
            if self.stepper is not None:
                raise Refused("in_episode", "an episode is already under way")
            if self.episode_index >= len(self.study.episodes):
                raise Refused("finished", "every episode of this study has been played")
            self._start.set()
            return
        if isinstance(msg, Key):
            if self._answer is None or self._answer.done():
                raise Refused("not_asked", "no help was asked for: keys count only while the border is red")
            if msg.trial != self.trial or msg.t != self.stepper.t:
                raise Refused(
                    "stale",
                    f"that key answers step {msg.t} of trial {msg.trial}; help is asked "
                    f"at step {self.stepper.t} of trial {self.trial}",
                )
            action = self.study.keys.get(msg.key.lower())
            if action is None:
                raise Refused(
                    "unknown_key",
                    f"key {msg.key!r} is no action; use "
                    + ", ".join(f"{'/'.join(h['keys'])} {h['action']}" for h in self.study.keys_help),
                )
            self._answer.set_result((action, msg.client_ms))
            return
        raise Refused("joined", "already joined")

    # ------------------------------------------------------------------ the episode loop
    def status(self) -> dict:
        return {
            "type": "joined",
            "participant": self.participant,
            "session": self.session_id,
            "episode_index": self.episode_index,
            "episodes": len(self.study.episodes),
            "keys": self.study.keys_help,
            "actions": list(self.study.action_names),
            "key_names": sorted(self.study.keys),
        }

    def frame(self) -> dict:
        s = self.stepper
        ego, topdown = views(s.env)
        return {
            "type": "frame",
            "trial": self.trial,
            "t": s.t,
            "episode_index": self.episode_index,
            "episodes": len(self.study.episodes),
            "asking": s.expert_acts,
            "target": _target(s.env),
            "ego": png_data_url(ego),
            "map": png_data_url(topdown),
        }

    async def drive(self, send: Send) -> None:
        """Play the participant's episodes until they are all played (or the connection goes)."""
        while True:
            if self.stepper is None:
                if self.episode_index >= len(self.study.episodes):
                    await send({"type": "finished", "episodes": len(self.study.episodes)})
                    return
                self._start.clear()
                await send(
                    {"type": "ready", "episode_index": self.episode_index, "episodes": len(self.study.episodes)}
                )
                await self._start.wait()
                await self._begin()
            await send(self.frame())
            response = client_ms = None
            if self.stepper.expert_acts:
                self._answer = asyncio.get_running_loop().create_future()
                self._shown_at = time.monotonic()
                action, client_ms = await self._answer
                response = time.monotonic() - self._shown_at
                self._answer = None
                self.person.answer(action)
            elif self.study.step_delay > 0:
                await asyncio.sleep(self.study.step_delay)
            done = self._take_step(response, client_ms)  # no await: executed and recorded together
            if done is not None:
                await send(done)

    async def _begin(self) -> None:
        k = self.episode_index
        expert_metrics = await asyncio.to_thread(self.study.algorithmic, k)
        stepper = self.study.stepper(k, self.person)
        episode_id, scene = _episode_id(self.study.episodes[k])
        st = self.study
        self.trial = self.db.start_trial(
            participant=self.participant,
            episode_index=k,
            task=st.task.name,
            split=st.split,
            scene=scene,
            episode_id=episode_id,
            episode_ref=st.episode_refs[k],
            seed=st.seed + k,
            reward_config=st.reward_config,
            max_help=st.max_help,
            policy=st.policy_path,
            policy_checksum=st.policy_checksum,
            agent=st.agent_path,
            agent_checksum=st.agent_checksum,
            expert_metrics=expert_metrics,
        )
        self.stepper = stepper

    def _take_step(self, response: float | None, client_ms: float | None) -> dict | None:
        record = self.stepper.step()
        self.db.record_step(self.trial, record, self.study.action_names[record.action], response, client_ms)
        if record.metrics is None:
            return None
        m = record.metrics
        self.stepper = None
        self.episode_index += 1
        return {
            "type": "episode_end",
            "trial": self.trial,
            "success": m["success"],
            "spl": m["spl"],
            "steps": int(m["episode_length"]),
            "expert_proportion": m["expert_proportion"],
            "episode_index": self.episode_index - 1,
            "episodes": len(self.study.episodes),
        }

    def abort(self, reason: str) -> None:
        """Record a clean abort of the episode under way (the server is stopping)."""
        if self.stepper is not None and self.trial is not None:
            self.db.abort_trial(self.trial, reason)
            self.stepper = None
            self.episode_index += 1


__all__ = ["Session", "Study"]
