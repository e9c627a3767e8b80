"""A study page with participants' tokens (as beyond loopback), in a real browser (Debian's
chromium through Playwright, as in ``test_human_browser.py``): a participant's own link plays their
episode; no token, a wrong token, another participant's token and a replayed closed session are
refused, logged with the client's address and never the token; tokens reach neither the DB nor
``human report``."""

from __future__ import annotations

import logging
import secrets

import pytest

from ask4help.human.access import Participants

from human_server import LiveServer, chromium, make_study

pytestmark = [pytest.mark.slow, pytest.mark.timeout(240)]

KEYS = {"w": "ArrowUp", "a": "a", "d": "ArrowRight", "e": "e"}
NAMES = ("ann", "bob", "cy")

# a raw WebSocket from inside a page of the server (the browser's own origin): joins with `token`
# (and `participant`), then, at the first help request, answers it with the session ids given in
# turn (``[session, key]`` pairs; "new": its own), each awaiting its reply; returns every message
# it received
RAW_WS = """async ([join, sessions, wantFrame]) => {
  const ws = new WebSocket(`ws://${location.host}/ws`);
  const queue = [], got = [];
  let waiting = null;
  ws.onmessage = (ev) => { const m = JSON.parse(ev.data); got.push(m);
                           if (waiting) { const w = waiting; waiting = null; w(m); } else queue.push(m); };
  ws.onclose = (ev) => { const m = {type: "closed", code: ev.code}; got.push(m);
                         if (waiting) { const w = waiting; waiting = null; w(m); } else queue.push(m); };
  const recv = () => queue.length ? Promise.resolve(queue.shift()) : new Promise((r) => { waiting = r; });
  await new Promise((r) => { ws.onopen = r; });
  ws.send(JSON.stringify(Object.assign({type: "join"}, join)));
  let m = await recv();
  if (m.type !== "joined") { if (m.type !== "closed") await recv(); return got; }
  if (!wantFrame) { ws.close(); return got; }
  while (m.type !== "frame" || !m.asking) m = await recv();
  for (const [s, key] of sessions) {
    ws.send(JSON.stringify({type: "key", key, trial: m.trial, t: m.t, session: s === "new" ? got[0].session : s}));
    await recv();
  }
  ws.close();
  return got;
}"""


@pytest.fixture(scope="module")
def people():
    return Participants(tuple((name, secrets.token_urlsafe(24)) for name in NAMES), "participants.txt")


@pytest.fixture(scope="module")
def live(tmp_path_factory, people):
    study = make_study(1, step_delay=0.02)
    with LiveServer(study, tmp_path_factory.mktemp("access") / "trials.sqlite", participants=people) as server:
        yield server


@pytest.fixture(scope="module")
def browser():
    path = chromium()
    if path is None:
        pytest.skip(
            "SKIPPED: no Chromium: install Debian's chromium package (make test does: apt-get install -y "
            "chromium) to run the real-browser tests of ask4help human serve"
        )
    from playwright.sync_api import sync_playwright

    with sync_playwright() as pw:
        b = pw.chromium.launch(
            executable_path=path, headless=True, args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"]
        )
        yield b
        b.close()


def _token(people, name):
    return dict(people.entries)[name]


def _error_shown(page, words: str) -> str:
    page.wait_for_function(
        "(w) => document.getElementById('error').textContent.includes(w)", arg=words, timeout=30_000
    )
    return page.inner_text("#error")


def _refusals(caplog) -> list[str]:
    return [r.getMessage() for r in caplog.records if r.name == "ask4help.human" and r.levelno >= logging.WARNING]


