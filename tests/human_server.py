"""Shared by the tests of ``ask4help human serve``: the study (shipped agent and policy), a real
uvicorn server on a free localhost port in a thread, and a simulated participant over a real
WebSocket client."""

from __future__ import annotations

import asyncio
import json
import os
import shutil
import threading
import time

import uvicorn
import websockets

from ask4help.experts.shortest_path import ShortestPathExpert
from ask4help.human.app import create_app
from ask4help.human.db import TrialDB

# reward configuration 22 of the shipped policy asks for about a quarter of the steps (its
# calibration): every episode has help requests, and an episode is short
REWARD_CONFIG = 22
KEY_OF_ACTION = {0: "w", 1: "a", 2: "d", 3: "e"}


def chromium() -> str | None:
    """Debian's chromium (or ``$ASK4HELP_CHROMIUM``), for the real-browser tests; None if none."""
    for path in (os.environ.get("ASK4HELP_CHROMIUM"), "/usr/bin/chromium", shutil.which("chromium")):
        if path and os.path.exists(path):
            return path
    return None


def two_episode_study():
    """Two short val episodes (list positions 0 and 2, about 20 steps each with help requests)."""
    import dataclasses

    s = make_study(2)
    full = s.task.episodes("val")
    return dataclasses.replace(s, episodes=[full[0], full[2]], episode_refs=[{"list_index": 0}, {"list_index": 2}])


def make_study(episodes: int = 2, step_delay: float = 0.0):
    from ask4help.evaluation.deploy import DeploymentRule
    from ask4help.help.loading import ModelFiles
    from ask4help.human.study import build_study
    from ask4help.tasks import get_task

    return build_study(
        get_task("objectnav"), "val", ModelFiles(), DeploymentRule(REWARD_CONFIG), episodes, 0, step_delay
    )


class LiveServer:
    """``create_app(study, TrialDB(db), participants=...)`` served by uvicorn on 127.0.0.1:<free
    port> in a thread (``participants``: tokens needed, as beyond loopback)."""

    def __init__(self, study, db_path, max_connections: int = 32, participants=None):
        self.db = TrialDB(db_path)
        self.app = create_app(study, self.db, max_connections, participants)
        self.state = self.app.state.server
        config = uvicorn.Config(
            self.app, host="127.0.0.1", port=0, log_level="warning", ws_max_size=65536, lifespan="on"
        )
        self.server = uvicorn.Server(config)
        self.thread = threading.Thread(target=self.server.run, daemon=True)

    def __enter__(self):
        self.thread.start()
        deadline = time.monotonic() + 20
        while not self.server.started:
            if time.monotonic() > deadline or not self.thread.is_alive():
                raise RuntimeError("the server did not start")
            time.sleep(0.02)
        self.port = self.server.servers[0].sockets[0].getsockname()[1]
        self.url = f"http://127.0.0.1:{self.port}"
        self.ws_url = f"ws://127.0.0.1:{self.port}/ws"
        return self

    def __exit__(self, *exc):
        self.server.should_exit = True
        self.thread.join(20)
        self.db.close()

    def expert_key(self, participant: str) -> str:
        """The key of the shortest-path expert's action at the participant's current state (read
        while the session waits for the answer, so the env stands still)."""
        env = self.state.sessions[participant].stepper.env
        return KEY_OF_ACTION[ShortestPathExpert().act(env)]


async def play(
    live: LiveServer, participant: str, answer=None, stop_after_steps: int | None = None, token: str | None = None
) -> dict:
    """A participant playing every episode over a WebSocket: starts each episode, answers each
    help request with ``answer(live, participant, frame)`` (default: the expert's key). Returns
    what the page saw: frames (trial, t, asking), episode ends, errors. With ``stop_after_steps``
    the tab closes at the first help request from that step on (``stopped_at``: its step), where
    the server is waiting for the person, not stepping the agent on. With ``token`` the join
    carries it."""
    answer = answer or (lambda lv, p, frame: lv.expert_key(p))
    seen = {"frames": [], "ends": [], "errors": [], "joined": None, "finished": False}
    async with websockets.connect(live.ws_url, max_size=2**22) as ws:
        join = {"type": "join", "participant": participant} | ({"token": token} if token else {})
        await ws.send(json.dumps(join))
        session = None
        while True:
            msg = json.loads(await asyncio.wait_for(ws.recv(), 60))
            kind = msg["type"]
            if kind == "joined":
                seen["joined"], session = msg, msg["session"]
            elif kind == "ready":
                await ws.send(json.dumps({"type": "start", "session": session}))
            elif kind == "frame":
                seen["frames"].append((msg["trial"], msg["t"], msg["asking"]))
                if stop_after_steps is not None and msg["t"] >= stop_after_steps and msg["asking"]:
                    seen["stopped_at"] = msg["t"]  # the server waits for this step's key:
                    return seen  # the tab closes mid-episode, with exactly t steps taken
                if msg["asking"]:
                    key = await asyncio.to_thread(answer, live, participant, msg)
                    await ws.send(
                        json.dumps(
                            {"type": "key", "key": key, "trial": msg["trial"], "t": msg["t"], "session": session}
                        )
                    )
            elif kind == "episode_end":
                seen["ends"].append(msg)
            elif kind == "finished":
                seen["finished"] = True
                return seen
            elif kind == "error":
                seen["errors"].append(msg)
                if seen["joined"] is None:  # a join refused: the server closes the connection
                    return seen
