"""``ask4help human serve`` over real WebSockets against a real uvicorn server: several
participants at once, untrusted messages, a tab closed mid-episode, a server stopped mid-episode."""

from __future__ import annotations

import asyncio
import json

import pytest
import websockets

from human_server import REWARD_CONFIG, LiveServer, play, two_episode_study

pytestmark = [pytest.mark.slow, pytest.mark.timeout(120)]


@pytest.fixture(scope="module")
def study():
    return two_episode_study()


def _check_trial_steps(db, trial: dict) -> list[dict]:
    steps = db.steps(trial["id"])
    assert [s["t"] for s in steps] == list(range(len(steps))), "steps lost or out of order"
    m = trial["metrics"]
    assert len(steps) == m["episode_length"]
    assert sum(s["who"] == "expert" for s in steps) == m["expert_actions"]
    assert all(s["response_s"] is not None and s["response_s"] >= 0 for s in steps if s["who"] == "expert")
    assert all(s["response_s"] is None for s in steps if s["who"] == "agent")
    return steps


def test_eight_participants_at_once_lose_and_mix_up_no_step(study, tmp_path):
    """8 participants play both episodes at the same time; 4 answer like the shortest-path expert,
    4 turn right (ArrowRight) at a trial's first help request. Every trial is complete; each trial's steps
    are exactly the frames
    its own page saw (help asked exactly where the page showed the border); the expert-like
    participants reproduce the algorithmic expert's recorded run exactly, which a single lost,
    reordered or crossed step would break."""
    db_path = tmp_path / "trials.sqlite"
    with LiveServer(study, db_path) as live:
        turned: set[int] = set()

        def turner(lv, p, frame):  # turns right at a trial's first help request, then answers like the expert
            if frame["trial"] in turned:
                return lv.expert_key(p)
            turned.add(frame["trial"])
            return "ArrowRight"

        async def everyone():
            return await asyncio.gather(*(play(live, f"p{i}", None if i < 4 else turner) for i in range(8)))

        seen = asyncio.run(everyone())
        trials = live.db.trials()
        assert len(trials) == 16 and all(t["status"] == "complete" for t in trials)
        for i, s in enumerate(seen):
            assert s["finished"] and not s["errors"] and len(s["ends"]) == 2
            mine = [t for t in trials if t["participant"] == f"p{i}"]
            assert [t["episode_index"] for t in mine] == [0, 1]
            for trial in mine:
                steps = _check_trial_steps(live.db, trial)
                frames = [(t, asking) for tr, t, asking in s["frames"] if tr == trial["id"]]
                assert frames == [(st["t"], st["who"] == "expert") for st in steps]
                assert all(st["asked"] == (st["who"] == "expert") for st in steps)  # no budget: asked = expert acted
                assert trial["reward_config"] == REWARD_CONFIG and trial["seed"] == trial["episode_index"]
                if i < 4:
                    assert trial["metrics"] == trial["expert_metrics"]
        assert any(t["metrics"] != t["expert_metrics"] for t in trials if t["participant"] >= "p4")
        assert sum(t["metrics"]["expert_actions"] for t in trials) > 0
    assert {p.name for p in tmp_path.iterdir()} <= {"trials.sqlite", "trials.sqlite-wal", "trials.sqlite-shm"}


async def _recv(ws, kind=None):
    while True:
        msg = json.loads(await asyncio.wait_for(ws.recv(), 30))
        if kind is None or msg["type"] == kind or msg["type"] == "error":
            return msg