@pytest.fixture(scope="module")
def ann_played(live, browser, people):
    """ann opens her own link and plays her episode like the shortest-path expert."""
    page = browser.new_page()
    try:
        page.goto(f"{live.url}/#token={_token(people, 'ann')}")
        page.wait_for_selector("#start:not([hidden])")
        seen = {
            "who": page.inner_text("#who"),
            "form_hidden": page.is_hidden("#join"),
            "trials_href": page.get_attribute("#trials-link", "href"),
        }
        page.keyboard.press("Enter")
        answered: set[str] = set()
        while True:
            state = page.wait_for_function(
                """(answered) => {
                    if (document.getElementById('message').textContent.includes('All 1 episodes are done'))
                        return 'done';
                    const log = window.ask4helpLog, e = log[log.length - 1];
                    if (e && e.asking && !answered.includes(e.trial + ':' + e.t)) return e.trial + ':' + e.t;
                    return false;
                }""",
                arg=sorted(answered),
                timeout=60_000,
            ).json_value()
            if state == "done":
                break
            page.keyboard.press(KEYS[live.expert_key("ann")])
            answered.add(state)
        seen["answered"] = answered
        with page.expect_navigation():
            page.click("#trials-link")
        seen["trials_page"] = page.content()
        gif_href = page.get_attribute("table.trials a", "href")
        gif = page.goto(f"{live.url}{gif_href}")
        seen["gif"] = (gif.status, gif.headers.get("content-type"), len(gif.body()))
    finally:
        page.close()
    (trial,) = [t for t in live.db.trials() if t["participant"] == "ann"]
    return {**seen, "trial": trial, "gif_href": gif_href}


def test_a_participant_plays_by_their_own_link(ann_played, live, people, run_cli):
    trial = ann_played["trial"]
    assert ann_played["who"] == "ann" and ann_played["form_hidden"]  # the link joins: no id to type
    assert trial["status"] == "complete" and trial["metrics"] == trial["expert_metrics"] and ann_played["answered"]
    assert ann_played["trials_href"] == f"/trials?token={_token(people, 'ann')}"
    assert f"/trials/{trial['id']}.gif?token=" in ann_played["trials_page"] and "complete" in ann_played["trials_page"]
    assert ann_played["gif"][:2] == (200, "image/gif") and ann_played["gif"][2] > 1000
    # the trials record the name, never the token: not in the DB's files, not in the report
    stored = b"".join(p.read_bytes() for p in live.db.path.parent.iterdir() if p.name.startswith("trials.sqlite"))
    assert b"ann" in stored
    code, out, err = run_cli("human", "report", "--db", str(live.db.path))
    code_json, out_json, _ = run_cli("human", "report", "--db", str(live.db.path), "--json")
    assert code == code_json == 0, err
    assert "ann" in out
    for _, token in people.entries:
        assert token.encode() not in stored and token not in out + out_json


def test_no_token_is_refused_and_logged(live, browser, caplog):
    caplog.set_level(logging.WARNING, logger="ask4help.human")
    page = browser.new_page()
    try:
        page.goto(live.url)  # the bare address: the id form, as on loopback
        page.fill("#participant", "cy")
        page.click("#join-button")
        assert "needs your own link" in _error_shown(page, "needs your own link")
        assert page.is_hidden("#study") and page.evaluate("window.ask4helpSession") is None
        listing = page.goto(f"{live.url}/trials")
        text = listing.text()
        assert listing.status == 403 and "token" in text and "\n" not in text.strip()
        assert page.goto(f"{live.url}/trials/1.gif").status == 403
    finally:
        page.close()
    assert "cy" not in live.state.sessions and "cy" not in {t["participant"] for t in live.db.trials()}
    logged = _refusals(caplog)
    assert any(m.startswith("refused a WebSocket join from 127.0.0.1:") and "token_required" in m for m in logged)
    assert any(m.startswith("refused GET /trials from 127.0.0.1:") and "no token" in m for m in logged), logged


