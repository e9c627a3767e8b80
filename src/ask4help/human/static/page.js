// The participant's page: joins over a WebSocket, shows each frame, and answers help requests
// with the keyboard. Every frame drawn is logged in window.ask4helpLog (trial, step, whether the
// red border is on) so a test can check that the border showed exactly where help was asked.
// A participant's own link carries their token in its fragment (#token=...): the page then joins
// with it (no id to type) and the trials link carries it too. Each join gets a session id, which
// the page's start and key messages name.
"use strict";
(() => {
  const $ = (id) => document.getElementById(id);
  const log = (window.ask4helpLog = []);
  const token = new URLSearchParams(location.hash.slice(1)).get("token");
  let ws = null, participant = null, session = null, current = null, shownAt = 0, finished = false, keyNames = [];

  function connect() {
    const scheme = location.protocol === "https:" ? "wss" : "ws";
    ws = new WebSocket(`${scheme}://${location.host}/ws`);
    ws.onopen = () => ws.send(JSON.stringify(token ? { type: "join", token } : { type: "join", participant }));
    ws.onmessage = (ev) => handle(JSON.parse(ev.data));
    ws.onclose = (ev) => {
      if (!finished && ev.code !== 1008) {
        $("error").textContent = "Connection lost: reconnecting...";
        setTimeout(connect, 1000);
      }
    };
  }

  function handle(m) {
    if (m.type === "error") { $("error").textContent = m.message; if (current) current.answered = false; return; }
    $("error").textContent = "";
    if (m.type === "joined") {
      session = window.ask4helpSession = m.session;
      $("join").hidden = true; $("study").hidden = false; $("who").textContent = m.participant; keyNames = m.key_names;
      $("keys").textContent = m.keys.map((k) => `${k.keys.join(" / ")} ${k.action}`).join(", ");
    } else if (m.type === "ready") {
      current = null; setAsking(false);
      $("episode").textContent = `${m.episode_index + 1} of ${m.episodes}`;
      $("start").hidden = false; $("start").focus();
    } else if (m.type === "frame") {
      $("start").hidden = true; $("message").textContent = "";
      $("episode").textContent = `${m.episode_index + 1} of ${m.episodes}`;
      $("step").textContent = m.t; $("target").textContent = m.target || "-";
      const hasView = m.ego !== null;
      $("noview").hidden = hasView; $("ego").hidden = !hasView; $("map").hidden = m.map === null;
      if (hasView) $("ego").src = m.ego;
      if (m.map !== null) $("map").src = m.map;
      current = m; setAsking(m.asking);
      log.push({ trial: m.trial, t: m.t, asking: m.asking,
                 border: getComputedStyle($("view")).borderTopColor });
      if (m.asking) requestAnimationFrame(() => requestAnimationFrame(() => { shownAt = performance.now(); }));
    } else if (m.type === "episode_end") {
      current = null; setAsking(false);
      $("message").textContent = `Episode ${m.episode_index + 1}: ${m.success ? "success" : "failure"} ` +
        `after ${m.steps} steps (you took ${Math.round(m.expert_proportion * 100)}% of them).`;
    } else if (m.type === "finished") {
      finished = true; $("start").hidden = true; setAsking(false);
      $("message").textContent = `All ${m.episodes} episodes are done. Thank you!`;
    }
  }

  function setAsking(on) {
    $("view").classList.toggle("asking", on);
    $("asking").hidden = !on;
  }

  if (token) {
    $("join").hidden = true;
    $("trials-link").href = "/trials?token=" + encodeURIComponent(token);
    connect();
  }
  $("join").addEventListener("submit", (ev) => {
    ev.preventDefault();
    participant = $("participant").value.trim();
    if (!/^[A-Za-z0-9_-]{1,32}$/.test(participant)) {
      $("error").textContent = "A participant id is 1 to 32 letters, digits, _ or -."; return;
    }
    connect();
  });
  $("start").addEventListener("click", () => { ws.send(JSON.stringify({ type: "start", session })); $("start").hidden = true; });
  document.addEventListener("keydown", (ev) => {
    if (!ws || ws.readyState !== WebSocket.OPEN || $("study").hidden) return;
    if (ev.key === "Enter" && !$("start").hidden) { ev.preventDefault(); $("start").click(); return; }
    if (!current || !current.asking || current.answered) return;  // keys count only while help is asked
    if (!keyNames.includes(ev.key.toLowerCase())) { $("error").textContent = `Use ${$("keys").textContent}.`; return; }
    ev.preventDefault();
    const clientMs = shownAt ? Math.max(0, performance.now() - shownAt) : null;
    ws.send(JSON.stringify({ type: "key", key: ev.key, trial: current.trial, t: current.t, client_ms: clientMs, session }));
    current.answered = true;  // the border stays until the next frame: the server may refuse
  });
})();
