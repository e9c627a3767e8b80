"""The ASGI app of ``ask4help human serve`` (Starlette; uvicorn serves it).

Routes: ``/`` the participant's page, ``/static/*`` its script and style, ``/ws`` the WebSocket
a page plays over (see ``protocol.py`` for what it may send), ``/trials`` the recorded trials and
``/trials/{id}.gif`` a trial's replay, rendered in memory from its recorded actions (nothing is
written to disk).

A WebSocket is refused (closed with code 1008 after a one-line ``error`` message) when its
``Origin`` is another site than the server (a web page elsewhere must not drive a participant's
session), when the server already has ``max_connections`` pages open, or when its participant
already plays in another tab; the open tab is not disturbed. A page that sends more than
``MAX_REFUSALS`` refused messages is disconnected.

With participants' tokens (``access.py``) the WebSocket's ``join`` needs a valid token, and
``/trials`` and the replays need ``?token=TOKEN``: without one, or with a wrong one, the reply is a
one-line refusal (the WebSocket is then closed, 1008; HTTP answers 403), logged with the client's
address and never the token. A token's participant plays only their own session and sees only
their own trials (another's replay is 404, as a trial that does not exist).
"""

from __future__ import annotations

import asyncio
import html
import logging
from contextlib import asynccontextmanager
from importlib import resources
from urllib.parse import quote, urlsplit

from starlette.applications import Starlette
from starlette.responses import HTMLResponse, PlainTextResponse, Response
from starlette.routing import Mount, Route, WebSocketRoute
from starlette.staticfiles import StaticFiles
from starlette.websockets import WebSocket, WebSocketDisconnect

from ask4help.human.access import Participants
from ask4help.human.db import TrialDB
from ask4help.human.protocol import Join, Refused, parse_message
from ask4help.human.session import Session, Study

log = logging.getLogger("ask4help.human")
MAX_REFUSALS = 50
JOIN_TIMEOUT_S = 300.0
ACCESS_REFUSALS = ("token_required", "bad_token", "not_yours", "no_tokens")  # a join refused: close, log
HEADERS = {"Referrer-Policy": "no-referrer", "Cache-Control": "no-store"}


class Server:
    """The state the routes share: the study, the DB, who may play (None: anyone with an id) and
    the participants' sessions."""

    def __init__(self, study: Study, db: TrialDB, max_connections: int = 32, participants: Participants | None = None):
        self.study, self.db, self.max_connections = study, db, max_connections
        self.participants = participants
        self.sessions: dict[str, Session] = {}
        self.connections = 0

    def joiner(self, msg: Join) -> str:
        """The participant a ``join`` message opens a session of, or :class:`Refused`."""
        if self.participants is None:
            if msg.participant is None:
                raise Refused(
                    "no_tokens",
                    "this server takes a participant id, not a token: open the page "
                    "without the token and enter your id",
                )
            return msg.participant
        if msg.token is None:
            raise Refused("token_required", "this study needs your own link (with its token): ask the experimenter")
        name = self.participants.who(msg.token)
        if name is None:
            raise Refused("bad_token", "not a valid token: open your own link again")
        if msg.participant is not None and msg.participant != name:
            raise Refused("not_yours", "that token is not this participant's")
        return name

    def session(self, participant: str) -> Session:
        if participant not in self.sessions:
            self.sessions[participant] = Session(self.study, self.db, participant)
        return self.sessions[participant]

    def stop(self) -> None:
        for s in self.sessions.values():
            s.abort("server stopped mid-episode")


def _static_dir() -> str:
    return str(resources.files("ask4help.human") / "static")


def _origin_ok(ws: WebSocket) -> bool:
    origin = ws.headers.get("origin")
    if origin is None:  # not a browser (a script, a test client): nothing to forge
        return True
    return urlsplit(origin).netloc.lower() == (ws.headers.get("host") or "").lower()


def _client(conn) -> str:
    return f"{conn.client.host}:{conn.client.port}" if conn.client else "an unknown client"


def _reader(request) -> tuple[str | None, Response | None]:
    """Whose trials the request may read (None: everyone's, on an open server), or its refusal."""
    server: Server = request.app.state.server
    if server.participants is None:
        return None, None
    token = request.query_params.get("token")
    name = server.participants.who(token)
    if name is not None:
        return name, None
    why = "no token" if not token else "a wrong token"
    log.warning("refused %s %s from %s: %s", request.method, request.url.path, _client(request), why)
    text = (
        "this study's trials need your link's token: /trials?token=TOKEN"
        if not token
        else "not a valid token: open your own link again"
    )
    return None, PlainTextResponse(text, status_code=403, headers=HEADERS)


async def _page(request):
    return HTMLResponse(
        (resources.files("ask4help.human") / "static" / "index.html").read_text("utf-8"), headers=HEADERS
    )


