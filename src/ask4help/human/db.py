"""The trials of a human study in one SQLite file: participants, trials and their steps.

Why SQLite in WAL mode with one transaction per step: a crash or a closed tab then loses at most
the step in flight, several participants write at once without blocking the readers (the report,
the trial browser), and a study is one file to copy. The server writes nothing else: the only
other files are SQLite's own ``-wal`` / ``-shm`` beside the DB while it is open.

A trial is ``running`` until its last step is written (in the same transaction as that step, with
its outcome and metrics) or it is ``aborted``: a server that starts finds the trials left running
by a crash and aborts them cleanly (their steps stay for inspection; the report counts only
complete trials).
"""

from __future__ import annotations

import json
import math
import sqlite3
import threading
import time
from pathlib import Path
from typing import Any

from ask4help.errors import Ask4HelpError
from ask4help.evaluation.stepper import StepRecord

SCHEMA_VERSION = 1

_SCHEMA = """
CREATE TABLE IF NOT EXISTS meta (key TEXT PRIMARY KEY, value TEXT NOT NULL);
CREATE TABLE IF NOT EXISTS participants (
    id TEXT PRIMARY KEY,
    created_at REAL NOT NULL
);
CREATE TABLE IF NOT EXISTS trials (
    id INTEGER PRIMARY KEY,
    participant TEXT NOT NULL REFERENCES participants(id),
    episode_index INTEGER NOT NULL,          -- position in the study's episode list
    task TEXT NOT NULL,
    split TEXT NOT NULL,
    scene TEXT,
    episode_id TEXT NOT NULL,                -- the task's episode id (or the drawn seed)
    episode_ref TEXT NOT NULL,               -- JSON: {"list_index": i} in the split's fixed list, or {"seed": s}
    seed INTEGER NOT NULL,                   -- the help loop's seed (agent sampling, policy sampling)
    reward_config INTEGER NOT NULL,
    max_help REAL,
    policy TEXT NOT NULL,
    policy_checksum TEXT NOT NULL,
    agent TEXT NOT NULL,
    agent_checksum TEXT NOT NULL,
    started_at REAL NOT NULL,
    ended_at REAL,
    status TEXT NOT NULL CHECK (status IN ('running', 'complete', 'aborted')),
    abort_reason TEXT,
    success REAL,
    spl REAL,
    episode_length REAL,
    expert_proportion REAL,
    metrics TEXT,                            -- JSON: every help metric of the episode
    expert_metrics TEXT,                     -- JSON: the algorithmic expert on the same episode and seed
    UNIQUE (participant, episode_index)
);
CREATE TABLE IF NOT EXISTS steps (
    trial INTEGER NOT NULL REFERENCES trials(id),
    t INTEGER NOT NULL,                      -- 0-based step of the episode
    asked INTEGER NOT NULL,                  -- the policy asked for help (the border was shown)
    who TEXT NOT NULL CHECK (who IN ('agent', 'expert')),
    action INTEGER NOT NULL,
    action_name TEXT NOT NULL,
    response_s REAL,                         -- server clock: help request shown -> key received
    client_response_ms REAL,                 -- the page's own clock: border drawn -> key (as reported)
    at REAL NOT NULL,
    PRIMARY KEY (trial, t)
);
"""


def _finite(x: float | None) -> float | None:
    return None if x is None or not math.isfinite(x) else float(x)