# a token of the right form that no participant has (fixed, so that every xdist worker collects the same ids)
@pytest.mark.parametrize(
    "wrong", ["W" * 32, "short", "q3N8x0Vb7LkR2mTz9YcF1hJd6sWp4AeG"], ids=["wrong", "short", "unknown"]
)
def test_a_wrong_token_is_refused_and_never_logged(wrong, live, browser, people, caplog):
    caplog.set_level(logging.WARNING, logger="ask4help.human")
    page = browser.new_page()
    try:
        page.goto(f"{live.url}/#token={wrong}")
        assert "not a valid token" in _error_shown(page, "not a valid token")
        page.wait_for_timeout(1500)  # a refused page does not reconnect (closed with 1008)
        assert page.is_hidden("#study") and page.evaluate("window.ask4helpSession") is None
        listing = page.goto(f"{live.url}/trials?token={wrong}")
        assert listing.status == 403 and "not a valid token" in listing.text()
    finally:
        page.close()
    logged = _refusals(caplog)
    assert any("refused a WebSocket join from 127.0.0.1:" in m and "bad_token" in m for m in logged), logged
    assert any(m.startswith("refused GET /trials from 127.0.0.1:") and "a wrong token" in m for m in logged)
    assert not any(wrong in m or any(t in m for _, t in people.entries) for m in logged)
    assert set(live.state.sessions) <= set(NAMES) - {"cy"}


def test_another_participants_token_opens_only_their_own_session_and_trials(ann_played, live, browser, people):
    bob = _token(people, "bob")
    ann_trial = ann_played["trial"]["id"]
    page = browser.new_page()
    try:
        page.goto(f"{live.url}/#token={bob}")
        page.wait_for_selector("#start:not([hidden])")
        assert page.inner_text("#who") == "bob" and page.inner_text("#episode") == "1 of 1"  # not ann's place
        # bob's token claiming ann's id (from this page's origin): refused, closed
        other = browser.new_page()
        try:
            other.goto(f"{live.url}/trials?token={bob}")
            assert other.locator(f"a[href^='/trials/{ann_trial}.gif']").count() == 0
            assert "ann" not in other.locator("table.trials td").all_inner_texts()
            got = other.evaluate(RAW_WS, [{"participant": "ann", "token": bob}, [], False])
            assert (
                got[0]["type"] == "error"
                and got[0]["code"] == "not_yours"
                and got[-1] == {"type": "closed", "code": 1008}
            )
            assert other.goto(f"{live.url}/trials/{ann_trial}.gif?token={bob}").status == 404  # as if none
            assert other.goto(f"{live.url}{ann_played['gif_href']}").status == 200  # ann's own link still works
        finally:
            other.close()
    finally:
        page.close()
    assert not [t for t in live.db.trials() if t["participant"] == "bob" and t["status"] == "complete"]


def test_a_closed_session_cannot_be_replayed(live, browser, people):
    """bob's tab closes at a help request; a key naming that closed session, sent on a new
    connection for the same request (shown again), is refused and records nothing; the new
    session's key is taken."""
    bob = _token(people, "bob")
    page = browser.new_page()
    try:
        page.goto(f"{live.url}/#token={bob}")
        page.wait_for_selector("#start:not([hidden])")
        page.keyboard.press("Enter")
        asked = page.wait_for_function(
            """() => { const log = window.ask4helpLog, e = log[log.length - 1];
                                          return e && e.asking ? [e.trial, e.t] : false; }""",
            timeout=60_000,
        ).json_value()
        old = page.evaluate("window.ask4helpSession")
    finally:
        page.close()
    trial, t = asked
    session = live.state.sessions["bob"]
    page = browser.new_page()
    try:
        page.wait_for_timeout(200)
        for _ in range(100):
            if not session.connected:
                break
            page.wait_for_timeout(100)
        page.goto(f"{live.url}/trials?token={bob}")
        got = page.evaluate(RAW_WS, [{"token": bob}, [[old, "a"], ["new", "w"]], True])
    finally:
        page.close()
    joined = got[0]
    assert joined["type"] == "joined" and joined["participant"] == "bob" and joined["session"] != old
    frames = [m for m in got if m["type"] == "frame"]
    assert (frames[0]["trial"], frames[0]["t"], frames[0]["asking"]) == (trial, t, True)  # the request again
    errors = [m for m in got if m["type"] == "error"]
    assert [e["code"] for e in errors] == ["closed_session"]
    steps = live.db.steps(trial)  # the old session's RotateLeft was not taken: the new one's MoveAhead was
    assert len(steps) > t and steps[t]["who"] == "expert" and steps[t]["action_name"] == "MoveAhead"
    after = got[got.index(errors[0]) + 1]
    assert after["type"] == "episode_end" or (after["type"] == "frame" and after["t"] == t + 1)