async def _trials(request):
    server: Server = request.app.state.server
    reader, refused = _reader(request)
    if refused is not None:
        return refused
    rows = [r for r in server.db.trials() if reader is None or r["participant"] == reader]
    suffix = "" if reader is None else "?token=" + quote(request.query_params["token"], safe="")
    body = [
        "<!doctype html><meta charset='utf-8'><title>ask4help trials</title>",
        "<link rel='stylesheet' href='/static/page.css'><h1>Recorded trials</h1>",
        "<p>Each replay shows the egocentric view and the map; the person's (the expert's) steps are "
        "framed red.</p><table class='trials'><tr><th>trial</th><th>participant</th><th>episode</th>"
        "<th>status</th><th>success</th><th>SPL</th><th>steps</th><th>expert proportion</th><th>replay</th></tr>",
    ]
    for r in rows:
        status = r["status"] + (f" ({r['abort_reason']})" if r["abort_reason"] else "")
        cells = [
            r["id"],
            r["participant"],
            r["episode_id"],
            status,
            *(
                "" if r[k] is None else f"{r[k]:.3f}"
                for k in ("success", "spl", "episode_length", "expert_proportion")
            ),
        ]
        link = f"<a href='/trials/{int(r['id'])}.gif{html.escape(suffix)}'>GIF</a>"
        body.append("<tr>" + "".join(f"<td>{html.escape(str(c))}</td>" for c in cells) + f"<td>{link}</td></tr>")
    body.append("</table>")
    return HTMLResponse("\n".join(body), headers=HEADERS)


async def _trial_gif(request):
    from ask4help.human.replay_trials import trial_gif

    server: Server = request.app.state.server
    reader, refused = _reader(request)
    if refused is not None:
        return refused
    try:
        trial = int(request.path_params["trial"])
    except ValueError:
        return PlainTextResponse("no such trial", status_code=404, headers=HEADERS)
    row = server.db.trial(trial)
    if row is None or (reader is not None and row["participant"] != reader):  # another's: as if there were none
        return PlainTextResponse("no such trial", status_code=404, headers=HEADERS)
    data = await asyncio.to_thread(trial_gif, server.study.task, row, server.db.steps(trial))
    return Response(data, media_type="image/gif", headers=HEADERS)


async def _ws(ws: WebSocket):
    server: Server = ws.app.state.server
    await ws.accept()
    lock = asyncio.Lock()

    async def send(message: dict) -> None:
        async with lock:
            await ws.send_json(message)

    async def refuse_and_close(err: Refused) -> None:
        await send(err.reply())
        await ws.close(code=1008)

    if not _origin_ok(ws):
        await refuse_and_close(Refused("origin", "this page may only be opened from the server's own address"))
        return
    if server.connections >= server.max_connections:
        await refuse_and_close(Refused("full", f"the server already has {server.max_connections} pages open"))
        return
    server.connections += 1
    session: Session | None = None
    driver: asyncio.Task | None = None
    refusals = 0
    try:
        while True:
            try:
                raw = await asyncio.wait_for(ws.receive(), JOIN_TIMEOUT_S) if session is None else await ws.receive()
            except TimeoutError:
                await refuse_and_close(Refused("timeout", "no join message"))
                return
            if raw["type"] == "websocket.disconnect":
                return
            try:
                msg = parse_message(raw)
                if session is None:
                    if not isinstance(msg, Join):
                        raise Refused("not_joined", "send a join message with a participant id first")
                    candidate = server.session(server.joiner(msg))
                    if candidate.connected:
                        await refuse_and_close(
                            Refused(
                                "already_connected",
                                f"participant {candidate.participant} is already playing in another tab or window",
                            )
                        )
                        return
                    session = candidate
                    session.open()
                    log.info("participant %s joined from %s", session.participant, _client(ws))
                    await send(session.status())
                    driver = asyncio.create_task(_drive(session, send, ws))
                elif isinstance(msg, Join):
                    raise Refused("joined", f"already joined as {session.participant}")
                else:
                    session.handle(msg)
            except Refused as err:
                if session is None and err.code in ACCESS_REFUSALS:
                    log.warning("refused a WebSocket join from %s: %s", _client(ws), err.code)
                    await refuse_and_close(err)
                    return
                refusals += 1
                await send(err.reply())
                if refusals >= MAX_REFUSALS:
                    await ws.close(code=1008)
                    return
    except WebSocketDisconnect:
        return
    finally:
        server.connections -= 1
        if driver is not None:
            driver.cancel()
            try:
                await driver
            except (asyncio.CancelledError, Exception):  # noqa: BLE001 - logged in _drive
                pass
        if session is not None:
            session.close()


async def _drive(session: Session, send, ws: WebSocket) -> None:
    try:
        await session.drive(send)
    except asyncio.CancelledError:
        raise
    except (WebSocketDisconnect, RuntimeError, ConnectionError) as e:  # the page went while we sent to it
        log.info("participant %s: connection lost (%s)", session.participant, e)
    except Exception:  # a bug: say so on the page, keep the server up
        log.exception("participant %s: session failed", session.participant)
        try:
            await send({"type": "error", "code": "server", "message": "the server failed on this session"})
            await ws.close(code=1011)
        except Exception:  # noqa: BLE001
            pass


def create_app(
    study: Study, db: TrialDB, max_connections: int = 32, participants: Participants | None = None
) -> Starlette:
    """The app for ``study``, recording into ``db``; ``participants``: who may play, by token (None:
    anyone with an id). Trials left running in the DB (a crash) are aborted when it starts; the
    ones under way are aborted when it stops."""
    server = Server(study, db, max_connections, participants)

    @asynccontextmanager
    async def lifespan(app):
        n = db.abort_running("server restarted before the episode ended")
        if n:
            log.warning("aborted %d trial(s) left running by a previous server", n)
        yield
        server.stop()

    app = Starlette(
        routes=[
            Route("/", _page),
            Route("/trials", _trials),
            Route("/trials/{trial}.gif", _trial_gif),
            WebSocketRoute("/ws", _ws),
            Mount("/static", StaticFiles(directory=_static_dir()), name="static"),
        ],
        lifespan=lifespan,
    )
    app.state.server = server
    return app


__all__ = ["MAX_REFUSALS", "Server", "create_app"]
