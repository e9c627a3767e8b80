"""A real browser plays an episode as the expert: headless Chromium from Debian's ``chromium``
package, driven by Playwright (Playwright's own browser download is not used: ``make test``
installs the Debian package when it is missing). Skipped, with the reason, only where no
Chromium can be found."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from human_server import LiveServer, chromium, make_study

pytestmark = [pytest.mark.slow, pytest.mark.timeout(180)]

RED = "rgb(220, 20, 20)"
KEYS = {"w": "ArrowUp", "a": "a", "d": "ArrowRight", "e": "e"}  # arrows and letters both


def test_a_person_in_a_real_browser_plays_an_episode_as_the_expert(tmp_path):
    browser_path = chromium()
    if browser_path is None:
        pytest.skip(
            "SKIPPED: no Chromium: install Debian's chromium package (make test does: apt-get install -y "
            "chromium) to run the real-browser test of ask4help human serve"
        )
    from playwright.sync_api import sync_playwright

    study = make_study(1, step_delay=0.02)
    shot = tmp_path / "human_page.png"
    with LiveServer(study, tmp_path / "trials.sqlite") as live, sync_playwright() as pw:
        browser = pw.chromium.launch(
            executable_path=browser_path,
            headless=True,
            args=["--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage"],
        )
        try:
            page = browser.new_page(viewport={"width": 1000, "height": 720})
            page.goto(live.url)
            page.fill("#participant", "browser-1")
            page.click("#join-button")
            page.wait_for_selector("#start:not([hidden])")
            page.keyboard.press("Enter")  # starts the episode
            answered: set[tuple[int, int]] = set()
            while True:
                state = page.wait_for_function(
                    """(answered) => {
                        if (document.getElementById('message').textContent.includes('All 1 episodes are done'))
                            return 'done';
                        const log = window.ask4helpLog, e = log[log.length - 1];
                        if (e && e.asking && !answered.includes(e.trial + ':' + e.t)) return e.trial + ':' + e.t;
                        return false;
                    }""",
                    arg=[f"{a}:{b}" for a, b in answered],
                    timeout=60_000,
                ).json_value()
                if state == "done":
                    break
                trial, t = map(int, state.split(":"))
                assert "asking" in page.get_attribute("#view", "class")
                if not shot.exists():
                    page.wait_for_function("document.getElementById('ego').complete")
                    page.screenshot(path=str(shot))
                    box = page.locator("#view").bounding_box()
                    from PIL import Image

                    image = Image.open(shot).convert("RGB")
                    assert image.getpixel((int(box["x"]) + 3, int(box["y"] + box["height"] / 2))) == (220, 20, 20)
                page.keyboard.press(KEYS[live.expert_key("browser-1")])
                answered.add((trial, t))
            log = page.evaluate("window.ask4helpLog")
            text = page.inner_text("body")
        finally:
            browser.close()
        (trial,) = live.db.trials()
        steps = live.db.steps(trial["id"])
    assert trial["status"] == "complete" and trial["participant"] == "browser-1"
    assert "Target: find the" in text and "Episode 1 of 1" in text
    # the page drew every step once, the red border exactly on the steps the policy asked
    drawn = [(e["trial"], e["t"], e["border"] == RED) for e in log]
    assert drawn == [(trial["id"], s["t"], bool(s["asked"])) for s in steps]
    assert [s["who"] == "expert" for s in steps] == [bool(s["asked"]) for s in steps]
    assert {(trial["id"], s["t"]) for s in steps if s["who"] == "expert"} == answered and answered
    expert_steps = [s for s in steps if s["who"] == "expert"]
    assert all(s["client_response_ms"] is not None and s["response_s"] > 0 for s in expert_steps)
    assert trial["metrics"] == trial["expert_metrics"]  # answered like the shortest-path expert
    assert shot.stat().st_size > 10_000
    keep = os.environ.get("ASK4HELP_KEEP_SCREENSHOT")
    if keep:
        Path(keep).write_bytes(shot.read_bytes())