def test_untrusted_messages_are_refused_and_change_nothing(study, tmp_path):
    with LiveServer(study, tmp_path / "trials.sqlite") as live:

        async def scenario():
            async with websockets.connect(live.ws_url) as ws:

                async def refused(payload, code):
                    await (ws.send(payload) if isinstance(payload, (str, bytes)) else ws.send(json.dumps(payload)))
                    msg = await _recv(ws)
                    assert msg["type"] == "error" and msg["code"] == code, (payload, msg)

                await refused("{nope", "malformed")
                await refused({"type": "start", "session": "s"}, "not_joined")
                await refused({"type": "join", "participant": "../../etc/passwd"}, "bad_participant")
                await refused({"type": "join", "participant": "x" * 33}, "bad_participant")
                await refused({"type": "join", "participant": "p1", "admin": True}, "malformed")
                async with websockets.connect(live.ws_url) as tab0:  # no id (a token): refused, closed
                    await tab0.send(json.dumps({"type": "join", "token": "t" * 20}))
                    assert json.loads(await tab0.recv())["code"] == "no_tokens"
                    with pytest.raises(websockets.ConnectionClosed):
                        await tab0.recv()
                await ws.send(json.dumps({"type": "join", "participant": "p1"}))
                joined = await _recv(ws, "joined")
                assert joined["participant"] == "p1"
                sid = joined["session"]
                assert (await _recv(ws, "ready"))["episode_index"] == 0
                await refused(b"\x00\x01", "binary")
                await refused(json.dumps({"type": "start", "session": sid, "pad": "x" * 5000}), "too_large")
                await refused({"type": "fly"}, "malformed")
                await refused([1, 2], "malformed")
                await refused({"type": "key", "key": "w", "trial": 1, "t": 0, "session": sid}, "not_asked")
                await refused({"type": "start"}, "malformed")  # no session named
                await refused({"type": "start", "session": "an-old-session"}, "closed_session")
                await refused({"type": "join", "participant": "p2"}, "joined")
                await ws.send(json.dumps({"type": "start", "session": sid}))
                while True:  # the agent's own steps: keys are refused until help is asked
                    frame = await _recv(ws, "frame")
                    if frame["asking"]:
                        break
                trial, t = frame["trial"], frame["t"]
                await refused({"type": "key", "key": "q", "trial": trial, "t": t, "session": sid}, "unknown_key")
                await refused({"type": "key", "key": "w", "trial": trial, "t": t + 1, "session": sid}, "stale")
                await refused({"type": "key", "key": "w", "trial": trial + 99, "t": t, "session": sid}, "stale")
                await refused({"type": "key", "key": "w", "trial": trial, "t": -1, "session": sid}, "malformed")
                await refused(
                    {"type": "key", "key": "w", "trial": trial, "t": t, "client_ms": -5, "session": sid}, "malformed"
                )
                await refused({"type": "start", "session": sid}, "in_episode")
                await refused(
                    {"type": "key", "key": "w", "trial": trial, "t": t, "session": sid + "x"}, "closed_session"
                )
                assert len(live.db.steps(trial)) == t  # nothing refused was recorded, the request still open
                # a second tab for the same participant is refused; this one is not disturbed
                async with websockets.connect(live.ws_url) as tab2:
                    await tab2.send(json.dumps({"type": "join", "participant": "p1"}))
                    msg = json.loads(await tab2.recv())
                    assert msg["code"] == "already_connected"
                    with pytest.raises(websockets.ConnectionClosed) as closed:
                        await tab2.recv()
                    assert closed.value.rcvd.code == 1008
                key = live.expert_key("p1")
                await ws.send(
                    json.dumps(
                        {"type": "key", "key": key.upper(), "trial": trial, "t": t, "client_ms": 321.5, "session": sid}
                    )
                )
                nxt = await _recv(ws)
                assert nxt["type"] in ("frame", "episode_end") and (nxt["type"] == "episode_end" or nxt["t"] == t + 1)
                step = live.db.steps(trial)[t]
                assert step["who"] == "expert" and step["client_response_ms"] == 321.5
                assert (
                    step["action_name"] == {"w": "MoveAhead", "a": "RotateLeft", "d": "RotateRight", "e": "End"}[key]
                )
                # a message over the transport limit (64 KiB) ends the connection (close code 1009)
                await ws.send("x" * 70_000)
                with pytest.raises(websockets.ConnectionClosed) as closed:
                    while True:
                        await ws.recv()
                assert closed.value.rcvd is not None and closed.value.rcvd.code == 1009
            # a page from another site may not drive a session
            # (the server refuses it on connect: read the refusal, then the close; sending first would
            # race the close)
            async with websockets.connect(live.ws_url, origin="http://evil.example") as ws:
                assert json.loads(await ws.recv())["code"] == "origin"
                with pytest.raises(websockets.ConnectionClosed) as closed:
                    await ws.send(json.dumps({"type": "join", "participant": "p3"}))
                    await ws.recv()
                assert closed.value.rcvd is not None and closed.value.rcvd.code == 1008
            assert "p3" not in live.state.sessions

        asyncio.run(scenario())
        assert [t["participant"] for t in live.db.trials()] == ["p1"]