class TrialDB:
    """One connection, shared by the server's sessions under a lock (each call is one transaction)."""

    def __init__(self, path: str | Path, create: bool = True):
        self.path = Path(path)
        if not create and not self.path.is_file():
            raise Ask4HelpError(f"--db {self.path}: no such trials database")
        if create and self.path.exists() and not self.path.is_file():
            raise Ask4HelpError(f"--db {self.path} is not a regular file")
        try:
            self.conn = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None, timeout=10)
            self.conn.row_factory = sqlite3.Row
            if create:
                self.conn.execute("PRAGMA journal_mode=WAL")
                self.conn.execute("PRAGMA synchronous=NORMAL")  # WAL: durable at each checkpoint, never corrupt
            self.conn.execute("PRAGMA foreign_keys=ON")
            if create:
                self.conn.executescript(_SCHEMA)
                self.conn.execute("INSERT OR IGNORE INTO meta VALUES ('schema_version', ?)", (str(SCHEMA_VERSION),))
            version = self.conn.execute("SELECT value FROM meta WHERE key = 'schema_version'").fetchone()
        except sqlite3.DatabaseError as e:
            raise Ask4HelpError(f"--db {self.path}: not an ask4help trials database ({e})") from None
        if version is None or int(version[0]) != SCHEMA_VERSION:
            raise Ask4HelpError(
                f"--db {self.path}: schema version {version and version[0]}, expected {SCHEMA_VERSION}"
            )
        self.lock = threading.Lock()

    def close(self) -> None:
        with self.lock:
            self.conn.close()

    def _tx(self, fn):
        with self.lock:
            self.conn.execute("BEGIN IMMEDIATE")
            try:
                out = fn(self.conn)
            except BaseException:
                self.conn.execute("ROLLBACK")
                raise
            self.conn.execute("COMMIT")
            return out

    # ------------------------------------------------------------------ writing
    def abort_running(self, reason: str) -> int:
        """Abort every trial left running (a crash, a server stopped mid-episode)."""
        return self._tx(
            lambda c: (
                c.execute(
                    "UPDATE trials SET status = 'aborted', abort_reason = ?, ended_at = ? WHERE status = 'running'",
                    (reason, time.time()),
                ).rowcount
            )
        )

    def abort_trial(self, trial: int, reason: str) -> None:
        self._tx(
            lambda c: c.execute(
                "UPDATE trials SET status = 'aborted', abort_reason = ?, ended_at = ? "
                "WHERE id = ? AND status = 'running'",
                (reason, time.time(), trial),
            )
        )

    def ensure_participant(self, participant: str) -> None:
        self._tx(lambda c: c.execute("INSERT OR IGNORE INTO participants VALUES (?, ?)", (participant, time.time())))

    def trials_played(self, participant: str) -> int:
        """Trials the participant has started (complete or aborted): the next episode's index."""
        with self.lock:
            row = self.conn.execute(
                "SELECT COALESCE(MAX(episode_index) + 1, 0) FROM trials WHERE participant = ?", (participant,)
            ).fetchone()
        return int(row[0])

    def start_trial(self, **fields: Any) -> int:
        fields = {**fields, "started_at": time.time(), "status": "running"}
        for k in ("episode_ref", "expert_metrics"):
            if k in fields and not isinstance(fields[k], str):
                fields[k] = json.dumps(fields[k])
        cols = ", ".join(fields)
        marks = ", ".join("?" for _ in fields)
        return self._tx(
            lambda c: c.execute(f"INSERT INTO trials ({cols}) VALUES ({marks})", tuple(fields.values())).lastrowid
        )

    def record_step(
        self,
        trial: int,
        step: StepRecord,
        action_name: str,
        response_s: float | None = None,
        client_response_ms: float | None = None,
    ) -> None:
        """One step of ``trial`` (who took it, the action named ``action_name``, the person's
        response times), and (on the episode's last step, where ``step.metrics`` is set) the trial's
        outcome: one transaction."""
        t, asked, action, metrics = step.t, step.asked, step.action, step.metrics
        who = "expert" if step.expert_acted else "agent"

        def write(c):
            c.execute(
                "INSERT INTO steps VALUES (?, ?, ?, ?, ?, ?, ?, ?, ?)",
                (
                    trial,
                    t,
                    int(asked),
                    who,
                    int(action),
                    action_name,
                    _finite(response_s),
                    _finite(client_response_ms),
                    time.time(),
                ),
            )
            if metrics is not None:
                c.execute(
                    "UPDATE trials SET status = 'complete', ended_at = ?, success = ?, spl = ?, "
                    "episode_length = ?, expert_proportion = ?, metrics = ? WHERE id = ? AND status = 'running'",
                    (
                        time.time(),
                        metrics["success"],
                        _finite(metrics["spl"]),
                        metrics["episode_length"],
                        metrics["expert_proportion"],
                        json.dumps({k: _finite(v) for k, v in metrics.items()}),
                        trial,
                    ),
                )

        self._tx(write)

    # ------------------------------------------------------------------ reading
    def trials(self, status: str | None = None) -> list[dict]:
        query = (
            "SELECT * FROM trials" + (" WHERE status = ?" if status else "") + " ORDER BY participant, episode_index"
        )
        with self.lock:
            rows = self.conn.execute(query, (status,) if status else ()).fetchall()
        out = []
        for r in rows:
            d = dict(r)
            for k in ("metrics", "expert_metrics", "episode_ref"):
                d[k] = json.loads(d[k]) if d[k] else None
            out.append(d)
        return out

    def trial(self, trial: int) -> dict | None:
        return next((t for t in self.trials() if t["id"] == trial), None)

    def steps(self, trial: int | None = None) -> list[dict]:
        query = "SELECT * FROM steps" + (" WHERE trial = ?" if trial is not None else "") + " ORDER BY trial, t"
        with self.lock:
            return [dict(r) for r in self.conn.execute(query, (trial,) if trial is not None else ()).fetchall()]


__all__ = ["SCHEMA_VERSION", "TrialDB"]