def test_closed_tab_resumes_the_episode_and_a_stopped_server_aborts_it(study, tmp_path):
    db_path = tmp_path / "trials.sqlite"
    with LiveServer(study, db_path) as live:
        first = asyncio.run(play(live, "p1", stop_after_steps=3))  # the tab closes at a request from step 3 on
        k = first["stopped_at"]
        (trial,) = live.db.trials()
        assert trial["status"] == "running" and len(live.db.steps(trial["id"])) == k
        again = asyncio.run(play(live, "p1"))  # the page is reopened
        assert again["joined"]["episode_index"] == 0
        assert again["frames"][0][:2] == (trial["id"], k), "the episode did not resume where it was"
        trials = live.db.trials()
        assert len(trials) == 2 and all(t["status"] == "complete" for t in trials)
        steps = _check_trial_steps(live.db, trials[0])
        seen = [f for f in first["frames"] + again["frames"] if f[0] == trials[0]["id"]]
        assert [f[1] for f in seen] == list(range(k + 1)) + list(range(k, len(steps)))
        assert trials[0]["metrics"] == trials[0]["expert_metrics"]  # resuming changed nothing
        k2 = asyncio.run(play(live, "p2", stop_after_steps=2))["stopped_at"]
    # the server stopped with p2 mid-episode: a clean abort, the steps taken kept
    with LiveServer(study, db_path) as live:
        (t2,) = [t for t in live.db.trials() if t["participant"] == "p2"]
        assert t2["status"] == "aborted" and "stopped" in t2["abort_reason"] and len(live.db.steps(t2["id"])) == k2
        # a crash leaves a trial running: the next server aborts it when it starts
        crashed = live.db.start_trial(
            participant="p2",
            episode_index=1,
            task="objectnav",
            split="val",
            scene="val-0",
            episode_id="val-0/2",
            episode_ref={"list_index": 2},
            seed=1,
            reward_config=22,
            policy="x",
            policy_checksum="x",
            agent="x",
            agent_checksum="x",
        )
    with LiveServer(study, db_path) as live:
        assert live.db.trial(crashed)["status"] == "aborted"
        assert "restarted" in live.db.trial(crashed)["abort_reason"]
        done = asyncio.run(play(live, "p2"))
        assert done["joined"]["episode_index"] == 2 and done["finished"] and not done["frames"]


def test_an_episodes_algorithmic_run_is_made_once_for_the_study(study, monkeypatch):
    """Every participant's trial of episode k records the expert's run of k: it is computed once,
    however many trials start at the same time, and each caller gets its own copy."""
    import dataclasses
    from concurrent.futures import ThreadPoolExecutor

    fresh = dataclasses.replace(study)  # a study with nothing run yet
    calls, real = [], type(study)._run_algorithmic
    monkeypatch.setattr(type(study), "_run_algorithmic", lambda self, k: calls.append(k) or real(self, k))
    with ThreadPoolExecutor(4) as pool:
        rows = list(pool.map(fresh.algorithmic, [0, 0, 0, 1]))
    assert sorted(calls) == [0, 1]
    assert rows[0] == rows[1] == rows[2] != rows[3] and rows[0] is not rows[1]
    rows[0]["success"] = -1.0
    assert fresh.algorithmic(0) == rows[1] and sorted(calls) == [0, 1]
